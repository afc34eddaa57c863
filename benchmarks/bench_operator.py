"""Scripted against human-like demonstrations (record-sim --operator scripted|human): action
variance across episodes at matched phase, modes of the hand-over point, mean episode
length and the success rate after the joint replay.

    MUJOCO_GL=egl python benchmarks/bench_operator.py [--task transfer_cube] [--episodes 20] [--workers 2]

Episodes are recorded at 24x32 (the images play no part in the figures).

KNOWN ISSUE: handover_point() does not yet find the hand-over step (the scripted data, whose
meeting point is fixed, shows 8 "modes" and 6 cm spread), so the modes and spread columns
are not meaningful until it is fixed; success, length and variance are.
"""

from __future__ import annotations

import argparse
import functools
import multiprocessing

import numpy as np

PHASES = 100
GAP_M = 0.03  # hand-over points farther apart than this (single linkage) are different modes


def one(seed: int, task: str, operator: str):
    from alohakit.scripted import scripted_episode
    from alohakit.sim import SimSpec
    from alohakit.sim.human_operator import human_episode_len

    length = human_episode_len(task) if operator == "human" else None
    episode, info = scripted_episode(SimSpec(task, cameras=("top",), height=24, width=32, episode_len=length), seed,
                                     operator)
    return episode.action, episode.env_state, info["success"]


def handover_point(action: np.ndarray, env_state: np.ndarray, task: str) -> np.ndarray:
    """Transfer: the cube when the right gripper starts to open after its grasp; insertion:
    the peg at the end."""
    if task != "transfer_cube":
        return env_state[-1, :3]
    right = action[:, 13]
    closed = np.flatnonzero(right < 0.2)
    opening = [t for t in range(closed[0], len(right)) if right[t] > 0.5] if closed.size else []
    return env_state[opening[0] if opening else -1, :3]


def modes(points: np.ndarray) -> int:
    """Clusters of single linkage at GAP_M."""
    n = len(points)
    label = list(range(n))
    for i in range(n):
        for j in range(i + 1, n):
            if np.linalg.norm(points[i] - points[j]) < GAP_M:
                old, new = label[j], label[i]
                label = [new if x == old else x for x in label]
    return len(set(label))


def stats(task: str, operator: str, episodes: int, workers: int) -> dict:
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        runs = pool.map(functools.partial(one, task=task, operator=operator), range(episodes))
    kept = [(a, s) for a, s, ok in runs if ok]
    phased = np.stack([a[np.linspace(0, len(a) - 1, PHASES).round().astype(int)] for a, _ in kept])
    points = np.stack([handover_point(a, s, task) for a, s in kept])
    return {"success": f"{len(kept)}/{episodes}", "length": np.mean([len(a) for a, _ in kept]),
            "var": float(phased.var(axis=0).mean()), "modes": modes(points),
            "spread_cm": 100 * float(points.std(axis=0).max())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="transfer_cube")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    print(f"{args.task}, {args.episodes} seeds per operator")
    print("| operator | success after replay | mean length | action variance at matched phase (rad^2) | "
          "hand-over modes | hand-over spread (cm, max axis std) |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for operator in ("scripted", "human"):
        s = stats(args.task, operator, args.episodes, args.workers)
        print(f"| {operator} | {s['success']} | {s['length']:.0f} | {s['var']:.4f} | {s['modes']} | {s['spread_cm']:.1f} |")


if __name__ == "__main__":
    main()
