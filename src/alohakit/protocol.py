"""The evaluation protocol's pieces that cannot flatter: three seed sets never mixed, what a
run's data says about how to roll it out, latency measured as a deployment runs, and
success on validation rollouts during training.

Seed sets: the training episodes' (recorded at 0, 1, ...), the validation rollouts'
(`VALIDATION_ROLLOUT_SEED` + i: checkpoint and inference-mode choice) and the test rollouts'
(alohakit.evaluate.DEFAULT_EVAL_SEED + i: what is reported). `check_seed_set` refuses a
rollout seed of another set.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from alohakit.data.recorded import RecordedSetting, recorded_setting
from alohakit.evaluate import DEFAULT_EVAL_SEED, build_env, evaluate, rollout, rollout_seeds
from alohakit.robot import DT
from alohakit.sim.spec import SimSpec
from alohakit.train_config import VALIDATION_ROLLOUT_SEED

#: The rollout seed sets; a results JSON names the one it used.
SEED_SETS = ("test", "validation")
#: Rollout length when neither the option nor the training episodes give one (the paper's).
DEFAULT_EPISODE_LEN = 400


def first_seed(seed_set: str) -> int:
    """The default first seed of a rollout seed set."""
    if seed_set not in SEED_SETS:
        raise ValueError(f"seed_set must be one of {SEED_SETS}, got {seed_set!r}")
    return DEFAULT_EVAL_SEED if seed_set == "test" else VALIDATION_ROLLOUT_SEED


def validation_rollout_seeds(train: dict[str, Any]) -> list[int]:
    """The seeds a run's training rolled out on to measure success (empty without --eval-every)."""
    if not train.get("eval_every"):
        return []
    return list(range(VALIDATION_ROLLOUT_SEED, VALIDATION_ROLLOUT_SEED + int(train.get("eval_episodes", 10))))


def check_seed_set(seeds: Sequence[int], seed_set: str, validation_seeds: Sequence[int]) -> None:
    """Test rollouts must not reuse the seeds the run's checkpoint was chosen on.

    Raises:
        ValueError: naming the overlap and the fix.
    """
    if seed_set == "test":
        overlap = sorted(set(seeds) & set(validation_seeds))
        if overlap:
            raise ValueError(f"test rollout seeds {seeds[0]}..{seeds[-1]} include {len(overlap)} of the validation "
                             f"rollouts the run chose its checkpoint on (first: {overlap[:5]}); pick another --seed")


def recorded(run) -> RecordedSetting:
    """How a run's training episodes (a `RunInfo`) were recorded, as far as the data folder
    still says (alohakit.data.recorded): task, cameras, image size (of the policy's first
    camera), render mode, episode length, and the seeds of all its episodes."""
    from alohakit.data.hdf5 import EpisodeFile

    data = run.data
    seeds = [s for key in ("train_seeds", "val_seeds") for s in (data.get(key) or []) if s is not None]
    episodes = [*(data.get("train_episodes") or []), *(data.get("val_episodes") or [])]
    first = Path(data.get("dir", "")) / episodes[0] if episodes else None
    if data.get("format") == "lerobot" and first is not None and first.parent.is_dir():
        from alohakit.data.lerobot import open_episodes

        reader = next((r for r in open_episodes(first.parent) if r.name == episodes[0]), None)
    else:
        reader = EpisodeFile(first) if first is not None and first.is_file() else None
    camera = run.config.cameras[0] if run.config.cameras else None
    return recorded_setting(reader, first.parent if first is not None else Path("."), camera, seeds)


def inherit_setting(run_dir, setting: RecordedSetting, episode_len: int | None, render: str | None,
                    rig: str | None) -> tuple[int, str]:
    """The rollouts' episode length and render mode: the training episodes' unless given. A
    given one that differs from what the episodes record is refused, naming both and the fix
    (an episode's own length, e.g. a real recording's, is only a default)."""
    for option, given, data in (("--episode-len", episode_len, setting.episode_len),
                                ("--render", render, None if rig else setting.render)):
        source = setting.source.get(option[2:].replace("-", "_"))
        if given is not None and data is not None and given != data and source != "length":
            raise ValueError(f"{option} {given} but {run_dir} was trained on episodes recorded with {option} {data} "
                             f"(their {source}); drop {option} to evaluate as the data was recorded, or train "
                             f"on episodes recorded with {option} {given}")
    return (episode_len or setting.episode_len or DEFAULT_EPISODE_LEN), (render or setting.render or "fast")


def plan_rollouts(run, run_dir, episode_len: int | None, render: str | None, rig: str | None, seed: int | None,
                  seed_set: str, episodes: int) -> tuple[RecordedSetting, int, str, list[int]]:
    """(recorded setting, episode length, render mode, seeds) of an evaluation of `run`: the
    length and render mode inherited from the training episodes (`inherit_setting`), the
    seeds from `seed` (default: the seed set's first) disjoint from the training episodes'
    and, for the test set, from the validation rollouts the checkpoint was chosen on."""
    setting = recorded(run)
    episode_len, render = inherit_setting(run_dir, setting, episode_len, render, rig)
    seeds = rollout_seeds(first_seed(seed_set) if seed is None else seed, episodes, setting.seeds)
    check_seed_set(seeds, seed_set, validation_rollout_seeds(run.train))
    return setting, episode_len, render, seeds


def _figures(ms: np.ndarray) -> dict[str, float]:
    if not ms.size:
        return {"mean": 0.0, "p50": 0.0, "p99": 0.0, "max": 0.0, "count": 0}
    return {"mean": float(ms.mean()), "p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max()), "count": int(ms.size)}


def time_policy(policy_factory: Callable[[], Any], spec, seed: int, threads: int | None = None) -> dict[str, Any]:
    """Latency as a deployment sees it: one rollout in this process, torch on `threads`
    threads (default: all cores), the policy alone on the machine. Per step (what the
    control loop waits) and per model query (a chunked policy reads its cache on the other
    steps: their p99 hides the model); the control budget robot.DT beside them."""
    import torch

    threads = threads or os.cpu_count() or 1
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    env, policy = build_env(spec), policy_factory()
    try:
        result = rollout(env, policy, seed, spec.episode_len)
    finally:
        env.close()
        torch.set_num_threads(previous)
    queries = getattr(policy, "query_latencies_s", None)
    per_query = None if queries is None else _figures(np.asarray(queries) * 1e3)
    budget = 1e3 * DT
    return {"workers": 1, "threads": threads, "seed": seed, "steps": result.steps,
            "per_step_ms": _figures(result.latencies_s * 1e3), "per_query_ms": per_query,
            "control_budget_ms": budget,
            "queries_over_budget": None if queries is None else int(sum(q * 1e3 > budget for q in queries))}


def success_probe(run_dir: str | os.PathLike, episodes: int, seed: int = VALIDATION_ROLLOUT_SEED):
    """probe(model, step) -> success rate of `model` (the trainer's, as it is at `step`) on
    `episodes` validation rollouts (seeds `seed` + i, in this process, one thread), in the
    training episodes' setting, z = 0 and chunked (alohakit.train's `Probe`)."""
    from alohakit.checkpoint import load_run, policy_from_model

    seeds = list(range(seed, seed + episodes))

    def probe(model, step: int) -> float:
        run = load_run(run_dir)  # written by the trainer before its first step
        setting = recorded(run)
        overlap = sorted(set(seeds) & set(setting.seeds))
        if overlap:
            raise ValueError(f"validation rollout seeds {seeds[0]}..{seeds[-1]} include training episodes' seeds "
                             f"{overlap[:5]}")
        episode_len, render = inherit_setting(run_dir, setting, None, None, None)
        height, width = setting.image_size or run.config.image_size
        spec = SimSpec(setting.task, run.config.cameras, height, width, render=render, episode_len=episode_len)
        policy = policy_from_model(run, model)
        rollouts = evaluate(lambda: policy, spec, seeds, workers=1)
        return float(np.mean([r.success for r in rollouts]))

    return probe
