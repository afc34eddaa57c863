"""Scripted-demonstration success after the joint-space replay, over seeded episodes.

Physics only (no cameras). Prints per task: replay successes, mocap-rollout successes, the
distribution of the highest reward stage and of the stage at the last step (a transfer
whose cube fell after the hand-over touch still scores 4 as its highest), and the
comparison with the targets below (of 200 seeded episodes on the pinned MuJoCo).

    python benchmarks/bench_scripted_success.py --episodes 200
"""

from __future__ import annotations

import argparse
import collections
import time

import mujoco

from alohakit.scripted import scripted_episode
from alohakit.sim import TASK_NAMES, SimSpec

#: Lowest replay success rate each task should reach.
TARGETS = {"transfer_cube": 0.99, "insertion": 0.95}


def peg_in_socket(env_state) -> bool:
    """Insertion: the peg (0.12 m long) ends inside the socket tube and up to its pin
    (+-0.04 m): centres within 0.105 m along x and 8 mm across (the tube's clearance)."""
    rel = env_state[:3] - env_state[7:10]
    return bool(abs(rel[0]) < 0.105 and abs(rel[1]) < 0.008 and abs(rel[2]) < 0.008)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200, help="seeds 0..N-1 per task")
    parser.add_argument("--tasks", nargs="+", default=list(TASK_NAMES), choices=TASK_NAMES,
                        help="tasks to measure")
    parser.add_argument("--first-seed", type=int, default=0, help="first seed")
    args = parser.parse_args()
    last = args.first_seed + args.episodes - 1
    print(f"mujoco {mujoco.__version__}, seeds {args.first_seed}..{last}")
    for task in args.tasks:
        start = time.perf_counter()
        replay_ok = mocap_ok = 0
        stages = collections.Counter()
        final_stages = collections.Counter()
        failed = []
        inserted = 0
        for seed in range(args.first_seed, args.first_seed + args.episodes):
            episode, result = scripted_episode(SimSpec(task, cameras=()), seed)
            inserted += task == "insertion" and peg_in_socket(episode.env_state[-1])
            replay_ok += result["success"]
            mocap_ok += result["mocap_success"]
            stages[result["max_reward"]] += 1
            final_stages[result["final_reward"]] += 1
            if not result["success"]:
                failed.append((seed, result["max_reward"], result["mocap_max_reward"]))
        rate = replay_ok / args.episodes
        target = TARGETS.get(task, 1.0)
        verdict = "meets" if rate >= target else "MISSES"
        print(
            f"{task}: replay success {replay_ok}/{args.episodes} = {rate:.1%} "
            f"({verdict} the target {target:.0%}); "
            f"mocap rollout {mocap_ok}/{args.episodes}; "
            f"replay max stage counts {dict(sorted(stages.items()))}, "
            f"stage at the last step {dict(sorted(final_stages.items()))}; "
            f"{time.perf_counter() - start:.0f} s"
        )
        if task == "insertion":
            print(f"  peg inside the socket at the last recorded step: {inserted}/{args.episodes}")
        if failed:
            print(f"  failed (seed, replay max stage, mocap max stage): {failed}")


if __name__ == "__main__":
    main()
