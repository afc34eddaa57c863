"""``alohakit eval``: roll out a trained policy in the sim (in parallel) or on the robot."""

from __future__ import annotations

import argparse
import functools
import os
from pathlib import Path
from typing import Any

from alohakit.evaluate import DEFAULT_EVAL_SEED
from alohakit.sim.suite import TASK_NAMES as TABLE1_STAGES  # the sim tasks; to be renamed at its uses

DEFAULT_VIDEO_SIZE = (240, 320)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", required=True, help="run directory written by `alohakit train --out`")
    parser.add_argument("--task", help=f"sim task, one of {', '.join(sorted(TABLE1_STAGES))}, or with --rig "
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
    parser.add_argument("--episode-len", type=int, default=400, help="steps per rollout (paper: 400)")
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda", "mps", "auto"),
                        help="where the policy runs")
    parser.add_argument("--precision", default="fp32", choices=("fp32", "bf16"), help="inference precision")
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


def _training_data(run) -> tuple[str | None, tuple[int, int] | None, list[int]]:
    """Task, recorded image size (of the policy's first camera) and seeds of the run's
    episodes, as far as the data folder still says."""
    from alohakit.data.hdf5 import EpisodeFile

    data = run.data
    seeds = [s for key in ("train_seeds", "val_seeds") for s in (data.get(key) or []) if s is not None]
    episodes = [*(data.get("train_episodes") or []), *(data.get("val_episodes") or [])]
    first = Path(data.get("dir", "")) / episodes[0] if episodes else None
    if first is None or not first.is_file():
        return None, None, seeds
    with EpisodeFile(first) as f:
        task = f.attrs.get("task")
        size = f.image(run.policy.cameras[0], 0).shape[:2] if run.policy.cameras else None
    return (str(task) if task else None), size, seeds


def mode_name(temporal_ensemble: float | None, query_every: int | None) -> str:
    """A short label of the inference mode, for file names and tables."""
    if temporal_ensemble is not None:
        return f"te{temporal_ensemble:g}"
    return "chunked" if query_every is None else f"every{query_every}"


def run_eval(
    run_dir: str | os.PathLike,
    *,
    task: str | None = None,
    episodes: int = 50,
    seed: int = DEFAULT_EVAL_SEED,
    checkpoint: str = "best",
    temporal_ensemble: float | None = None,
    query_every: int | None = None,
    videos: int = 1,
    video_size: tuple[int, int] = DEFAULT_VIDEO_SIZE,
    workers: int = 1,
    out: str | os.PathLike | None = None,
    episode_len: int = 400,
    device: str = "cpu",
    precision: str = "fp32",
    rig: str | None = None,
    progress=None,
) -> dict[str, Any]:
    """Evaluate a run as ``alohakit eval`` does and write the results JSON (also used by
    ``alohakit demo`` and benchmarks/bench_learning.py).

    Returns:
        The results dict (with ``results_path`` added).
    """
    from alohakit import evaluate as ev
    from alohakit import metrics
    from alohakit.train import load_policy, load_run

    run = load_run(run_dir)
    data_task, data_size, training_seeds = _training_data(run)
    if task is None:
        if data_task is None:
            raise ValueError(f"{run_dir}: the training episodes do not name their task; pass --task")
        task = data_task
    elif data_task is not None and task != data_task and rig is None:
        raise ValueError(f"--task {task} but {run_dir} was trained on {data_task} episodes; "
                         f"pass --task {data_task} or another run")
    seeds = ev.rollout_seeds(seed, episodes, training_seeds)
    cams = run.policy.cameras
    # Render at the recorded size: the policy then resizes exactly as the dataset did.
    size = (data_size or run.policy.image_size) if cams else video_size
    spec = ev.EnvSpec(task, cams, size[0], size[1], episode_len, rig=rig)
    factory = functools.partial(load_policy, str(run_dir), checkpoint=checkpoint,
                                temporal_ensemble_m=temporal_ensemble, query_every=query_every,
                                device=device, precision=precision)
    mode = mode_name(temporal_ensemble, query_every)
    out = Path(out) if out is not None else Path(run_dir) / f"eval_{checkpoint}_{mode}.json"
    rollouts = ev.evaluate(factory, spec, seeds, workers=workers, video_dir=out.with_suffix("") if videos else None,
                           videos=videos, progress=progress)
    settings = {
        "run": str(run_dir), "checkpoint": checkpoint, "mode": mode, "temporal_ensemble_m": temporal_ensemble,
        "query_every": query_every, "chunk_size": run.policy.chunk_size, "seeds": [seeds[0], seeds[-1]],
        "episode_len": episode_len, "cameras": list(cams), "image_size": list(size), "workers": workers,
        "device": device, "precision": precision, "rig": rig,
    }
    results = metrics.results_dict(task, rollouts, settings)
    metrics.write_results(out, results)
    results["results_path"] = str(out)
    return results


def format_summary(results: dict[str, Any]) -> str:
    """The results as a few lines for the terminal."""
    low, high = results["success_ci95"]
    stages = ", ".join(f"{name} {100 * v:.0f}%" for name, v in results["stages"].items()) or "none (real robot)"
    lat = results["latency_ms"]
    lines = [
        f"{results['task']} ({results['settings']['mode']}, {results['settings']['checkpoint']} checkpoint): "
        f"success {results['successes']}/{results['episodes']} = {100 * results['success_rate']:.0f}% "
        f"(95% CI {100 * low:.0f}-{100 * high:.0f}%)",
        f"stages: {stages}; mean return {results['mean_return']:.1f}",
        f"policy latency per step: mean {lat['mean']:.2f} ms, p99 {lat['p99']:.2f} ms, max {lat['max']:.2f} ms",
    ]
    lines += [f"video: {v}" for v in results["videos"]]
    lines.append(f"results: {results['results_path']}")
    return "\n".join(lines)


def _ask_success(number: int) -> bool:
    """The operator's verdict on a real rollout (the robot reports no reward)."""
    while True:
        answer = input(f"rollout {number}: did it succeed? [y/n] ").strip().lower()
        if answer in ("y", "yes", "n", "no"):
            return answer.startswith("y")


def run(args: argparse.Namespace) -> int:
    if args.rig is not None:
        args.workers = 1  # one robot: rollouts are serial
    done = []

    def progress(r) -> None:
        done.append(r)
        if args.rig is not None:
            r.success = _ask_success(len(done))
            return
        print(f"rollout {len(done)}/{args.episodes} (seed {r.seed}): stage {r.max_reward}/4"
              f"{' success' if r.success else ''}", flush=True)

    results = run_eval(
        args.run, task=args.task, episodes=args.episodes, seed=args.seed, checkpoint=args.checkpoint,
        temporal_ensemble=args.temporal_ensemble, query_every=args.query_every, videos=args.videos,
        video_size=_size(args.video_size), workers=args.workers, out=args.out, episode_len=args.episode_len,
        device=args.device, precision=args.precision, rig=args.rig, progress=progress,
    )
    print(format_summary(results))
    return 0
