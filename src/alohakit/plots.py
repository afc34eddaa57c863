"""Figures of a training run: loss.png (each logged loss term in its own panel, train and
validation) and success.png (success on the validation rollouts during training)."""

from __future__ import annotations

import os
from collections.abc import Sequence

#: What each logged quantity is, for the panel titles (ACT's, then the baselines').
LOSS_TERMS = {
    "loss": "total loss",
    "l1": "L1: masked mean |action - target| over the chunk (normalized units)",
    "kl": "KL(q(z | actions, qpos) || N(0, I)), summed over z (loss = L1 + kl_weight * KL)",
    "ce": "cross-entropy of the action bins",
    "focal": "focal loss of the action bins",
    "offset_mse": "MSE of the bin offsets",
}

_SOURCES = ("train: training mode (dropout), posterior z sampled; validation: eval mode, "
            "posterior z of a fixed noise, held-out episodes")


def plot_losses(history: dict[str, list[list[float]]], path: str | os.PathLike,
                names: Sequence[str] = ("loss", "l1", "kl")) -> None:
    """One panel per logged term (`names`: the history's columns after the step; ACT's total
    is the sum of the others, so its panels are L1 and KL): the training value per step with
    its running mean, and the validation value, log scale."""
    import numpy as np
    from matplotlib.figure import Figure  # no pyplot: leaves the caller's backend alone

    names = list(names)
    shown = [n for n in names if n != "loss"] if {"l1", "kl"} <= set(names) else names
    fig = Figure(figsize=(6 * len(shown), 4.5))
    axes = np.atleast_1d(fig.subplots(1, len(shown)))
    train = np.asarray(history.get("train") or np.zeros((0, len(names) + 1)))
    val = np.asarray(history.get("val") or np.zeros((0, len(names) + 1)))
    for ax, name in zip(axes, shown):
        column = 1 + names.index(name)
        if len(train):
            ax.plot(train[:, 0], train[:, column], color="tab:blue", alpha=0.25, lw=0.8)
            width = max(1, len(train) // 50)
            smooth = np.convolve(train[:, column], np.ones(width) / width, mode="valid")
            ax.plot(train[width - 1:, 0], smooth, color="tab:blue", label=f"train (mean of {width} steps)")
        if len(val) and val.shape[1] > column:
            ax.plot(val[:, 0], val[:, column], "o-", color="tab:orange", label="validation")
        if len(train) and np.all(train[:, column] > 0):
            ax.set_yscale("log")
        ax.set_title(LOSS_TERMS.get(name, name), fontsize=9, wrap=True)
        ax.set_xlabel("step")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(_SOURCES if "kl" in names else "train: training mode; validation: eval mode, held-out episodes",
                 fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def plot_success(success: list[list[float]], path: str | os.PathLike) -> None:
    """Success rate on the validation rollouts ([step, rate] rows) against the step."""
    import numpy as np
    from matplotlib.figure import Figure

    rows = np.asarray(success, dtype=float).reshape(-1, 2)
    fig = Figure(figsize=(7, 4))
    ax = fig.subplots()
    ax.plot(rows[:, 0], 100 * rows[:, 1], "o-", color="tab:green")
    ax.set_ylim(-2, 102)
    ax.set_xlabel("step")
    ax.set_ylabel("success on validation rollouts (%)")
    ax.set_title("policy rollouts (z = 0, chunked) on the validation seeds, not the test seeds", fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
