"""``alohakit plot EPISODE.hdf5 -o joints.png``: qpos against action for all 14 dimensions.

One panel per dimension, left arm in the left column and right arm in the right, joints
top to bottom (names from ``alohakit.robot.STATE_NAMES``); time in seconds at the
recording's fps. A gap between the two curves is the tracking error of the position
controllers (the gripper's is large by design: the commanded range exceeds the reachable).
"""

from __future__ import annotations

import argparse

import numpy as np

from alohakit.data.hdf5 import EpisodeFile
from alohakit.data.video import episode_fps
from alohakit.robot import ARM_JOINTS, STATE_DIM, STATE_NAMES


def plot_joints(qpos: np.ndarray, action: np.ndarray, fps: float, title: str = ""):
    """Figure of qpos (solid) and action (dashed), (T, 14) each, one panel per dimension.

    Returns:
        The matplotlib Figure; each dimension's axes is titled with its STATE_NAMES entry.
    """
    import matplotlib

    matplotlib.use("Agg")  # files only: no display needed
    import matplotlib.pyplot as plt

    rows = len(ARM_JOINTS) + 1  # 6 joints and the gripper per arm
    fig, grid = plt.subplots(rows, 2, figsize=(11, 2 * rows), sharex=True, squeeze=False)
    time = np.arange(len(qpos)) / fps
    # Panel i in the order of STATE_NAMES: left arm down column 0, right arm down column 1.
    axes = [grid[i % rows, i // rows] for i in range(STATE_DIM)]
    for i, ax in enumerate(axes):
        ax.plot(time, qpos[:, i], label="qpos", linewidth=1.2)
        ax.plot(time, action[:, i], label="action", linewidth=1.0, linestyle="--")
        ax.set_title(STATE_NAMES[i], fontsize=9)
        ax.tick_params(labelsize=7)
    for ax in grid[-1]:
        ax.set_xlabel("time (s)")
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("episode", metavar="EPISODE.hdf5", help="an ACT-format episode (original or compressed)")
    parser.add_argument("-o", "--output", required=True, metavar="OUT.png",
                        help="image to write (the format follows the suffix: png, pdf, svg)")
    parser.add_argument("--dpi", type=int, default=100, help="resolution of raster output (default: 100)")


def run(args: argparse.Namespace) -> int:
    with EpisodeFile(args.episode) as ef:
        fig = plot_joints(ef.qpos, ef.action, episode_fps(ef), title=str(ef.path.name))
    fig.savefig(args.output, dpi=args.dpi)
    print(f"{args.output}: qpos and action of {STATE_DIM} dimensions")
    return 0
