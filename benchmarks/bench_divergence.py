"""How often the joint-space model's physics diverges under commands inside the action
bounds: random joint targets, each held for a few steps, given as a jump or approached in a
straight line over the same steps (the same targets, so the difference is the jump).

A step in which MuJoCo reset a diverged state counts in ``info["unstable_steps"]``
(alohakit.sim.env); an episode with one is "diverged". Physics only (no cameras).

    python benchmarks/bench_divergence.py --episodes 10 --steps 200 --hold 10
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from alohakit.sim import TASK_NAMES, SimSpec, make_env


def diverged_episodes(task: str, episodes: int, steps: int, hold: int, smooth: bool, seed: int) -> int:
    """Episodes (reset seeds 0..episodes-1) in which the physics diverged; the targets
    come from one generator seeded ``seed``, so both ways see the same targets."""
    env = make_env(SimSpec(task, cameras=(), episode_len=steps))
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    count = 0
    for episode in range(episodes):
        obs, _ = env.reset(seed=episode)
        previous, target = obs["qpos"], obs["qpos"]
        for t in range(steps):
            if t % hold == 0:
                previous, target = target, rng.uniform(low, high)
            action = previous + (target - previous) * ((t % hold + 1) / hold) if smooth else target
            _, _, _, _, info = env.step(action)
        count += info["unstable_steps"] > 0
    env.close()
    return count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10, help="episodes per task and way")
    parser.add_argument("--steps", type=int, default=200, help="steps per episode")
    parser.add_argument("--hold", type=int, default=10, help="steps per random target")
    parser.add_argument("--seed", type=int, default=0, help="seed of the targets' generator")
    args = parser.parse_args()
    # MuJoCo prints a warning line for every diverged step; the counts below say it all.
    devnull = os.open(os.devnull, os.O_WRONLY)
    saved = os.dup(1)
    for task in TASK_NAMES:
        sys.stdout.flush()
        os.dup2(devnull, 1)
        try:
            jumps = diverged_episodes(task, args.episodes, args.steps, args.hold, False, args.seed)
            lines = diverged_episodes(task, args.episodes, args.steps, args.hold, True, args.seed)
        finally:
            os.dup2(saved, 1)
        print(f"{task}: diverged in {jumps}/{args.episodes} episodes with jumps to the targets, "
              f"{lines}/{args.episodes} approaching them in {args.hold} steps "
              f"({args.steps} steps, a target every {args.hold}, generator seed {args.seed})")


if __name__ == "__main__":
    main()
