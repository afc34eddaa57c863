"""Training the paper's baselines (``alohakit train --policy convmlp|vinn|bet|rt1``) on the ACT
trainer's machinery: the same run directory (`alohakit.checkpoint`: split, stats,
config.json, best/last checkpoints, train state, tb/, loss.png), the same batches
(`StepBatchSampler`), validation, progress bar, TensorBoard, Ctrl-C and exact resume
(`alohakit.train`'s `_Run` and `_train`, given the baseline's loss).

Per baseline (Zhao et al. 2023, Sec. VI and Appendix):

* convmlp: AdamW (backbone in its own group) on ACT's batches, chunks of cfg.chunk_size.
* vinn: a BYOL stage trains the ResNet18 (RUN/byol/); the training frames' features,
  qpos and next actions become the memory and k is chosen on a validation batch. No
  gradient step: best and last hold the same weights.
* bet: the BYOL stage, then the frozen features of every frame once, k-means action bins,
  and AdamW on the GPT over windows of cfg.history features (`HistoryDataset`).
* rt1: uniform action bins from the data, AdamW over windows of camera frames.

A finished stage (RUN/byol/ with save_baseline's config.json) is never redone; an
unfinished one continues from its own train state on ``--resume``. Runs whose BYOL stage
would be the same (VINN and BeT, or VINN's chunk sizes, on one split and seed) can name one
shared folder for it (``byol_dir``): the first trains it under a lock, the others wait and
reuse it. This module sits a
layer above alohakit.train (it reuses that module's loop), beside alohakit.evaluate_run.
"""

from __future__ import annotations

import dataclasses
import fcntl
import hashlib
import json
import logging
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from alohakit.checkpoint import (
    CONFIG_FILE,
    LOSS_PLOT_FILE,
    PreparedRun,
    build_model,
    checkpoint_path,
    load_train_state,
    prepare_run,
    save_weights,
    stage_dir,
    train_state_path,
)
from alohakit.devices import resolve_device, resolve_precision
from alohakit.memory import keep_freed_memory
from alohakit.plots import plot_losses
from alohakit.policies.baselines.configs import BaselineConfig, BYOLConfig, load_baseline, save_baseline
from alohakit.policies.baselines.history import HistoryDataset
from alohakit.policies.baselines.registry import BASELINES, BYOL_STAGE, build_baseline
from alohakit.process_group import Dist
from alohakit.train import TrainResult, _constant, _datasets, _loader, _restore, _Run, _train, _ValidationLoss
from alohakit.train_config import TrainConfig

__all__ = ["train_baseline"]

#: In a BYOL stage's folder: what it was trained for (_stage_identity), and the lock its trainer holds.
STAGE_FILE, STAGE_LOCK_FILE = "stage.json", "stage.lock"
#: In a VINN or BeT run: the BYOL stage's folder it trains on (_byol_dir).
BYOL_DIR_FILE = "byol_dir.json"
#: In a BYOL stage's folder: its encoder's features of a split's frames (_frozen_features).
FEATURES_FILE = "features_{split}.npz"

logger = logging.getLogger(__name__)


@dataclasses.dataclass
class _Job:
    """What every stage of one baseline's training reads."""

    name: str
    cfg: BaselineConfig
    train: TrainConfig
    run_dir: Path
    prepared: PreparedRun
    device: torch.device
    resume: bool
    byol: BYOLConfig | None
    byol_dir: Path

    def restoring(self, run_dir: Path) -> bool:
        """Whether the stage in `run_dir` continues from its saved train state."""
        return self.resume and train_state_path(run_dir).is_file()

    def model(self, name: str, cfg: BaselineConfig, restoring: bool) -> torch.nn.Module:
        """A fresh model; when restoring, without reading a backbone file (the checkpoint overwrites it)."""
        torch.manual_seed(self.train.seed)
        return build_model(cfg, name) if restoring else build_baseline(name, cfg)

    def datasets(self, cfg: BaselineConfig | None = None, **kw):
        """(train, val or None, in_memory) ChunkDatasets of the split (alohakit.train._datasets)."""
        prepared = self.prepared if cfg is None else dataclasses.replace(self.prepared, config=cfg)
        return _datasets(prepared, self.train, Dist.from_env(), **kw)


def train_baseline(name: str, cfg: BaselineConfig, train: TrainConfig, run_dir: str | os.PathLike,
                   resume: bool = False, byol: BYOLConfig | None = None,
                   byol_dir: str | os.PathLike | None = None) -> TrainResult:
    """Train baseline `name` with config `cfg` into `run_dir` (see the module docstring).

    Args:
        name: One of `BASELINES`.
        cfg: Its config (`make_baseline_config`).
        train: How to train; ``steps`` are the policy's gradient steps (the BYOL stage runs
            byol.epochs passes over the training frames; VINN takes no gradient step).
        run_dir: The run directory.
        resume: Continue the run in `run_dir`: finished stages are kept, the unfinished one
            continues from its train state.
        byol: The BYOL stage's config (VINN and BeT).
        byol_dir: The BYOL stage's folder if not RUN/byol: one several runs share, each
            using it if a run of the same data, training episodes, seed, precision, device
            and BYOL config trained (or began) it, and training (or continuing) it otherwise.

    Raises:
        ValueError: bad data or settings (as `alohakit.train.train`), a missing BYOL config,
            several processes (the baselines train in one), a shared BYOL folder trained for
            other settings.
        KeyboardInterrupt: after Ctrl-C, once the stage's last checkpoint and train state are saved.
    """
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; choose one of {BASELINES}")
    if (name in BYOL_STAGE) != (byol is not None):
        raise ValueError(f"{name}: a BYOL config is {'needed' if name in BYOL_STAGE else 'not used'}")
    if Dist.from_env().world_size > 1:
        raise ValueError(f"the {name} baseline trains in one process; run it without torchrun")
    run_dir = Path(run_dir)
    stages = {"byol": byol} if byol is not None else {}
    device = resolve_device(train.device)
    train = dataclasses.replace(train, precision=resolve_precision(train.precision, device))
    prepared = prepare_run(cfg, dataclasses.asdict(train), run_dir, resume, write=True, name=name, stages=stages)
    if device.type == "cpu":
        keep_freed_memory()
    byol_dir = _byol_dir(run_dir, byol_dir) if byol is not None else stage_dir(run_dir, "byol")
    job = _Job(name, prepared.config, train, run_dir, prepared, device, resume, byol, byol_dir)
    return {"convmlp": _convmlp, "vinn": _vinn, "bet": _bet, "rt1": _rt1}[name](job)


def _byol_dir(run_dir: Path, given: str | os.PathLike | None) -> Path:
    """The run's BYOL stage folder: `given` (shared), else RUN/byol. RUN/BYOL_DIR_FILE keeps
    which, so that a run continues on the stage it began with: a --resume without
    --byol-dir would train a new stage in RUN/byol, whose encoder the policy never saw.

    Raises:
        ValueError: `given` is another folder than the one the run began with."""
    record = run_dir / BYOL_DIR_FILE
    shared = None if given is None else str(Path(given).resolve())
    if record.is_file():
        began = json.loads(record.read_text())["byol_dir"]  # None: the run's own RUN/byol
        if given is not None and shared != began:
            raise ValueError(f"{run_dir} was trained on the BYOL stage in {began or stage_dir(run_dir, 'byol')}, "
                             f"not {shared}: leave --byol-dir out to continue it")
        shared = began
    else:
        record.write_text(json.dumps({"byol_dir": shared}) + "\n")
    return stage_dir(run_dir, "byol") if shared is None else Path(shared)


def _fit(job: _Job, model: torch.nn.Module, optimizer: torch.optim.Optimizer, datasets, loss: Callable,
         log_names: tuple[str, ...], stage: tuple[Path, TrainConfig, BaselineConfig] | None = None,
         after_step: Callable[[], None] | None = None, restoring: bool | None = None) -> TrainResult:
    """Gradient steps through alohakit.train's loop (the policy's, or a `stage`'s: its run
    directory, steps and config), continuing the saved train state on resume (or when
    `restoring` says so)."""
    run_dir, train, cfg = stage or (job.run_dir, job.train, job.cfg)
    train_ds, val_ds, in_memory = datasets
    dist = Dist.from_env()
    validation = None
    if val_ds is not None and train.val_every:
        validation = _ValidationLoss(val_ds, train, cfg.batch_size, dist)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, _constant)
    run = _Run(run_dir, train, cfg, dist, job.device, model, model, optimizer, scheduler, None, validation,
               loss=loss, log_names=log_names, after_step=after_step)
    if job.restoring(run_dir) if restoring is None else restoring:
        _restore(run)
    run.loader = _loader(train_ds, run, in_memory)
    return _train(run)


def _adamw(job: _Job, params) -> torch.optim.Optimizer:
    # fused as ACT's trainer (one kernel for all parameters)
    return torch.optim.AdamW(params, lr=job.cfg.lr, weight_decay=job.cfg.weight_decay,
                             fused=job.device.type in ("cuda", "cpu"))


def _convmlp(job: _Job) -> TrainResult:
    from alohakit.policies.baselines.convmlp import convmlp_loss

    cfg = job.cfg
    model = job.model("convmlp", cfg, job.restoring(job.run_dir)).to(job.device)
    optimizer = _adamw(job, model.param_groups(cfg.lr, cfg.lr_backbone, cfg.weight_decay))
    return _fit(job, model, optimizer, job.datasets(),
                lambda out, batch: convmlp_loss(out, batch, cfg), ("loss", "l1"))


def _rt1(job: _Job) -> TrainResult:
    from alohakit.policies.baselines.rt1 import rt1_loss

    cfg = job.cfg
    model = job.model("rt1", cfg, job.restoring(job.run_dir))
    if not job.restoring(job.run_dir):
        model.fit_bins(_actions(job.datasets(cameras=(), chunk_size=1)[0]))
    model.to(job.device)
    frames = job.datasets(chunk_size=1)
    windows = (*(None if ds is None else HistoryDataset(ds, cfg.history) for ds in frames[:2]), frames[2])
    return _fit(job, model, _adamw(job, model.parameters()), windows,
                lambda out, batch: rt1_loss(out, batch, cfg), ("loss", "ce"))


def _bet(job: _Job) -> TrainResult:
    from alohakit.policies.baselines.bet import bet_loss

    cfg = job.cfg
    encoder, _ = _byol_encoder(job)
    model = job.model("bet", cfg, job.restoring(job.run_dir))
    model.encoder.load_state_dict(encoder)
    frames = job.datasets(chunk_size=1, in_memory=False)[:2]  # decoded only if not encoded before
    features = [None if ds is None else _frozen_features(job, model.encoder, split, ds)
                for split, ds in zip(("train", "val"), frames)]
    plain = job.datasets(cameras=(), chunk_size=1)  # no image read: the windows take the features
    if not job.restoring(job.run_dir):
        model.fit_bins(_actions(plain[0]), seed=job.train.seed)
    windows = (*(None if ds is None else HistoryDataset(ds, cfg.history, features=f)
                 for ds, f in zip(plain[:2], features)), plain[2])
    model.to(job.device)
    params = [p for p in model.parameters() if p.requires_grad]  # the encoder is frozen
    return _fit(job, model, _adamw(job, params), windows,
                lambda out, batch: bet_loss(out, batch, cfg), ("loss", "focal", "offset_mse"))


def _frozen_features(job: _Job, encoder: torch.nn.Module, split: str, frames: Any) -> np.ndarray:
    """(len(frames), F) features of every frame of the `split` ("train", "val") ChunkDataset
    `frames` by the BYOL stage's frozen `encoder` (BeT's inputs, VINN's memory), encoded
    once per stage: the stage's folder keeps them (FEATURES_FILE) for every later run and
    call on it (the budget probe's continuation, --resume, VINN's chunk sizes, BeT beside
    VINN), taken if the encoder's weights, the cameras, image size and episodes are the
    same. Encoding the frames is minutes at 120x160 here; `frames` should read its images
    from the files (not in memory), so that taking saved features decodes none."""
    digest = hashlib.sha1()
    for name, tensor in sorted(encoder.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().view(torch.uint8).numpy().tobytes())
    episodes = job.prepared.train_episodes if split == "train" else job.prepared.val_episodes
    key = {"digest": digest.hexdigest(), "cameras": list(frames.cameras), "image_size": list(frames.image_size),
           "episodes": [[Path(i.where).name, int(i.length)] for i in episodes]}
    path = job.byol_dir / FEATURES_FILE.format(split=split)
    if path.is_file():
        with np.load(path) as saved:
            if json.loads(str(saved["key"])) == key and len(saved["features"]) == len(frames):
                logger.info("%s frames: the frozen features of %s", split, path)
                return saved["features"]
    features = encoder.encode_dataset(frames)
    partial = path.with_name(path.name + ".partial")
    with open(partial, "wb") as file:
        np.savez(file, key=np.array(json.dumps(key)), features=features)
    os.replace(partial, path)
    return features


def _vinn(job: _Job) -> TrainResult:
    cfg = job.cfg
    encoder, byol_history = _byol_encoder(job)
    model = job.model("vinn", cfg, job.resume)
    model.encoder.load_state_dict(encoder)
    # chunks of cfg.chunk_size; images read when asked for: the validation batch's, and the
    # training frames' only if the stage has not encoded them yet
    train_ds, val_ds, _ = job.datasets(in_memory=False)
    logger.info("VINN: memorizing %d training frames", len(train_ds))
    features = torch.from_numpy(_frozen_features(job, model.encoder, "train", train_ds))
    plain = job.datasets(cameras=(), chunk_size=cfg.chunk_size)[0]  # the same samples, no image read
    chunks = plain.__getitems__(range(len(plain)))
    model.fit(features, chunks["qpos"], chunks["action"], chunks["is_pad"])
    history = {"train": byol_history["train"], "val": []}
    if val_ds is not None:
        chosen = torch.randperm(len(val_ds), generator=torch.Generator().manual_seed(job.train.seed))
        batch = val_ds.__getitems__(chosen[:job.train.val_samples].sort().values.tolist())
        losses = model.choose_k(batch, cfg.k_candidates, cfg)
        history["val"] = [[k, loss] for k, loss in losses.items()]
        logger.info("VINN: validation L1 per k %s: k = %d", losses, int(model.k))
    best, last = checkpoint_path(job.run_dir, "best"), checkpoint_path(job.run_dir, "last")
    save_weights(best, model)
    last.unlink(missing_ok=True)
    try:
        os.link(best, last)  # the same weights: no second copy of the memory
    except OSError:
        save_weights(last, model)
    plot_losses(byol_history, job.run_dir / LOSS_PLOT_FILE, ("loss",))  # VINN's only trained part: BYOL
    best_val = min((v for _, v in history["val"]), default=math.inf)
    return TrainResult(run_dir=job.run_dir, step=0, history=history, best_val=best_val, model=model)


def _byol_encoder(job: _Job) -> tuple[dict[str, torch.Tensor], dict[str, list[list[float]]]]:
    """The BYOL-trained ImageEncoder's state dict and the stage's loss history; the stage is
    trained into job.byol_dir unless it is finished there."""
    from alohakit.policies.baselines.byol import byol_loss, byol_optimizer

    stage, cfg = job.byol_dir, job.byol
    shared = stage != stage_dir(job.run_dir, "byol")
    stage.mkdir(parents=True, exist_ok=True)
    with open(stage / STAGE_LOCK_FILE, "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another run training this shared stage: wait for it
        _claim_stage(stage, _stage_identity(job))
        if not (stage / CONFIG_FILE).is_file():
            frames = job.datasets(cfg, chunk_size=1)
            steps = max(1, math.ceil(cfg.epochs * len(frames[0]) / cfg.batch_size))
            logger.info("BYOL stage: %d epochs of %d frames, %d steps into %s", cfg.epochs, len(frames[0]), steps,
                        stage)
            # a shared stage is continued by whichever run comes next, resumed or not
            restoring = train_state_path(stage).is_file() if shared else job.restoring(stage)
            model = job.model("byol", cfg, restoring).to(job.device)
            result = _fit(job, model, byol_optimizer(model, cfg), frames,
                          lambda out, batch: byol_loss(out, batch, cfg), ("loss",),
                          (stage, dataclasses.replace(job.train, steps=steps), cfg),
                          after_step=model.update_moving_average, restoring=restoring)
            save_baseline(stage, "byol", result.model.cpu(), cfg)  # its config.json last: the stage is done
        else:
            logger.info("BYOL stage: finished in %s, kept", stage)
        model, _ = load_baseline(stage)
        history = load_train_state(train_state_path(stage))["history"]
    return model.encoder.state_dict(), history


def _stage_identity(job: _Job) -> dict[str, object]:
    """What makes two runs' BYOL stages the same training."""
    return {"data_dir": str(Path(job.train.data_dir).resolve()),
            "train_episodes": [info.name for info in job.prepared.train_episodes],
            "seed": job.train.seed, "precision": job.train.precision, "device": job.device.type,
            "byol": job.byol.to_dict()}


def _claim_stage(stage: Path, identity: dict[str, object]) -> None:
    """Write STAGE_FILE into a new stage; refuse a stage begun for other settings."""
    path = stage / STAGE_FILE
    if not path.is_file():  # a new stage, or one written before STAGE_FILE existed
        if not (stage / CONFIG_FILE).is_file():
            path.write_text(json.dumps(identity, indent=1) + "\n")
        return
    stored = json.loads(path.read_text())
    differ = [key for key in identity if stored.get(key) != identity[key]]
    if differ:
        raise ValueError(f"the BYOL stage in {stage} was trained for other settings ({', '.join(differ)} differ, "
                         f"see {path}); give this run its own byol_dir or remove that folder")


def _actions(dataset) -> np.ndarray:
    """(M, A) normalized actions of every frame of a ChunkDataset (for the action bins)."""
    return dataset.__getitems__(np.arange(len(dataset)))["action"][:, 0].numpy()
