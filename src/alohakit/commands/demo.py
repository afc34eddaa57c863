"""``alohakit demo``: the whole loop on the embedded defaults, on a CPU, in a few minutes.

Records scripted Transfer Cube episodes, trains the ``state`` preset (qpos and the
privileged cube pose, no images) briefly, evaluates it in the sim with a video of the first
rollout, and prints where everything is. Rerunning with the same ``--out`` reuses what is
already there (the recorder and the trainer both resume).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

TASK = "transfer_cube"
#: The state preset reads no image, but the recorder stores at least one camera: the
#: smallest frames keep recording cheap.
RECORD_CAMERA, RECORD_SIZE = "top", (48, 64)
VIDEO_SIZE = (240, 320)
#: The command that reproduces the paper's setting on a GPU (README, "Reproduce the paper").
PAPER_COMMAND = (
    "alohakit record-sim --task transfer_cube --episodes 50 --out data/transfer_cube --cameras top && "
    "alohakit train --data data/transfer_cube --preset paper --steps 10000 --device cuda --out runs/paper && "
    "alohakit eval --run runs/paper --episodes 50 --temporal-ensemble 0.01 --device cuda"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="demo_out", help="folder for the data, the run and the results "
                        "(default: demo_out; reused and resumed if it exists)")
    parser.add_argument("--episodes", type=int, default=10, help="scripted episodes to record")
    parser.add_argument("--steps", type=int, default=200, help="training steps of the state preset")
    parser.add_argument("--eval-episodes", type=int, default=10, help="evaluation rollouts")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="processes for recording and evaluation (default: all cores)")


def format_minutes(seconds: float) -> str:
    """``125.4`` -> ``"2 min 5 s"``: rounded to whole seconds first, so 59.6 s is "1 min 0 s"."""
    minutes, secs = divmod(round(seconds), 60)
    return f"{minutes} min {secs} s"


def _check(args: argparse.Namespace) -> None:
    """Reject bad options before anything runs, naming the option."""
    for option in ("episodes", "steps", "eval_episodes", "workers"):
        value = getattr(args, option)
        if value < 1:
            raise ValueError(f"--{option.replace('_', '-')} must be a positive integer, got {value}")


def run(args: argparse.Namespace) -> int:
    import logging

    _check(args)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    from alohakit.checkpoint import LOSS_PLOT_FILE, train_state_path
    from alohakit.evaluate_run import format_summary, rollout_line, run_eval
    from alohakit.policies.config import make_config
    from alohakit.record_sim import RecordConfig, record
    from alohakit.sim.spec import SimSpec
    from alohakit.train import TrainConfig, train

    out = Path(args.out)
    data_dir, run_dir = out / "data", out / "run"
    start = time.perf_counter()
    timings = {}
    # The README gives the time measured on the project's 2-core CPU; the per-phase times
    # are printed at the end.
    print("alohakit demo: scripted data -> ACT (state preset) -> evaluation; a few minutes on a "
          "2-core CPU", flush=True)

    print(f"[1/3] recording {args.episodes} scripted {TASK} episodes into {data_dir}", flush=True)
    t = time.perf_counter()
    sim = SimSpec(TASK, cameras=(RECORD_CAMERA,), height=RECORD_SIZE[0], width=RECORD_SIZE[1])
    record(data_dir, RecordConfig(sim, args.episodes), workers=args.workers)
    timings["record"] = time.perf_counter() - t

    print(f"[2/3] training the state preset for {args.steps} steps into {run_dir}", flush=True)
    t = time.perf_counter()
    cfg = TrainConfig(data_dir=str(data_dir), steps=args.steps, val_every=max(1, args.steps // 4), device="cpu")
    result = train(make_config("state"), cfg, run_dir, resume=train_state_path(run_dir).exists())
    timings["train"] = time.perf_counter() - t
    print(f"      trained {result.step} steps; {result.summary()}", flush=True)

    print(f"[3/3] evaluating on {args.eval_episodes} rollouts ({args.workers} workers)", flush=True)
    t = time.perf_counter()
    done = []

    def progress(r) -> None:
        done.append(r)
        print("      " + rollout_line(len(done), args.eval_episodes, r), flush=True)

    results = run_eval(run_dir, task=TASK, episodes=args.eval_episodes, videos=1, video_size=VIDEO_SIZE,
                       workers=args.workers, out=out / "results.json", progress=progress)
    timings["eval"] = time.perf_counter() - t
    total = time.perf_counter() - start

    print()
    print(format_summary(results))
    print(f"run (config, checkpoints, loss curve {run_dir / LOSS_PLOT_FILE}): {run_dir}")
    print("time: " + ", ".join(f"{k} {format_minutes(v)}" for k, v in timings.items()) + f"; total {format_minutes(total)}")
    print("The demo trains briefly on a few episodes, so its success rate is far below the paper's.")
    print(f"The paper's setting on a GPU:\n  {PAPER_COMMAND}")
    return 0
