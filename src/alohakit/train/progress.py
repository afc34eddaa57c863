"""What a training logs and keeps as it goes: the validation loss, success on validation
rollouts, the progress bar, TensorBoard, and each rank's random state (alohakit.train's loop)."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import torch.distributed as torch_dist

from alohakit.checkpoint import TENSORBOARD_DIR
from alohakit.process_group import Dist
from alohakit.train_config import TrainConfig

if TYPE_CHECKING:
    from alohakit.data.dataset import ChunkDataset
    from alohakit.train import _Run

#: Rank r > 0 of a DDP job reseeds with seed + RANK_SEED_STRIDE * r after the model's init
#: (which every rank draws alike), so its dropout masks and CVAE noise are its own.
RANK_SEED_STRIDE = 1_000_003


def seed_rank(seed: int, dist: Dist) -> None:
    """Give this rank its own random stream (rank 0 keeps the one a single process has)."""
    if dist.rank:
        torch.manual_seed(seed + RANK_SEED_STRIDE * dist.rank)


def rng_state(device: torch.device) -> dict[str, Any]:
    state = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def set_rng_state(state: dict[str, Any], device: torch.device) -> None:
    torch.set_rng_state(state["torch"])
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


def rank_rng_states(dist: Dist, device: torch.device) -> list[dict[str, Any]]:
    """Every rank's RNG state, in rank order (a collective: all ranks call it)."""
    mine = rng_state(device)
    if dist.world_size == 1:
        return [mine]
    states: list[Any] = [None] * dist.world_size
    torch_dist.all_gather_object(states, {k: v.cpu() for k, v in mine.items()})
    return states


def restore_rank_rng(state: dict[str, Any], dist: Dist, device: torch.device) -> bool:
    """This rank's RNG state from a saved train state; False when the state has none for it
    (another world size, or a state saved before ranks were stored: rank 0's is used)."""
    ranks = state.get("rng_ranks")
    if ranks is not None and len(ranks) == dist.world_size:
        set_rng_state(ranks[dist.rank], device)
        return True
    set_rng_state(state["rng"], device)
    return dist.world_size == 1


class ValidationLoss:
    """Mean loss over a fixed set of validation timesteps, each rank taking a share. The
    logs are those of training (for ACT: L1 and KL with the posterior z), in eval mode
    (no dropout) and with a fixed z sample."""

    def __init__(self, dataset: ChunkDataset, cfg: TrainConfig, batch_size: int, dist: Dist):
        gen = torch.Generator().manual_seed(cfg.seed)
        chosen = torch.randperm(len(dataset), generator=gen)[:cfg.val_samples].sort().values.tolist()
        mine = chosen[dist.rank::dist.world_size]
        share = max(1, batch_size // dist.world_size)
        self.batches = [mine[i:i + share] for i in range(0, len(mine), share)]
        self.dataset, self.seed, self.dist = dataset, cfg.seed, dist

    @torch.no_grad()
    def __call__(self, run: _Run) -> list[float]:
        model, device = run.core, run.device
        model.eval()
        sums = torch.zeros(len(run.log_names) + 1, dtype=torch.float64, device=device)  # logs, count
        # A forked, fixed RNG: the CVAE's z sample is the same at every validation, and the
        # training RNG stream is untouched (resume stays exact).
        with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
            torch.manual_seed(self.seed)
            for indices in self.batches:
                batch = {k: v.to(device, non_blocking=True) for k, v in self.dataset.__getitems__(indices).items()}
                with run.autocast():
                    _, logs = run.compute_loss(model, batch)
                n = len(indices)
                sums += torch.stack([logs[k] * n for k in run.log_names] + [logs["loss"].new_tensor(n)]).double()
        model.train()
        if self.dist.world_size > 1:
            torch_dist.all_reduce(sums)
        *totals, count = sums.tolist()
        return [v / count for v in totals]


def _postfix(names: tuple[str, ...], train: np.ndarray, val: list[float] | None) -> dict[str, str]:
    """The bar's figures: the mean of the steps since the last log, and the last validation's
    values of the same names (the quantities the run compares)."""
    out = {name: f"{v:.4f}" for name, v in zip(names, train)}
    if val is not None:
        out.update({f"val_{name}": f"{v:.4f}" for name, v in zip(names, val)})
    return out


class Progress:
    """The losses into the history, the progress bar and TensorBoard (rank 0 writes)."""

    def __init__(self, run: _Run) -> None:
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        self._run = run
        main = run.dist.main
        self._writer = SummaryWriter(run.run_dir / TENSORBOARD_DIR, purge_step=run.start) if main else None
        self._bar = tqdm(total=run.cfg.steps, initial=run.start, unit="step", disable=not main, dynamic_ncols=True)
        self._pending: list[torch.Tensor] = []
        self._tick = time.perf_counter()

    def train(self, step: int, logs: dict[str, torch.Tensor], flush: bool) -> None:
        """Keep a step's losses; with `flush`, fetch all kept ones (one device sync) and log them."""
        run = self._run
        self._pending.append(torch.stack([logs[k] for k in run.log_names]))
        if not flush:
            return
        values = run.dist.all_mean(torch.stack(self._pending).float()).tolist()
        for i, logged in enumerate(values):
            run.history["train"].append([step - len(values) + 1 + i, *logged])
        self._pending.clear()
        rate = len(values) / (time.perf_counter() - self._tick)
        self._tick = time.perf_counter()
        last_val = run.history["val"][-1][1:] if run.history.get("val") else None
        self._bar.set_postfix(_postfix(run.log_names, np.mean(values, axis=0), last_val), refresh=False)
        self._bar.update(len(values))
        self._scalars("train", step, values[-1])
        if self._writer is not None:
            self._writer.add_scalar("train/steps_per_s", rate, step)
            self._writer.add_scalar("train/lr", run.scheduler.get_last_lr()[0], step)

    def _scalars(self, group: str, step: int, values: list[float]) -> None:
        if self._writer is not None:
            for name, v in zip(self._run.log_names, values):
                self._writer.add_scalar(f"{group}/{name}", v, step)

    def validate(self, step: int) -> None:
        """Validation loss at `step`; with selection by loss, a new lowest one saves the best
        checkpoint."""
        run = self._run
        if run.validation is None:
            return
        val = run.validation(run)
        run.history["val"].append([step, *val])
        self._scalars("val", step, val)
        if val[0] < run.best_val:
            run.best_val = val[0]
            if run.cfg.select == "loss":
                run.save_best()

    def success(self, step: int) -> None:
        """Success on the validation rollouts at `step` (rank 0 rolls out); with selection by
        success, a new highest one (the earliest of equals) saves the best checkpoint."""
        run = self._run
        if run.probe is None or not run.dist.main:
            return
        rate = float(run.probe(run.core, step))
        run.history.setdefault("success", []).append([step, rate])
        if self._writer is not None:
            self._writer.add_scalar("val/success", rate, step)
        self._bar.write(f"step {step}: validation success {100 * rate:.0f}%")
        if rate > run.best_success:
            run.best_success = rate
            if run.cfg.select == "success":
                run.save_best()

    def close(self) -> None:
        self._bar.close()
        if self._writer is not None:
            self._writer.close()
