"""Figures of a training run (the loss curves a run directory holds as loss.png)."""

from __future__ import annotations

import os


def plot_losses(history: dict[str, list[list[float]]], path: str | os.PathLike) -> None:
    """Training loss per step (and its running mean) and validation loss, log scale."""
    import numpy as np
    from matplotlib.figure import Figure  # no pyplot: leaves the caller's backend alone

    fig = Figure(figsize=(8, 4.5))
    ax = fig.subplots()
    if history["train"]:
        train = np.asarray(history["train"])  # (n, 4): step, loss, l1, kl
        ax.plot(train[:, 0], train[:, 1], color="tab:blue", alpha=0.25, lw=0.8)
        width = max(1, len(train) // 50)
        smooth = np.convolve(train[:, 1], np.ones(width) / width, mode="valid")
        ax.plot(train[width - 1:, 0], smooth, color="tab:blue", label=f"train (mean of {width})")
    if history["val"]:
        val = np.asarray(history["val"])
        ax.plot(val[:, 0], val[:, 1], "o-", color="tab:orange", label="validation")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss (L1 + kl_weight * KL)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
