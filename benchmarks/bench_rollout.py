"""A chunked rollout's wall time with the cameras rendered every step against rendered only
when the policy reads them (`make_env(..., lazy_images=True)`, what evaluation uses), the
two envs alternating in one process: the `cpu` preset's ACT (top camera 120x160, chunk
k = 100, randomly initialised or a run's checkpoint: the time does not depend on the
weights), one torch thread as an evaluation worker has. Then the same with temporal
ensembling (the model every step), where both must cost the same. The ratio is the
figure; the seconds move with whatever else the machine runs.

    python benchmarks/bench_rollout.py --rollouts 3
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from alohakit.checkpoint import load_policy  # noqa: E402
from alohakit.evaluate import rollout  # noqa: E402
from alohakit.policies.act import build_act  # noqa: E402
from alohakit.policies.act_policy import ACTPolicy  # noqa: E402
from alohakit.policies.config import make_config  # noqa: E402
from alohakit.sim import SimSpec, make_env  # noqa: E402


def _policy(run: str | None, temporal_ensemble_m: float | None):
    if run is not None:
        return load_policy(run, "last", temporal_ensemble_m=temporal_ensemble_m)
    cfg = make_config("cpu")
    torch.manual_seed(0)
    stats = {key: {"mean": [0.0] * 14, "std": [1.0] * 14} for key in ("qpos", "action")}
    stats["action"]["std"] = [0.01] * 14  # a random model's chunk stays near the start pose
    return ACTPolicy(build_act(cfg), cfg, stats, temporal_ensemble_m=temporal_ensemble_m, precision="bf16")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rollouts", type=int, default=3, help="rollouts per env and mode (default 3)")
    parser.add_argument("--steps", type=int, default=400, help="steps per rollout (default 400)")
    parser.add_argument("--run", help="a run directory of the cpu preset (default: random weights)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    spec = SimSpec("transfer_cube", cameras=("top",), height=120, width=160, render="fast", episode_len=args.steps)
    envs = {lazy: make_env(spec, lazy_images=lazy) for lazy in (False, True)}
    try:
        for mode, m in (("chunked", None), ("temporal ensembling 0.01", 0.01)):
            policy = _policy(args.run, m)
            seconds: dict[bool, list[float]] = {False: [], True: []}
            for n in range(args.rollouts):
                for lazy, env in envs.items():
                    start = time.perf_counter()
                    rollout(env, policy, seed=300000 + n, episode_len=args.steps)
                    seconds[lazy].append(time.perf_counter() - start)
            every, lazy = np.median(seconds[False]), np.median(seconds[True])
            print(f"{mode}: a {args.steps}-step rollout takes {every:.2f} s rendering every step, {lazy:.2f} s "
                  f"rendering what the policy reads (medians of {args.rollouts}): {every / lazy:.2f}x")
    finally:
        for env in envs.values():
            env.close()


if __name__ == "__main__":
    main()
