"""The episode-level train/validation split of a training run."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch


def split_episodes(
    paths: Sequence[Path], val_fraction: float, seed: int
) -> tuple[list[Path], list[Path]]:
    """Episode-level train/validation split, fixed by `seed`.

    The original holds out 20 % (tonyzhaozh/act utils.py, ``load_data``: ``train_ratio = 0.8``).

    With ``val_fraction > 0`` at least one episode goes to validation and one to training.

    Raises:
        ValueError: the fraction is outside [0, 1) or there are too few episodes to split.
    """
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    n = len(paths)
    n_val = 0 if val_fraction == 0 else max(1, round(n * val_fraction))
    if n - n_val < 1:
        raise ValueError(
            f"{n} episode(s) cannot be split with val_fraction={val_fraction}; record more "
            f"episodes or pass --val-fraction 0 (no validation)"
        )
    order = torch.randperm(n, generator=torch.Generator().manual_seed(seed)).tolist()
    val = sorted(order[:n_val])
    train = sorted(order[n_val:])
    return [paths[i] for i in train], [paths[i] for i in val]
