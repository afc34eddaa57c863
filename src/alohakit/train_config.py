"""How to train: the settings of `alohakit.train.train` besides the ACT config.

Its own module, free of torch, so that ``alohakit train`` can check its options before the
heavy imports.
"""

from __future__ import annotations

from dataclasses import dataclass

from alohakit.devices import TRAIN_PRECISIONS

#: Default share of the available RAM that decoded images may take.
DEFAULT_MEMORY_FRACTION = 0.5

#: Checkpoint selection: lowest validation loss, or highest success on validation rollouts.
SELECTIONS = ("loss", "success")

#: The first seed of the validation rollouts (rollout i: + i). Test rollouts start at
#: alohakit.evaluate.DEFAULT_EVAL_SEED (100_000) and recordings at 0: three disjoint sets.
VALIDATION_ROLLOUT_SEED = 200_000


@dataclass
class TrainConfig:
    """How to train (the policy's own hyperparameters live in `ACTConfig`).

    Attributes:
        data_dir: Folder of ACT-format episodes.
        steps: Total gradient steps (a resumed run continues up to this number).
        seed: Seeds the model init, the data order, dropout and the CVAE noise (each
            rank of a DDP job draws its own dropout and noise from seed and its rank).
        split_seed: Seeds the episode-level train/validation split alone, so runs of
            several training seeds share one split.
        val_fraction: Share of the episodes held out for validation (original: 0.2);
            0 trains on all and makes the last checkpoint the best.
        val_every: Steps between validations (and saves of the last checkpoint).
        val_samples: Timesteps of the validation episodes used for the validation loss;
            the same ones every time, so successive values compare.
        grad_clip: Max global gradient norm; None does not clip (the original).
        device: "auto", "cpu", "cuda" or "mps".
        precision: "fp32", "bf16" autocast (weights and optimizer stay fp32), or "auto":
            bf16 where the hardware has it (alohakit.devices.resolve_precision); `train`
            stores the resolved one in config.json.
        num_workers: DataLoader worker processes; None: 0 when the images are held in
            memory (a batch is one gather), else min(8, CPU count).
        memory_fraction: Share of the available RAM the decoded images may take (per
            process on this machine) before frames are read from the files instead.
        log_every: Steps between loss logs (the loss is fetched from the device then).
        eval_every: Steps between success measurements on validation rollouts (0: never;
            needs the rollout probe that `alohakit.protocol.success_probe` makes).
        eval_episodes: Validation rollouts per measurement (seeds VALIDATION_ROLLOUT_SEED + i).
        select: Which checkpoint is "best": the lowest validation "loss" (the paper; the
            CVAE's posterior z, not the z = 0 used at inference) or the highest validation
            "success" (needs eval_every).
        action_offset: Sample t pairs obs[t] with action[t + action_offset ...]: 0 for
            alohakit's recordings; see docs/ARCHITECTURE.md, "Episodes on disk", for data
            recorded the original's way.
    """

    data_dir: str
    steps: int
    seed: int = 0
    val_fraction: float = 0.2
    val_every: int = 500
    val_samples: int = 64
    grad_clip: float | None = None
    device: str = "auto"
    precision: str = "auto"
    num_workers: int | None = None
    memory_fraction: float = DEFAULT_MEMORY_FRACTION
    log_every: int = 10
    split_seed: int = 0
    eval_every: int = 0
    eval_episodes: int = 10
    select: str = "loss"
    action_offset: int = 0

    def __post_init__(self) -> None:
        zero_ok = ("val_every", "eval_every", "action_offset")
        for name in ("steps", "val_every", "val_samples", "log_every", *zero_ok[1:], "eval_episodes"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < (0 if name in zero_ok else 1):
                kind = "an integer >= 0" if name in zero_ok else "a positive integer"
                raise ValueError(f"{name} must be {kind}, got {value!r}")
        if self.precision not in TRAIN_PRECISIONS:
            raise ValueError(f"precision must be one of {TRAIN_PRECISIONS}, got {self.precision!r}")
        if self.select not in SELECTIONS:
            raise ValueError(f"select must be one of {SELECTIONS}, got {self.select!r}")
        if self.select == "success" and not self.eval_every:
            raise ValueError("select='success' needs eval_every > 0 (success on validation rollouts)")
        if self.grad_clip is not None and not self.grad_clip > 0:
            raise ValueError(f"grad_clip must be > 0 (or None for no clipping), got {self.grad_clip!r}")
        if not 0 < self.memory_fraction <= 1:
            raise ValueError(f"memory_fraction must be in (0, 1], got {self.memory_fraction!r}")
