"""The ACT trainer: AdamW, validation, best/last checkpoints, exact resume, DDP.

Follows the original recipe (tonyzhaozh/act imitate_episodes.py and detr/main.py): AdamW
with weight decay 1e-4 and the backbone in its own learning-rate group, constant learning
rate, episode-level 80/20 train/validation split (utils.py), the checkpoint with the lowest
validation loss kept as "best".

Resuming is exact: the weights, optimizer, scheduler and RNG states are restored, and the
batches depend only on (seed, step) (`StepBatchSampler`), so a run interrupted at step s
and resumed logs the same losses as one that never stopped. Under torchrun every rank
draws its own contiguous share of the same global batch and DDP averages the gradients,
which equals one process training on the whole batch.

`train` sets up a `_Run` (data, model, optimizer, loader: `_setup`), then drives the
optimizer steps of `_optimizer_steps`, logging each (`progress.Progress`), validating and saving
at the intervals of `TrainConfig`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as torch_dist
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader

from alohakit.checkpoint import (
    LOSS_PLOT_FILE,
    SUCCESS_PLOT_FILE,
    PreparedRun,
    build_model,
    checkpoint_path,
    load_policy,
    load_run,
    load_train_state,
    load_weights,
    prepare_run,
    save_train_state,
    save_weights,
    train_state_path,
)
from alohakit.data.dataset import ChunkDataset, available_memory_bytes, collate_batch, image_bytes
from alohakit.data.sampler import StepBatchSampler
from alohakit.devices import resolve_device, resolve_precision
from alohakit.memory import keep_freed_memory
from alohakit.plots import plot_losses, plot_success
from alohakit.policies.act import act_loss, build_act
from alohakit.policies.config import ACTConfig
from alohakit.process_group import Dist, StopRequest, ignore_stop_signals, stop_now
from alohakit.train.progress import Progress, ValidationLoss, rank_rng_states, restore_rank_rng, seed_rank
from alohakit.train_config import TrainConfig

_ValidationLoss = ValidationLoss  # the name alohakit.train_baselines uses

#: probe(model, step) -> success rate on the validation rollouts
#: (alohakit.protocol.success_probe makes one).
Probe = Callable[[torch.nn.Module, int], float]

__all__ = ["TrainConfig", "TrainResult", "train", "load_policy", "load_run"]

logger = logging.getLogger(__name__)


@dataclass
class TrainResult:
    """What `train` returns (rank 0 holds the full picture; other ranks the same losses).

    Attributes:
        run_dir: The run directory.
        step: Steps done.
        history: "train": [step, loss, l1, kl] per step; "val": [step, loss, l1, kl] per
            validation; "success": [step, rate] per measurement on validation rollouts.
        best_val: Lowest validation loss (inf without validation).
        best_success: Highest validation success rate (-1 without rollouts).
        log_names: The names of the history's columns after the step.
        model: The trained model (not DDP-wrapped), as saved in last.safetensors.
        step_seconds: Median wall time of this call's steps after its first (which pays the
            warm-up): robust to a validation, a save or a moment of another process's work
            between steps; None under two steps. What a minutes budget is converted with
            (alohakit.experiment.runner).
    """

    run_dir: Path
    step: int
    history: dict[str, list[list[float]]] = field(default_factory=dict)
    best_val: float = math.inf
    model: torch.nn.Module | None = None
    best_success: float = -1.0
    log_names: tuple[str, ...] = ("loss", "l1", "kl")
    step_seconds: float | None = None

    def summary(self, last: int = 50) -> str:
        """The figures a run compares, side by side: train (mean of the last `last` steps) and
        validation (lowest and last) of the same quantities, and the best success."""
        names = self.log_names
        parts = []
        if self.history.get("train"):
            rows = np.asarray(self.history["train"])[-last:, 1:]
            mean = rows.mean(axis=0)
            parts.append(f"train (mean of the last {len(rows)} steps): "
                         + ", ".join(f"{n} {v:.4f}" for n, v in zip(names, mean)))
        if self.history.get("val"):
            best = min(self.history["val"], key=lambda row: row[1])
            parts.append(f"validation at step {int(best[0])} (lowest {names[0]}): "
                         + ", ".join(f"{n} {v:.4f}" for n, v in zip(names, best[1:])))
        if self.history.get("success"):
            step, rate = max(self.history["success"], key=lambda row: row[1])
            parts.append(f"validation success: best {100 * rate:.0f}% at step {int(step)}")
        return "; ".join(parts) or "no step logged"


def _constant(step: int) -> float:
    # The paper trains at a constant rate; a scheduler object still exists so that
    # resuming restores its state like any other (and a schedule is a one-line change).
    return 1.0


def _datasets(run: PreparedRun, cfg: TrainConfig, dist: Dist, cameras=None, chunk_size=None, in_memory=None):
    """Train and validation datasets; images held in memory if all of them fit the budget.
    `cameras` and `chunk_size` default to the config's, `in_memory` to the budget's choice
    (alohakit.train_baselines sets them: False reads a frame's images only when asked for)."""
    act = run.config
    cameras = act.cameras if cameras is None else cameras
    chunk_size = act.chunk_size if chunk_size is None else chunk_size
    n_frames = sum(i.length for i in run.train_episodes + run.val_episodes)
    needed = image_bytes(n_frames, len(cameras), act.image_size)
    budget = cfg.memory_fraction * available_memory_bytes() / dist.local_world_size
    if in_memory is None:
        in_memory = needed <= budget
        logger.info("images: %.2f GB decoded, budget %.2f GB per process: %s", needed / 1e9, budget / 1e9,
                    "held in memory" if in_memory else "read from the files by workers")
    make = lambda infos: ChunkDataset(  # noqa: E731
        [i.reader for i in infos], cameras=cameras, image_size=act.image_size,
        chunk_size=chunk_size, stats=run.stats, use_env_state=getattr(act, "env_state_dim", 0) > 0,
        in_memory=in_memory, action_offset=cfg.action_offset)
    return make(run.train_episodes), (make(run.val_episodes) if run.val_episodes else None), in_memory


def _to_device(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def train(act: ACTConfig, cfg: TrainConfig, run_dir: str | os.PathLike, resume: bool = False,
          probe: Probe | None = None) -> TrainResult:
    """Train ACT with the architecture `act` on `cfg.data_dir` into `run_dir` (see the
    module docstring).

    Under torchrun (RANK/WORLD_SIZE set) this joins the process group, nccl on CUDA and
    gloo otherwise; only rank 0 writes files. ``cfg.precision`` "auto" is resolved for the
    device and stored so; `probe` measures success on the validation rollouts every
    ``cfg.eval_every`` steps (required then; rank 0 rolls out).

    Raises:
        ValueError: bad data, conflicting settings on resume, a checkpoint that does not fit.
        KeyboardInterrupt: after Ctrl-C, once the last checkpoint and train state are saved.
    """
    run_dir = Path(run_dir)
    dist = Dist.from_env()
    device = resolve_device(cfg.device, dist.local_rank)
    cfg = dataclasses.replace(cfg, precision=resolve_precision(cfg.precision, device))
    if cfg.eval_every and probe is None:
        raise ValueError("eval_every > 0 needs a probe: pass probe=alohakit.protocol.success_probe(...)")
    if dist.world_size > 1 and not torch_dist.is_initialized():
        if device.type == "cuda":
            torch.cuda.set_device(device)
        torch_dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    try:
        run = _setup(act, cfg, run_dir, resume, dist, device)
        run.probe = probe
        return _train(run)
    finally:
        if dist.world_size > 1 and torch_dist.is_initialized():
            torch_dist.destroy_process_group()


@dataclass
class _Run:
    """One training in progress: what the loop reads and what a save writes.

    ``core`` is the model itself (saved, validated, clipped); ``model`` is the one trained,
    ``core`` or its DDP wrapper. ``act`` is the policy config; a baseline's run
    (alohakit.train_baselines) sets ``loss`` (out, batch) -> (loss, logs), the ``log_names``
    of its logs and ``after_step`` (called after each optimizer step). ``probe`` measures
    success on the validation rollouts (`Probe`).
    """

    run_dir: Path
    cfg: TrainConfig
    act: ACTConfig
    dist: Dist
    device: torch.device
    core: torch.nn.Module
    model: torch.nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LambdaLR
    loader: DataLoader
    validation: ValidationLoss | None
    start: int = 0
    history: dict[str, list[list[float]]] = field(default_factory=lambda: {"train": [], "val": []})
    best_val: float = math.inf
    loss: Callable[[dict, dict], tuple[torch.Tensor, dict[str, torch.Tensor]]] | None = None
    log_names: tuple[str, ...] = ("loss", "l1", "kl")
    after_step: Callable[[], None] | None = None
    probe: Probe | None = None
    best_success: float = -1.0

    def compute_loss(self, model: torch.nn.Module, batch: dict[str, torch.Tensor]):
        """(loss, logs) of `model` on `batch`: ACT's act_loss unless `loss` is set."""
        if self.loss is None:
            return act_loss(model(batch), batch, self.act)
        return self.loss(model(batch), batch)

    def autocast(self):
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.cfg.precision == "bf16")

    def save_last(self, step: int) -> None:
        """The last checkpoint and the train state of `step` (every rank calls it: each one's
        RNG state is kept; rank 0 writes)."""
        ranks = rank_rng_states(self.dist, self.device)
        if self.dist.main:
            save_weights(checkpoint_path(self.run_dir, "last"), self.core)
            save_train_state(train_state_path(self.run_dir), {
                "step": step, "optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
                "rng": ranks[0], "rng_ranks": ranks, "history": self.history, "best_val": self.best_val,
                "best_success": self.best_success})

    def save_best(self) -> None:
        if self.dist.main:
            save_weights(checkpoint_path(self.run_dir, "best"), self.core)


def _setup(act: ACTConfig, cfg: TrainConfig, run_dir: Path, resume: bool, dist: Dist,
           device: torch.device) -> _Run:
    """Data, model, optimizer and loader of a new run, or of the run being resumed."""
    prepared = prepare_run(act, dataclasses.asdict(cfg), run_dir, resume, write=dist.main)
    act = prepared.config
    if device.type == "cpu":
        keep_freed_memory()  # big activations reuse pages instead of faulting in new ones
    train_ds, val_ds, in_memory = _datasets(prepared, cfg, dist)
    torch.manual_seed(cfg.seed)
    # On resume the init is overwritten, and the backbone file may be gone: do not read it.
    core = (build_model(act) if resume else build_act(act)).to(device)
    seed_rank(cfg.seed, dist)  # the init above is every rank's; dropout and CVAE noise are not
    # Fused AdamW: one kernel for all parameters instead of a few small ops per tensor
    # (PyTorch docs, torch.optim.AdamW, ``fused``).
    optimizer = torch.optim.AdamW(core.param_groups(act.lr, act.lr_backbone, act.weight_decay),
                                  fused=device.type in ("cuda", "cpu"))
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, _constant)
    validation = ValidationLoss(val_ds, cfg, act.batch_size, dist) if val_ds is not None and cfg.val_every else None
    run = _Run(run_dir, cfg, act, dist, device, core, core, optimizer, scheduler, None, validation)
    if resume:
        _restore(run)
    run.model = _distributed(core, act, dist, device)
    run.loader = _loader(train_ds, run, in_memory)
    return run


def _restore(run: _Run) -> None:
    """Weights, optimizer, scheduler, step, history and RNG of the saved train state."""
    load_weights(checkpoint_path(run.run_dir, "last"), run.core)
    state = load_train_state(train_state_path(run.run_dir))
    run.optimizer.load_state_dict(state["optimizer"])
    run.scheduler.load_state_dict(state["scheduler"])
    run.start, run.history, run.best_val = state["step"], state["history"], state["best_val"]
    run.best_success = state.get("best_success", -1.0)
    if not restore_rank_rng(state, run.dist, run.device):
        logger.warning("%s: the train state holds no RNG state for rank %d of %d; its dropout and noise "
                       "restart from rank 0's, so the resumed run is not exact", run.run_dir, run.dist.rank,
                       run.dist.world_size)
    logger.info("resuming %s at step %d", run.run_dir, run.start)


def _distributed(core: torch.nn.Module, act: ACTConfig, dist: Dist, device: torch.device) -> torch.nn.Module:
    """`core` wrapped for DDP under torchrun, else `core` itself."""
    if dist.world_size == 1:
        return core
    # The original's decoder bug leaves layers without gradient; DDP must be told.
    unused = act.decoder_output_layer == "first" and act.dec_layers > 1
    # Frozen batch-norm statistics never change: no need to broadcast them; trainable batch
    # norm's running statistics are rank 0's, as DDP's default.
    broadcast = getattr(act, "backbone_norm", "frozen") == "batch"
    return DistributedDataParallel(core, device_ids=[device.index] if device.type == "cuda" else None,
                                   find_unused_parameters=unused, broadcast_buffers=broadcast,
                                   gradient_as_bucket_view=True)


def _loader(train_ds: ChunkDataset, run: _Run, in_memory: bool) -> DataLoader:
    """The batches of steps start+1 .. cfg.steps, this rank's share of each."""
    cfg, dist = run.cfg, run.dist
    sampler = StepBatchSampler(len(train_ds), run.act.batch_size, seed=cfg.seed, start_step=run.start,
                               steps=max(0, cfg.steps - run.start), rank=dist.rank, world_size=dist.world_size)
    workers = cfg.num_workers if cfg.num_workers is not None else (0 if in_memory else min(8, os.cpu_count() or 1))
    # The loader's own generator: creating its iterator must not draw from the global RNG,
    # or a resumed run's dropout stream would shift.
    return DataLoader(train_ds, batch_sampler=sampler, collate_fn=collate_batch, num_workers=workers,
                      pin_memory=run.device.type == "cuda", generator=torch.Generator().manual_seed(cfg.seed),
                      prefetch_factor=4 if workers else None, worker_init_fn=ignore_stop_signals)


def _optimizer_steps(run: _Run) -> Iterator[tuple[int, dict[str, torch.Tensor]]]:
    """One optimizer step per batch of the loader; yields (step done, its loss logs)."""
    step = run.start
    run.model.train()
    for batch in run.loader:
        batch = _to_device(batch, run.device)
        with run.autocast():
            loss, logs = run.compute_loss(run.model, batch)
        run.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if run.cfg.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(run.core.parameters(), run.cfg.grad_clip)
        run.optimizer.step()
        run.scheduler.step()
        if run.after_step is not None:
            run.after_step()
        step += 1
        yield step, logs


def _train(run: _Run) -> TrainResult:
    cfg, dist = run.cfg, run.dist
    progress = Progress(run)
    step, saved = run.start, -1
    done, intervals = None, []  # when the previous step was done; the wall time of each step after the first
    with StopRequest() as stop:
        for step, logs in _optimizer_steps(run):
            now = time.perf_counter()
            if done is not None:
                intervals.append(now - done)
            done = now
            last = step == cfg.steps
            progress.train(step, logs, flush=step % cfg.log_every == 0 or last
                           or (dist.world_size == 1 and stop.requested))
            validate = cfg.val_every and (step % cfg.val_every == 0 or last)
            if validate:
                progress.validate(step)
            if cfg.eval_every and (step % cfg.eval_every == 0 or last):
                progress.success(step)
                validate = True
            if validate:
                run.save_last(step)
                saved = step
            if stop_now(stop, dist, run.device, step, cfg.log_every):
                run.save_last(step)
                progress.close()
                raise KeyboardInterrupt(f"stopped at step {step}; continue with --resume")
    progress.close()
    step_seconds = float(np.median(intervals)) if intervals else None
    if saved != step:
        run.save_last(step)
    if dist.main:
        if run.validation is None and cfg.select == "loss":  # without validation the best is the last
            run.save_best()
        plot_losses(run.history, run.run_dir / LOSS_PLOT_FILE, run.log_names)
        if run.history.get("success"):
            plot_success(run.history["success"], run.run_dir / SUCCESS_PLOT_FILE)
    return TrainResult(run_dir=run.run_dir, step=step, history=run.history, best_val=run.best_val, model=run.core,
                       best_success=run.best_success, log_names=run.log_names, step_seconds=step_seconds)
