"""The ACT trainer: AdamW, validation, best/last checkpoints, exact resume, DDP.

Follows the original recipe (REFERENCE section 3): AdamW with weight decay 1e-4 and the
backbone in its own learning-rate group, constant learning rate, episode-level 80/20
train/validation split, the checkpoint with the lowest validation loss kept as "best".

Resuming is exact: the weights, optimizer, scheduler and RNG states are restored, and the
batches depend only on (seed, step) (`StepBatchSampler`), so a run interrupted at step s
and resumed logs the same losses as one that never stopped. Under torchrun every rank
draws its own contiguous share of the same global batch and DDP averages the gradients,
which equals one process training on the whole batch.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.distributed as torch_dist
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader

from alohakit.checkpoint import (
    TRAIN_STATE_FILE,
    PreparedRun,
    build_model,
    checkpoint_path,
    load_policy,
    load_run,
    load_train_state,
    load_weights,
    plot_losses,
    prepare_run,
    resolve_device,
    save_train_state,
    save_weights,
)
from alohakit.data.dataset import (
    DEFAULT_MEMORY_FRACTION,
    ChunkDataset,
    StepBatchSampler,
    available_memory_bytes,
    collate_batch,
    image_bytes,
)
from alohakit.memory import keep_freed_memory
from alohakit.policies.act import act_loss, build_act
from alohakit.policies.config import ACTConfig

__all__ = ["TrainConfig", "TrainResult", "train", "load_policy", "load_run"]

logger = logging.getLogger(__name__)

PRECISIONS = ("fp32", "bf16")


@dataclass
class TrainConfig:
    """How to train (the policy's own hyperparameters live in `ACTConfig`).

    Attributes:
        data_dir: Folder of ACT-format episodes.
        steps: Total gradient steps (a resumed run continues up to this number).
        seed: Seeds the train/val split, the model init, the data order and dropout.
        val_fraction: Share of the episodes held out for validation (original: 0.2);
            0 trains on all and makes the last checkpoint the best.
        val_every: Steps between validations (and saves of the last checkpoint).
        val_samples: Timesteps of the validation episodes used for the validation loss;
            the same ones every time, so successive values compare.
        grad_clip: Max global gradient norm; None does not clip (the original).
        device: "auto", "cpu", "cuda" or "mps".
        precision: "fp32", or "bf16" autocast (weights and optimizer stay fp32).
        num_workers: DataLoader worker processes; None: 0 when the images are held in
            memory (a batch is one gather), else min(8, CPU count).
        memory_fraction: Share of the available RAM the decoded images may take (per
            process on this machine) before frames are read from the files instead.
        log_every: Steps between loss logs (the loss is fetched from the device then).
    """

    data_dir: str
    steps: int
    seed: int = 0
    val_fraction: float = 0.2
    val_every: int = 500
    val_samples: int = 64
    grad_clip: float | None = None
    device: str = "auto"
    precision: str = "fp32"
    num_workers: int | None = None
    memory_fraction: float = DEFAULT_MEMORY_FRACTION
    log_every: int = 10

    def __post_init__(self) -> None:
        for name in ("steps", "val_every", "val_samples", "log_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < (0 if name == "val_every" else 1):
                raise ValueError(f"TrainConfig.{name} must be a positive integer, got {value!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.grad_clip is not None and not self.grad_clip > 0:
            raise ValueError(f"grad_clip must be > 0 (or None for no clipping), got {self.grad_clip!r}")
        if not 0 < self.memory_fraction <= 1:
            raise ValueError(f"memory_fraction must be in (0, 1], got {self.memory_fraction!r}")


@dataclass
class TrainResult:
    """What `train` returns (rank 0 holds the full picture; other ranks the same losses).

    Attributes:
        run_dir: The run directory.
        step: Steps done.
        history: "train": [step, loss, l1, kl] per step; "val": [step, loss, l1, kl] per
            validation.
        best_val: Lowest validation loss (inf without validation).
        model: The trained model (not DDP-wrapped), as saved in last.safetensors.
    """

    run_dir: Path
    step: int
    history: dict[str, list[list[float]]] = field(default_factory=dict)
    best_val: float = math.inf
    model: torch.nn.Module | None = None


def _constant(step: int) -> float:
    # The paper trains at a constant rate; a scheduler object still exists so that
    # resuming restores its state like any other (and a schedule is a one-line change).
    return 1.0


@dataclass
class _Dist:
    """This process's place in a torchrun job (world_size 1 without torchrun)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    local_world_size: int = 1

    @classmethod
    def from_env(cls) -> _Dist:
        env = os.environ
        return cls(int(env.get("RANK", 0)), int(env.get("WORLD_SIZE", 1)), int(env.get("LOCAL_RANK", 0)),
                   int(env.get("LOCAL_WORLD_SIZE", env.get("WORLD_SIZE", 1))))

    @property
    def main(self) -> bool:
        return self.rank == 0

    def all_mean(self, x: torch.Tensor) -> torch.Tensor:
        if self.world_size > 1:
            torch_dist.all_reduce(x)
            x = x / self.world_size
        return x


class _StopRequest:
    """Ctrl-C (SIGINT) or SIGTERM (torchrun passes Ctrl-C on as SIGTERM; clusters preempt
    with it) sets a flag that the loop reads after a finished step, so the saved state is a
    consistent step boundary; a second signal interrupts at once."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.requested = False
        self._previous: dict[int, Any] = {}

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self) -> _StopRequest:
        try:
            self._previous = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        except ValueError:  # not the main thread: signals cannot reach us anyway
            self._previous = {}
        return self

    def __exit__(self, *exc) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)


def _datasets(run: PreparedRun, cfg: TrainConfig, dist: _Dist):
    """Train and validation datasets; images held in memory if all of them fit the budget."""
    policy = run.policy
    n_frames = sum(i.length for i in run.train_episodes + run.val_episodes)
    needed = image_bytes(n_frames, len(policy.cameras), policy.image_size)
    budget = cfg.memory_fraction * available_memory_bytes() / dist.local_world_size
    in_memory = needed <= budget
    logger.info("images: %.2f GB decoded, budget %.2f GB per process: %s", needed / 1e9, budget / 1e9,
                "held in memory" if in_memory else "read from the files by workers")
    make = lambda infos: ChunkDataset(  # noqa: E731
        [i.path for i in infos], cameras=policy.cameras, image_size=policy.image_size,
        chunk_size=policy.chunk_size, stats=run.stats, use_env_state=policy.env_state_dim > 0,
        in_memory=in_memory)
    return make(run.train_episodes), (make(run.val_episodes) if run.val_episodes else None), in_memory


def _to_device(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def _rng_state(device: torch.device) -> dict[str, Any]:
    state = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def _set_rng_state(state: dict[str, Any], device: torch.device) -> None:
    torch.set_rng_state(state["torch"])
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


class _Validator:
    """Mean loss over a fixed set of validation timesteps, each rank taking a share."""

    def __init__(self, dataset: ChunkDataset, cfg: TrainConfig, batch_size: int, dist: _Dist):
        gen = torch.Generator().manual_seed(cfg.seed)
        chosen = torch.randperm(len(dataset), generator=gen)[:cfg.val_samples].sort().values.tolist()
        mine = chosen[dist.rank::dist.world_size]
        share = max(1, batch_size // dist.world_size)
        self.batches = [mine[i:i + share] for i in range(0, len(mine), share)]
        self.dataset, self.seed, self.dist = dataset, cfg.seed, dist

    @torch.no_grad()
    def __call__(self, model, policy: ACTConfig, device: torch.device, autocast) -> list[float]:
        model.eval()
        sums = torch.zeros(4, dtype=torch.float64, device=device)  # loss, l1, kl, count
        # A forked, fixed RNG: the CVAE's z sample is the same at every validation, and the
        # training RNG stream is untouched (resume stays exact).
        with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
            torch.manual_seed(self.seed)
            for indices in self.batches:
                batch = _to_device(self.dataset.__getitems__(indices), device)
                with autocast():
                    _, logs = act_loss(model(batch), batch, policy)
                n = len(indices)
                sums += torch.stack([logs["loss"] * n, logs["l1"] * n, logs["kl"] * n,
                                     logs["loss"].new_tensor(n)]).double()
        model.train()
        if self.dist.world_size > 1:
            torch_dist.all_reduce(sums)
        loss, l1, kl, count = sums.tolist()
        return [loss / count, l1 / count, kl / count]


def train(policy: ACTConfig, cfg: TrainConfig, run_dir: str | os.PathLike, resume: bool = False) -> TrainResult:
    """Train ACT on `cfg.data_dir` into `run_dir` (see the module docstring).

    Under torchrun (RANK/WORLD_SIZE set) this joins the process group, nccl on CUDA and
    gloo otherwise; only rank 0 writes files.

    Raises:
        ValueError: bad data, conflicting settings on resume, a checkpoint that does not fit.
        KeyboardInterrupt: after Ctrl-C, once the last checkpoint and train state are saved.
    """
    run_dir = Path(run_dir)
    dist = _Dist.from_env()
    device = resolve_device(cfg.device, dist.local_rank)
    if dist.world_size > 1 and not torch_dist.is_initialized():
        if device.type == "cuda":
            torch.cuda.set_device(device)
        torch_dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    try:
        return _train(policy, cfg, run_dir, resume, dist, device)
    finally:
        if dist.world_size > 1 and torch_dist.is_initialized():
            torch_dist.destroy_process_group()


def _train(policy: ACTConfig, cfg: TrainConfig, run_dir: Path, resume: bool, dist: _Dist,
           device: torch.device) -> TrainResult:
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    run = prepare_run(policy, dataclasses.asdict(cfg), run_dir, resume, write=dist.main)
    policy = run.policy
    if device.type == "cpu":
        keep_freed_memory()  # big activations reuse pages instead of faulting in new ones
    train_ds, val_ds, in_memory = _datasets(run, cfg, dist)

    torch.manual_seed(cfg.seed)
    # On resume the init is overwritten, and the backbone file may be gone: do not read it.
    core = build_model(policy) if resume else build_act(policy)
    core.to(device)
    # Fused AdamW: one kernel for all parameters (CPU 35 ms vs 136 ms a step, REFERENCE s. 3).
    optimizer = torch.optim.AdamW(core.param_groups(policy.lr, policy.lr_backbone, policy.weight_decay),
                                  fused=device.type in ("cuda", "cpu"))
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, _constant)
    start, history, best_val = 0, {"train": [], "val": []}, math.inf
    if resume:
        load_weights(checkpoint_path(run_dir, "last"), core)
        state = load_train_state(run_dir / TRAIN_STATE_FILE)
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        start, history, best_val = state["step"], state["history"], state["best_val"]
        _set_rng_state(state["rng"], device)
        logger.info("resuming %s at step %d", run_dir, start)
    model = core
    if dist.world_size > 1:
        # The original's decoder bug leaves layers without gradient; DDP must be told.
        unused = policy.decoder_output_layer == "first" and policy.dec_layers > 1
        # The buffers (frozen batch-norm statistics) never change: no need to broadcast them.
        model = DistributedDataParallel(core, device_ids=[device.index] if device.type == "cuda" else None,
                                        find_unused_parameters=unused, broadcast_buffers=False,
                                        gradient_as_bucket_view=True)

    sampler = StepBatchSampler(len(train_ds), policy.batch_size, seed=cfg.seed, start_step=start,
                               steps=max(0, cfg.steps - start), rank=dist.rank, world_size=dist.world_size)
    workers = cfg.num_workers if cfg.num_workers is not None else (0 if in_memory else min(8, os.cpu_count() or 1))
    # The loader's own generator: creating its iterator must not draw from the global RNG,
    # or a resumed run's dropout stream would shift.
    loader = DataLoader(train_ds, batch_sampler=sampler, collate_fn=collate_batch, num_workers=workers,
                        pin_memory=device.type == "cuda", generator=torch.Generator().manual_seed(cfg.seed),
                        prefetch_factor=4 if workers else None, worker_init_fn=_ignore_stop_signals)
    validate = _Validator(val_ds, cfg, policy.batch_size, dist) if val_ds is not None and cfg.val_every else None
    autocast = lambda: torch.autocast(device.type, dtype=torch.bfloat16,  # noqa: E731
                                      enabled=cfg.precision == "bf16")
    writer = SummaryWriter(run_dir / "tb", purge_step=start) if dist.main else None
    bar = tqdm(total=cfg.steps, initial=start, unit="step", disable=not dist.main, dynamic_ncols=True)

    def save(step: int) -> None:
        if dist.main:
            save_weights(checkpoint_path(run_dir, "last"), core)
            save_train_state(run_dir / TRAIN_STATE_FILE, {
                "step": step, "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
                "rng": _rng_state(device), "history": history, "best_val": best_val})

    pending: list[torch.Tensor] = []
    saved = -1
    step, tick = start, time.perf_counter()
    model.train()
    with _StopRequest() as stop:
        for batch in loader:
            batch = _to_device(batch, device)
            with autocast():
                loss, logs = act_loss(model(batch), batch, policy)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(core.parameters(), cfg.grad_clip)
            optimizer.step()
            scheduler.step()
            step += 1
            pending.append(torch.stack([logs["loss"], logs["l1"], logs["kl"]]))
            last = step == cfg.steps
            if step % cfg.log_every == 0 or last or (dist.world_size == 1 and stop.requested):
                # One device sync per log interval, not per step.
                values = dist.all_mean(torch.stack(pending).float()).tolist()
                for i, (total, l1, kl) in enumerate(values):
                    history["train"].append([step - len(values) + 1 + i, total, l1, kl])
                pending.clear()
                rate = len(values) / (time.perf_counter() - tick)
                tick = time.perf_counter()
                bar.set_postfix(loss=f"{values[-1][0]:.4f}", refresh=False)
                bar.update(len(values))
                if writer is not None:
                    for name, v in zip(("loss", "l1", "kl"), values[-1]):
                        writer.add_scalar(f"train/{name}", v, step)
                    writer.add_scalar("train/steps_per_s", rate, step)
                    writer.add_scalar("train/lr", scheduler.get_last_lr()[0], step)
            if cfg.val_every and (step % cfg.val_every == 0 or last):
                if validate is not None:
                    val = validate(core, policy, device, autocast)
                    history["val"].append([step, *val])
                    if writer is not None:
                        for name, v in zip(("loss", "l1", "kl"), val):
                            writer.add_scalar(f"val/{name}", v, step)
                    if val[0] < best_val:
                        best_val = val[0]
                        if dist.main:
                            save_weights(checkpoint_path(run_dir, "best"), core)
                save(step)
                saved = step
            if _stop_now(stop, dist, device, step, cfg):
                save(step)
                bar.close()
                if writer is not None:
                    writer.close()
                raise KeyboardInterrupt(f"stopped at step {step}; continue with --resume")
    bar.close()
    if saved != step:
        save(step)
    if dist.main:
        if validate is None:  # without validation the best checkpoint is the last one
            save_weights(checkpoint_path(run_dir, "best"), core)
        writer.close()
        plot_losses(history, run_dir / "loss.png")
    return TrainResult(run_dir=run_dir, step=step, history=history, best_val=best_val, model=core)


def _ignore_stop_signals(worker_id: int) -> None:
    # Ctrl-C reaches the whole process group: a worker killed by it would make the main
    # process fail on its next batch before it could save. The main process decides.
    for s in _StopRequest.SIGNALS:
        signal.signal(s, signal.SIG_IGN)


def _stop_now(stop: _StopRequest, dist: _Dist, device: torch.device, step: int, cfg: TrainConfig) -> bool:
    """Whether Ctrl-C was pressed; under DDP all ranks agree, checked at log steps only."""
    if dist.world_size == 1:
        return stop.requested
    if step % cfg.log_every:
        return False
    flag = torch.tensor([float(stop.requested)], device=device)
    torch_dist.all_reduce(flag)
    return bool(flag.item())
