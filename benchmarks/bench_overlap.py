"""Overlapped inference on the emulated rig: the `paper` preset (one 480x640 camera,
randomly initialised: the timing does not depend on the weights) behind `OverlappedPolicy`
in `alohakit eval --rig`'s loop (`alohakit.evaluate.rollout` on `make_real_env`), torch at
2 threads. The emulated motors run in a child process (real motors do not share the host's
CPU; it runs at nice -10 where allowed, for the same reason); the synthetic camera
threads run here.

Printed per run: the loop's rate and p99 period (the real env's deadline timer and the
policy's own view of it), the model's latency, the steps whose action came from an older
chunk than planned, misses, and the share of the machine's CPUs other processes took
(bench_act_speed.machine_cpu_s). For comparison, the same model run synchronously
(temporal ensembling, the model every step) for a few steps.

    python benchmarks/bench_overlap.py --steps 1500 --threads 2
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_act_speed import machine_cpu_s  # noqa: E402

from alohakit.evaluate import rollout  # noqa: E402
from alohakit.hardware.emulation.rig import emulated_rig  # noqa: E402
from alohakit.hardware.rig import load_rig, save_rig  # noqa: E402
from alohakit.hardware.session import ceremony  # noqa: E402
from alohakit.hardware.session.real_env import make_real_env  # noqa: E402
from alohakit.policies.act import build_act  # noqa: E402
from alohakit.policies.act_policy import ACTPolicy  # noqa: E402
from alohakit.policies.config import make_config  # noqa: E402
from alohakit.policies.overlapped import OverlappedPolicy  # noqa: E402

TARGET_RATE_HZ, TARGET_P99_MS = 49.5, 25.0


def _serve(conn, path: str) -> None:
    try:  # the emulator stands for motors, which answer whatever the host's CPUs do
        os.nice(-10)
    except OSError:
        pass
    with emulated_rig(load_rig(), operator=False, time_constant_s=0.05, preset="aloha", latency_timer_ms=1) as (rig, _):
        save_rig(rig, path)
        conn.send("ready")
        conn.recv()


def _policy(precision: str) -> ACTPolicy:
    cfg = make_config("paper", cameras=("cam_high",))
    torch.manual_seed(0)
    stats = {key: {"mean": [0.0] * 14, "std": [1.0] * 14} for key in ("qpos", "action")}
    # small action std: a random model's chunk stays near the start pose, inside the clamps
    stats["action"]["std"] = [0.01] * 14
    return ACTPolicy(build_act(cfg), cfg, stats, precision=precision)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=1500, help="steps per rollout (default 1500 = 30 s)")
    parser.add_argument("--rollouts", type=int, default=1)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--precision", default="bf16", choices=("fp32", "bf16"))
    parser.add_argument("--m", type=float, default=0.01, help="temporal ensembling m (default 0.01)")
    parser.add_argument("--delay", type=int, default=None, help="planned delay in steps (default measured)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    ceremony.START_MOVE_S, ceremony.GRIPPER_MOVE_S, ceremony.REST_MOVE_S = 0.5, 0.2, 0.5

    inner = _policy(args.precision)
    obs = {"qpos": np.zeros(14), "images": {"cam_high": np.zeros((480, 640, 3), np.uint8)}}
    for _ in range(3):
        inner.predict_chunk(obs)  # warm up: oneDNN primitives
    sync = []
    for _ in range(10):
        start = time.perf_counter()
        inner.predict_chunk(obs)
        sync.append(time.perf_counter() - start)
    print(f"paper preset, 1 camera 480x640, {args.precision}, {args.threads} threads: synchronous control step "
          f"median {np.median(sync) * 1e3:.1f} ms (the model every step caps the loop at "
          f"{1 / max(np.median(sync), 0.02):.1f} Hz)")

    path = os.path.join(tempfile.mkdtemp(), "emulated.toml")
    parent, child_end = mp.Pipe()
    child = mp.get_context("fork").Process(target=_serve, args=(child_end, path), daemon=True)
    child.start()
    parent.recv()
    policy = OverlappedPolicy(inner, temporal_ensemble_m=args.m, delay_steps=args.delay)
    env = make_real_env(path, cameras=("cam_high",), height=480, width=640, episode_len=args.steps)
    try:
        for n in range(args.rollouts):
            wall, own, machine = time.perf_counter(), time.process_time(), machine_cpu_s()
            result = rollout(env, policy, seed=n, episode_len=args.steps)
            wall = time.perf_counter() - wall
            others = (machine_cpu_s() - machine - (time.process_time() - own)) / (wall * (os.cpu_count() or 1))
            loop, stats = env.loop_stats, policy.stats()
            print(f"rollout {n}: {result.steps} steps; env deadline timer: {loop.line()}")
            print(f"  policy's view: {stats.line()}")
            print(f"  select_action p99 {np.percentile(result.latencies_s, 99) * 1e3:.2f} ms; others took "
                  f"{100 * max(others, 0):.0f} % of the machine's CPUs (the emulator child counts as other)")
            ok = loop.rate_hz >= TARGET_RATE_HZ and loop.p99_period_ms <= TARGET_P99_MS
            print(f"  target >= {TARGET_RATE_HZ} Hz, p99 <= {TARGET_P99_MS} ms: {'met' if ok else 'NOT met'}")
    finally:
        env.close()
        policy.close()
        parent.send("stop")
        child.join(timeout=5)


if __name__ == "__main__":
    main()
