"""Env steps per second: alohakit's sim env against gym-aloha's, same task, same process.

gym-aloha renders three cameras (top, angle, front_close) at 480x640 with the stock
settings on every step (get_observation in gym_aloha/tasks/sim.py). Measured here: our env physics only, with the
top camera at 480x640 stock and fast, and with the same three cameras stock (parity
check); then the ratios. Timings on a shared machine are noisy: compare the ratios.

    python benchmarks/bench_env_speed.py --steps 50
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")  # dm_control (gym-aloha) reads it at import

from alohakit.robot import start_qpos  # noqa: E402
from alohakit.sim import TASK_NAMES, SimSpec, make_env  # noqa: E402

GYM_ALOHA_IDS = {
    "transfer_cube": "gym_aloha/AlohaTransferCube-v0",
    "insertion": "gym_aloha/AlohaInsertion-v0",
}
THREE = ("top", "angle", "front_close")


def steps_per_second(env, steps: int) -> float:
    env.reset(seed=0)
    action = start_qpos()
    env.step(action)  # warm up (first render allocates)
    start = time.perf_counter()
    for _ in range(steps):
        env.step(action)
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=50, help="steps per rendered configuration")
    parser.add_argument("--physics-steps", type=int, default=1000, help="steps for physics only")
    parser.add_argument("--task", default="transfer_cube", choices=[t for t in TASK_NAMES if t in GYM_ALOHA_IDS])
    args = parser.parse_args()

    import gymnasium as gym
    import gym_aloha  # noqa: F401  (registers its ids)

    results = {}
    configs = [
        ("alohakit physics only", dict(cameras=()), args.physics_steps),
        ("alohakit top 480x640 stock", dict(cameras=("top",), render="stock"), args.steps),
        ("alohakit top 480x640 fast", dict(cameras=("top",), render="fast"), args.steps),
        ("alohakit top+angle+front_close stock", dict(cameras=THREE, render="stock"), args.steps),
    ]
    for name, kwargs, steps in configs:
        env = make_env(SimSpec(args.task, **kwargs))
        results[name] = steps_per_second(env, steps)
        env.close()
    env = gym.make(GYM_ALOHA_IDS[args.task])
    results["gym-aloha (renders top+angle+front_close stock)"] = steps_per_second(env, args.steps)
    env.close()

    base = results["gym-aloha (renders top+angle+front_close stock)"]
    print(f"task {args.task}; {args.steps} rendered steps, "
          f"{args.physics_steps} physics steps per config")
    for name, rate in results.items():
        print(f"  {name:50s} {rate:9.1f} steps/s  {1000 / rate:8.2f} ms/step  "
              f"{rate / base:7.1f}x gym-aloha")
    print(
        "parity, same three cameras stock: "
        f"{results['alohakit top+angle+front_close stock'] / base:.2f}x; "
        f"fast top-only: {results['alohakit top 480x640 fast'] / base:.1f}x (target >= 10x)"
    )


if __name__ == "__main__":
    main()
