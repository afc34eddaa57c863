"""``alohakit eval``: roll out a trained policy in the sim (in parallel) or on the robot."""

from __future__ import annotations

import argparse
import os

from alohakit.devices import DEVICES
from alohakit.evaluate import DEFAULT_EVAL_SEED
from alohakit.evaluate_run import DEFAULT_VIDEO_SIZE, SIM_ENVS, format_summary, rollout_line, run_eval
from alohakit.policies.config import PRECISIONS
from alohakit.sim.render import RENDER_MODES
from alohakit.sim.suite import TASK_NAMES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", required=True, help="run directory written by `alohakit train --out`")
    parser.add_argument("--task", help=f"sim task, one of {', '.join(TASK_NAMES)}, or with --rig "
                        "any name (default: the task recorded in the run's training episodes)")
    parser.add_argument("--episodes", type=int, default=50, help="number of rollouts (paper: 50 per seed)")
    parser.add_argument("--seed", type=int, default=DEFAULT_EVAL_SEED,
                        help="seed of the first rollout; rollout i uses seed + i. Must not overlap the "
                        f"training episodes' seeds (checked; default {DEFAULT_EVAL_SEED})")
    parser.add_argument("--checkpoint", choices=("best", "last"), default="best",
                        help="best: lowest validation loss (the paper's choice); last: the final weights")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--temporal-ensemble", type=float, metavar="M",
                      help="query every step and average the overlapping chunks with weights exp(-M*i), "
                      "i = 0 the oldest (paper: 0.01)")
    mode.add_argument("--query-every", type=int, metavar="N",
                      help="without ensembling: query every N steps and execute the chunk open loop "
                      "(default: the chunk size)")
    parser.add_argument("--videos", type=int, default=1, help="write an mp4 of the first K rollouts")
    parser.add_argument("--video-size", default="x".join(map(str, DEFAULT_VIDEO_SIZE)), metavar="HxW",
                        help="camera size for the videos of a policy that reads no camera "
                        "(image policies are filmed through their own cameras)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="parallel rollout processes, one torch thread each (default: all cores)")
    parser.add_argument("--out", help="results JSON (default RUN/eval_<checkpoint>_<mode>.json; videos in "
                        "a folder next to it)")
    parser.add_argument("--episode-len", type=int, help="steps per rollout (default: the training episodes' "
                        "recorded length, else 400; one that differs from the recording is refused)")
    parser.add_argument("--render", choices=RENDER_MODES, help="sim render mode (default: the training "
                        "episodes' recorded one, else fast; one that differs from the recording is refused)")
    parser.add_argument("--device", default="cpu", choices=DEVICES, help="where the policy runs")
    parser.add_argument("--precision", default="fp32", choices=PRECISIONS, help="inference precision")
    parser.add_argument("--overlap", action="store_true",
                        help="compute the next chunk in a background thread while the current one executes, "
                        "so a model slower than 20 ms never stalls the 50 Hz loop (with --temporal-ensemble: "
                        "ensemble the chunks that have arrived); the sim then steps in real time")
    parser.add_argument("--overlap-delay", type=int, metavar="D",
                        help="with --overlap: planned steps from an observation to the use of its chunk "
                        "(default: the steps the rollout's first chunk took)")
    parser.add_argument("--env", choices=SIM_ENVS, default="alohakit",
                        help="the sim to roll out in: alohakit's, or gym-aloha's own env (their physics, "
                        "reset, top camera and success, as in LeRobot's evaluations; 480x640 top camera only)")
    parser.add_argument("--rig", metavar="FILE",
                        help="roll out on the real robot of this rig file instead of the sim (serial; "
                        "the robot paces itself at 50 Hz; the robot has no reward, so you are asked after "
                        "each rollout whether it succeeded)")


def _size(text: str) -> tuple[int, int]:
    try:
        height, width = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--video-size must be HxW, e.g. 240x320, got {text!r}") from None
    return height, width


def _ask_success(number: int) -> bool:
    """The operator's verdict on a real rollout (the robot reports no reward)."""
    while True:
        answer = input(f"rollout {number}: did it succeed? [y/n] ").strip().lower()
        if answer in ("y", "yes", "n", "no"):
            return answer.startswith("y")


def _check(args: argparse.Namespace) -> None:
    """Reject bad options before anything is loaded, naming the option."""
    for option, value, low in (("--episodes", args.episodes, 1), ("--workers", args.workers, 1),
                               ("--episode-len", args.episode_len, 1), ("--videos", args.videos, 0),
                               ("--query-every", args.query_every, 1), ("--overlap-delay", args.overlap_delay, 1)):
        if value is not None and value < low:
            kind = "a positive integer" if low == 1 else "an integer >= 0"
            raise ValueError(f"{option} must be {kind}, got {value}")
    if args.overlap and args.query_every is not None:
        raise ValueError("--overlap queries the model whenever it is free; drop --query-every")
    if args.overlap_delay is not None and not args.overlap:
        raise ValueError("--overlap-delay needs --overlap")


def run(args: argparse.Namespace) -> int:
    if args.rig is None:
        return _run(args)
    from alohakit.commands._rig_session import ctrl_c_as_interrupt
    from alohakit.hardware.safety import terminate_as_interrupt

    # On the robot `kill` (SIGTERM) holds the followers like Ctrl-C, and both exit 130.
    with terminate_as_interrupt(), ctrl_c_as_interrupt():
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    _check(args)
    video_size = _size(args.video_size)
    if args.rig is not None:
        args.workers = 1  # one robot: rollouts are serial
    done = []

    def progress(r) -> None:
        done.append(r)
        if args.rig is None:
            print(rollout_line(len(done), args.episodes, r), flush=True)

    def judge(r) -> bool:
        return _ask_success(len(done) + 1)

    results = run_eval(
        args.run, task=args.task, episodes=args.episodes, seed=args.seed, checkpoint=args.checkpoint,
        temporal_ensemble=args.temporal_ensemble, query_every=args.query_every, videos=args.videos,
        video_size=video_size, workers=args.workers, out=args.out, episode_len=args.episode_len, render=args.render,
        device=args.device, precision=args.precision, rig=args.rig, env=args.env, progress=progress,
        judge=judge if args.rig is not None else None, overlap=args.overlap, overlap_delay=args.overlap_delay,
    )
    print(format_summary(results))
    return 0
