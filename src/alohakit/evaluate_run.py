"""Evaluating a run directory as ``alohakit eval`` does: the policy of a checkpoint, rollouts
on seeds disjoint from its training data, at its recorded image size, into a results JSON
beside it. ``alohakit demo`` and benchmarks/bench_learning.py call `run_eval` too.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from alohakit.evaluate import RigSpec, evaluate
from alohakit.gym_aloha_env import GymAlohaSpec
from alohakit.metrics import Rollout
from alohakit.policies.baselines.registry import check_inference_mode
from alohakit.protocol import plan_rollouts, recorded, time_policy, validation_rollout_seeds
from alohakit.sim.spec import SimSpec

#: Camera size of the videos of a policy that reads no camera.
DEFAULT_VIDEO_SIZE = (240, 320)
#: ``alohakit eval --env``: alohakit's sim, or gym-aloha's own env (LeRobot's evaluations).
SIM_ENVS = ("alohakit", "gym-aloha")


def mode_name(temporal_ensemble: float | None, query_every: int | None, overlap: bool = False) -> str:
    """A short label of the inference mode, for file names and tables."""
    if overlap:
        return "overlap" if temporal_ensemble is None else f"overlap_te{temporal_ensemble:g}"
    if temporal_ensemble is not None:
        return f"te{temporal_ensemble:g}"
    return "chunked" if query_every is None else f"every{query_every}"


def overlapped_policy(run_dir: str, checkpoint: str, temporal_ensemble_m: float | None, delay_steps: int | None,
                      device: str, precision: str):
    """A run's policy behind `alohakit.policies.overlapped.OverlappedPolicy` (the picklable
    policy factory of ``alohakit eval --overlap``)."""
    from alohakit.checkpoint import load_policy
    from alohakit.policies.overlapped import OverlappedPolicy

    inner = load_policy(run_dir, checkpoint=checkpoint, device=device, precision=precision)
    return OverlappedPolicy(inner, temporal_ensemble_m=temporal_ensemble_m, delay_steps=delay_steps)


def _policy_factory(run, run_dir, checkpoint, temporal_ensemble, query_every, device, precision, overlap, delay):
    """The picklable factory of the rollouts' policy: `load_policy`'s, or with ``overlap``
    the run's policy behind `OverlappedPolicy` (model in the background, planned delay
    ``delay`` steps; the sim then steps at robot.FPS)."""
    from alohakit.checkpoint import load_policy

    if overlap and getattr(run.config, "chunk_size", None) is None:
        raise ValueError(f"--overlap needs a policy that predicts action chunks; {run.name} predicts one per step")
    if not overlap:
        return functools.partial(load_policy, str(run_dir), checkpoint=checkpoint,
                                 temporal_ensemble_m=temporal_ensemble, query_every=query_every,
                                 device=device, precision=precision)
    if query_every is not None:
        raise ValueError("--overlap queries the model whenever it is free; drop --query-every")
    return functools.partial(overlapped_policy, str(run_dir), checkpoint, temporal_ensemble, delay, device,
                             precision)


def training_data(run) -> tuple[str | None, tuple[int, int] | None, list[int]]:
    """Task, recorded image size (of the policy's first camera) and seeds of a run's
    episodes (`recorded` has the rest)."""
    setting = recorded(run)
    return setting.task, setting.image_size if run.config.cameras else None, setting.seeds


def _pick_task(run_dir, task: str | None, data_task: str | None, rig: str | None) -> str:
    if task is None:
        if data_task is None:
            raise ValueError(f"{run_dir}: the training episodes do not name their task; pass --task")
        return data_task
    if data_task is not None and task != data_task and rig is None:
        raise ValueError(f"--task {task} but {run_dir} was trained on {data_task} episodes; "
                         f"pass --task {data_task} or another run")
    return task


def _env_spec(act, task: str, image_size: tuple[int, int], video_size: tuple[int, int], episode_len: int,
              rig: str | None, env: str = "alohakit") -> SimSpec | GymAlohaSpec | RigSpec:
    """The env of the rollouts: the policy's cameras at the recorded size (the policy then
    resizes exactly as the dataset did), or only the video's camera size without cameras."""
    height, width = image_size if act.cameras else video_size
    if rig is not None:
        return RigSpec(rig, act.cameras, height, width, episode_len)
    if env == "gym-aloha":  # renders at its one size: a camera-less policy's videos too
        return GymAlohaSpec(task, act.cameras, *(image_size if act.cameras else (480, 640)), episode_len)
    if env not in SIM_ENVS:
        raise ValueError(f"unknown env {env!r}; valid: {', '.join(SIM_ENVS)}")
    return SimSpec(task, act.cameras, height, width, episode_len=episode_len)


def run_eval(
    run_dir: str | os.PathLike,
    *,
    task: str | None = None, episodes: int = 50, seed: int | None = None,
    seed_set: str = "test", timing: bool = True, mode_selection: dict[str, Any] | None = None,
    checkpoint: str = "best", temporal_ensemble: float | None = None, query_every: int | None = None,
    videos: int = 1, video_size: tuple[int, int] = DEFAULT_VIDEO_SIZE, workers: int = 1,
    out: str | os.PathLike | None = None, episode_len: int | None = None, render: str | None = None,
    device: str = "cpu", precision: str = "fp32",
    rig: str | None = None, env: str = "alohakit",
    progress: Callable[[Rollout], None] | None = None, judge: Callable[[Rollout], bool] | None = None,
    overlap: bool = False, overlap_delay: int | None = None,
) -> dict[str, Any]:
    """Evaluate a run and write the results JSON (default RUN/eval_<checkpoint>_<mode>.json,
    videos in a folder of the same name).

    ``progress`` and ``judge`` are those of `alohakit.evaluate.evaluate`; on the robot
    (``rig``), ``judge`` gives the operator's verdict. ``env``: a name of SIM_ENVS.

    ``seed_set`` "test" (seeds from 100_000, what is reported) or "validation" (from 200_000, to
    choose on; `mode_selection` records such a choice); ``timing`` adds a deployment timing
    rollout (alohakit.protocol.time_policy). Returns the results dict (with ``results_path``).
    Raises ValueError: not a run, a task or setting other than the run's data, another set's seeds.
    """
    from alohakit import metrics
    from alohakit.checkpoint import eval_results_name, load_run

    run = load_run(run_dir)
    check_inference_mode(run.name, temporal_ensemble, query_every)  # before any worker starts
    # size, render mode and length from the training episodes; seeds of the seed set
    setting, episode_len, render, seeds = plan_rollouts(run, run_dir, episode_len, render, rig, seed, seed_set, episodes)
    task, data_size = _pick_task(run_dir, task, setting.task, rig), setting.image_size
    spec = _env_spec(run.config, task, data_size or run.config.image_size, video_size, episode_len, rig, env)
    spec = dataclasses.replace(spec, render=render) if isinstance(spec, SimSpec) else spec
    cams, (height, width) = spec.cameras, (spec.height, spec.width)
    factory = _policy_factory(run, run_dir, checkpoint, temporal_ensemble, query_every, device, precision,
                              overlap, overlap_delay)
    chunk_size = getattr(run.config, "chunk_size", None)  # None: one action per step (BeT, RT-1): mode "step"
    mode = "step" if chunk_size is None else mode_name(temporal_ensemble, query_every, overlap)
    out = Path(out) if out is not None else Path(run_dir) / eval_results_name(checkpoint, mode, env)
    rollouts = evaluate(factory, spec, seeds, workers=workers, video_dir=out.with_suffix("") if videos else None,
                        videos=videos, progress=progress, judge=judge)
    settings = {
        "run": str(run_dir), "checkpoint": checkpoint, "mode": mode, "temporal_ensemble_m": temporal_ensemble,
        "query_every": query_every, "chunk_size": chunk_size, "seeds": [seeds[0], seeds[-1]],
        "episode_len": episode_len, "cameras": list(cams), "image_size": [height, width], "workers": workers,
        "render": render if isinstance(spec, SimSpec) else None, "env": None if rig else env,
        "recorded_setting_from": setting.source,
        "device": device, "precision": precision, "rig": rig, "overlap": overlap, "overlap_delay": overlap_delay,
    }
    settings.update(seed_set=seed_set, selection=_selection(run, checkpoint, mode_selection))
    results = metrics.results_dict(task, rollouts, settings)
    if timing and rig is None:  # the robot's rollouts ran as deployed already
        results["timing"] = time_policy(factory, spec, seeds[0])
    metrics.write_results(out, results)
    results["results_path"] = str(out)
    return results


def _selection(run, checkpoint: str, mode_selection: dict[str, Any] | None) -> dict[str, Any]:
    """What was chosen on which seed set: the checkpoint (by the run's --select) and the
    inference mode (`mode_selection` from the caller, else given, not chosen)."""
    select = run.train.get("select", "loss")
    if checkpoint == "last":
        chosen = {"checkpoint": "last", "chosen_by": "the last training step", "on": None}
    elif select == "success":
        seeds = validation_rollout_seeds(run.train)
        chosen = {"checkpoint": "best", "chosen_by": "validation success",
                  "on": f"validation rollouts, seeds {seeds[0]}..{seeds[-1]}"}
    elif run.data.get("val_episodes"):
        chosen = {"checkpoint": "best", "chosen_by": "validation loss (posterior z)",
                  "on": f"validation episodes {run.data['val_episodes']}"}
    else:
        chosen = {"checkpoint": "best", "chosen_by": "the last training step (no validation episodes)", "on": None}
    return {"checkpoint": chosen, "mode": mode_selection or {"chosen_by": "given by the caller", "on": None}}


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
    if results.get("unstable_rollouts"):
        lines.append(f"the sim diverged in {results['unstable_rollouts']} rollout(s): MuJoCo reset their state, "
                     "and no stage after that counts")
    lines += _timing_lines(results.get("timing"))
    lines += _overlap_lines(results)
    lines += [f"video: {v}" for v in results["videos"]]
    lines.append(f"results: {results['results_path']}")
    return "\n".join(lines)


def _overlap_lines(results: dict[str, Any]) -> list[str]:
    """The overlapped policy's loop figures over all rollouts (none for other policies)."""
    stats = [r["policy_stats"] for r in results["rollouts"] if r.get("policy_stats")]
    if not stats:
        return []
    steps = sum(s["steps"] for s in stats)
    model_p99 = max(s["model_ms_p99"] for s in stats)
    return [f"overlapped inference: loop {min(s['rate_hz'] for s in stats):.2f} Hz at worst, p99 period "
            f"{max(s['p99_period_ms'] for s in stats):.1f} ms at worst; model {model_p99:.0f} ms p99; of {steps} steps "
            f"{sum(s['late'] for s in stats)} from an older chunk than planned, "
            f"{sum(s['missed'] for s in stats)} misses, {sum(s['startup'] for s in stats)} startup"]


def _timing_lines(timing: dict[str, Any] | None) -> list[str]:
    """The deployment timing (one worker, all threads) beside the control budget."""
    if not timing:
        return []
    step, query = timing["per_step_ms"], timing["per_query_ms"]
    text = (f"deployment timing (1 worker, {timing['threads']} threads, budget {timing['control_budget_ms']:.0f} ms "
            f"per step): per step mean {step['mean']:.2f} / p50 {step['p50']:.2f} / p99 {step['p99']:.2f} ms")
    if query is not None:
        text += (f"; per model query ({query['count']}) mean {query['mean']:.2f} / p50 {query['p50']:.2f} / "
                 f"p99 {query['p99']:.2f} ms, {timing['queries_over_budget']} over budget")
    return [text]


def rollout_line(number: int, total: int, r: Rollout) -> str:
    """One finished rollout as a progress line."""
    from alohakit.robot import MAX_REWARD

    return (f"rollout {number}/{total} (seed {r.seed}): stage {r.max_reward}/{MAX_REWARD}"
            f"{' success' if r.success else ''}")
