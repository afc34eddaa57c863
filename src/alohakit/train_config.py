"""How to train: the settings of `alohakit.train.train` besides the ACT config.

Its own module, free of torch, so that ``alohakit train`` can check its options before the
heavy imports.
"""

from __future__ import annotations

from dataclasses import dataclass

from alohakit.policies.config import PRECISIONS

#: Default share of the available RAM that decoded images may take.
DEFAULT_MEMORY_FRACTION = 0.5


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
                kind = "an integer >= 0" if name == "val_every" else "a positive integer"
                raise ValueError(f"{name} must be {kind}, got {value!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.grad_clip is not None and not self.grad_clip > 0:
            raise ValueError(f"grad_clip must be > 0 (or None for no clipping), got {self.grad_clip!r}")
        if not 0 < self.memory_fraction <= 1:
            raise ValueError(f"memory_fraction must be in (0, 1], got {self.memory_fraction!r}")
