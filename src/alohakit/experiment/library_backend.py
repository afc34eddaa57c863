"""The default backend of the experiment runner: the library's own record-sim, training and
evaluation, called as `alohakit record-sim`, `train` and `eval` would call them (the
runner's tests inject fast fakes through the same `Backend`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from alohakit.experiment.runner import DEFAULT_VAL_EVERY, Backend, short_hash
from alohakit.experiment.spec import Cell, parse_mode


def library_record(out_dir: str, recipe: dict[str, Any]) -> None:
    from alohakit.record_sim import RecordConfig, record
    from alohakit.sim.spec import SimSpec

    from alohakit.sim.human_operator import human_episode_len

    height, width = recipe["size"]
    episode_len = recipe["episode_len"]
    if episode_len is None and recipe["operator"] == "human":
        episode_len = human_episode_len(recipe["task"])
    sim = SimSpec(recipe["task"], cameras=tuple(recipe["cameras"]), height=height, width=width,
                  render=recipe["render"], episode_len=episode_len)
    config = RecordConfig(sim, episodes=recipe["episodes"], seed=recipe["seed"], operator=recipe["operator"],
                          keep_failed=recipe["keep_failed"])
    record(out_dir, config, progress=False)


def library_train(cell: Cell, data: str, run_dir: str, steps: int, resume: bool) -> float | None:
    """Trains the cell; the seconds per gradient step it measured (None if it could not)."""
    from alohakit.experiment.spec import _typed
    from alohakit.train_config import TrainConfig

    cfg = TrainConfig(data_dir=data, steps=steps, seed=cell.seed, val_every=cell.val_every or DEFAULT_VAL_EVERY,
                      device=cell.device)
    if cell.policy == "act":
        from alohakit.policies.config import make_config
        from alohakit.train import train

        return train(make_config(cell.preset, **_typed(cell.overrides)), cfg, run_dir, resume=resume).step_seconds
    from alohakit.policies.baselines.configs import make_baseline_config
    from alohakit.policies.baselines.registry import BYOL_STAGE
    from alohakit.train_baselines import train_baseline

    policy = make_baseline_config(cell.policy, cell.preset, **_typed(cell.overrides))
    byol = byol_dir = None
    if cell.policy in BYOL_STAGE:
        byol = make_baseline_config("byol", cell.preset, **{"cameras": policy.cameras,
                                                             "image_size": policy.image_size,
                                                             **_typed(cell.byol)})
        # one BYOL stage for the cells it is the same training in (VINN and BeT, VINN's
        # chunk sizes): OUT/byol/, beside OUT/train/<...>/run; train_baseline checks the rest
        digest = short_hash([byol.to_dict(), cell.device])
        byol_dir = Path(run_dir).parents[2] / "byol" / f"{cell.data.name}__seed{cell.seed}__{digest}"
    return train_baseline(cell.policy, policy, cfg, run_dir, resume=resume, byol=byol,
                          byol_dir=byol_dir).step_seconds


def library_evaluate(cell: Cell, run_dir: str, checkpoint: str, mode: str, seed: int, episodes: int, out: str,
                     episode_len: int | None, seed_set: str = "test",
                     selection: dict[str, Any] | None = None) -> dict[str, Any]:
    from alohakit.evaluate_run import run_eval

    temporal_ensemble, query_every = parse_mode(mode)
    # the deployment timing rollout only with the reported figures
    return run_eval(run_dir, task=cell.task, episodes=episodes, seed=seed, seed_set=seed_set,
                    timing=seed_set == "test", mode_selection=selection, checkpoint=checkpoint,
                    temporal_ensemble=temporal_ensemble, query_every=query_every, videos=0,
                    workers=cell.eval_workers, out=out, episode_len=episode_len)


LIBRARY = Backend(record=library_record, train=library_train, evaluate=library_evaluate)
