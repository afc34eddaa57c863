"""Normalization statistics of a training set, stored with the run as JSON (never pickle).

qpos, action (and env_state for the state preset) are normalized per dimension with the
mean and the standard deviation over all frames of the training episodes, the standard
deviation clipped below at 1e-2 so that a joint that never moves is not blown up
(as tonyzhaozh/act utils.py ``get_norm_stats`` does: ``torch.clip(std, 1e-2, np.inf)``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

#: Lower bound on every standard deviation (tonyzhaozh/act utils.py, ``get_norm_stats``).
STD_MIN = 1e-2

#: Stats dict layout: key -> {"mean": [D], "std": [D]}, plain lists of floats.
Stats = dict[str, dict[str, list[float]]]


def compute_stats(arrays: dict[str, Sequence[np.ndarray]]) -> Stats:
    """Per-dimension mean and std (ddof 0) over all frames of all episodes.

    Args:
        arrays: key -> one (T_i, D) array per episode, e.g. ``{"qpos": [...], "action": [...]}``.

    Returns:
        key -> {"mean": [D], "std": [D]} with std clipped below at `STD_MIN`.

    Raises:
        ValueError: a key has no frames or episodes of different widths.
    """
    stats: Stats = {}
    for key, per_episode in arrays.items():
        widths = {a.shape[1] for a in per_episode if a.ndim == 2}
        if not per_episode or len(widths) != 1 or any(a.ndim != 2 for a in per_episode):
            shapes = [a.shape for a in per_episode]
            raise ValueError(
                f"stats for {key!r} need (T, D) arrays of one width D, got shapes {shapes}"
            )
        # float64 so that long datasets do not lose precision in the sums.
        frames = np.concatenate([np.asarray(a, dtype=np.float64) for a in per_episode])  # (sum T, D)
        if len(frames) == 0:
            raise ValueError(f"stats for {key!r}: the episodes hold no frames")
        std = np.maximum(frames.std(axis=0), STD_MIN)
        stats[key] = {"mean": frames.mean(axis=0).tolist(), "std": std.tolist()}
    return stats


def stats_arrays(stats: Stats, keys: Iterable[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The (mean, std) float32 arrays of `keys`, for normalizing ``(x - mean) / std``.

    Raises:
        ValueError: a key is missing from the stats.
    """
    out = {}
    for key in keys:
        if key not in stats:
            raise ValueError(
                f"normalization stats lack {key!r} (have {sorted(stats)}); "
                f"the run was trained without it, so its data does not match"
            )
        out[key] = (
            np.asarray(stats[key]["mean"], dtype=np.float32),
            np.asarray(stats[key]["std"], dtype=np.float32),
        )
    return out


def save_stats(path: str | os.PathLike, stats: Stats) -> None:
    """Write the stats as JSON (atomically: a temporary file renamed into place)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(stats, indent=1))
    os.replace(tmp, path)


def load_stats(path: str | os.PathLike) -> Stats:
    """Read stats written by `save_stats`, checking their layout.

    Raises:
        ValueError: the file is not a stats dict of equal-length mean/std lists.
    """
    path = Path(path)
    stats = json.loads(path.read_text())
    for key, entry in stats.items():
        if (
            not isinstance(entry, dict)
            or set(entry) != {"mean", "std"}
            or len(entry["mean"]) != len(entry["std"])
            or min(entry["std"], default=STD_MIN) < STD_MIN
        ):
            raise ValueError(
                f"{path}: entry {key!r} must be {{'mean': [D], 'std': [D]}} with every std >= "
                f"{STD_MIN}; the file is damaged or not an alohakit stats.json"
            )
    return stats
