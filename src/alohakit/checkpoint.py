"""The run directory a training writes, and loading a trained policy from it.

Layout (docs/ARCHITECTURE.md, "Runs"); the names are the constants below, and no other
module spells them:

    RUN/config.json        {"policy": ACTConfig, "train": TrainConfig, "data": split and seeds};
                           a baseline's {"policy": name, "config": its config, "stages":
                           {"byol": BYOLConfig} (VINN, BeT), "train", "data"}
    RUN/stats.json         normalization stats (alohakit.data.stats)
    RUN/best.safetensors   weights with the lowest validation loss
    RUN/last.safetensors   weights at the last saved step
    RUN/train_state.pt     optimizer, scheduler, step, RNG states, history: for --resume
    RUN/tb/                TensorBoard scalars
    RUN/loss.png           loss curves (each logged term apart)
    RUN/success.png        success on the validation rollouts during training (--eval-every)
    RUN/eval_<checkpoint>_<mode>.json   results of ``alohakit eval`` (videos in a folder beside)
    RUN/<stage>/           a stage trained before the policy (BYOL for VINN and BeT): a run
                           directory of its own (checkpoints, train state, tb, loss.png), done
                           once it holds save_baseline's model.safetensors and config.json

Weights are safetensors and configs JSON, so loading a run never unpickles code; the
train state holds only tensors and plain containers and is read with weights_only=True.
A checkpoint is always rebuilt from its own config.json (nanoGPT habit), never from the
command line.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from alohakit.data.dataset import EpisodeInfo, check_episodes, compute_dataset_stats, open_readers, scan_episodes
from alohakit.data.lerobot import is_lerobot_dir
from alohakit.data.split import split_episodes
from alohakit.data.stats import Stats, load_stats, save_stats
from alohakit.devices import resolve_device
from alohakit.policies.baselines.configs import CONFIGS, BaselineConfig
from alohakit.policies.config import ACTConfig
# re-exported: the run's files are read and written through this module
from alohakit.weights import _atomic, load_train_state, load_weights, save_train_state, save_weights  # noqa: F401

if TYPE_CHECKING:
    from alohakit.policies.base import Policy

CONFIG_FILE = "config.json"
STATS_FILE = "stats.json"
TRAIN_STATE_FILE = "train_state.pt"
TENSORBOARD_DIR = "tb"
LOSS_PLOT_FILE = "loss.png"
SUCCESS_PLOT_FILE = "success.png"
#: The saved weights: RUN/<name>.safetensors (`checkpoint_path`).
CHECKPOINTS = ("best", "last")
#: Stages trained before a policy, each in RUN/<stage>/ (`stage_dir`).
STAGES = ("byol",)


def eval_results_name(checkpoint: str, mode: str, env: str = "alohakit") -> str:
    """The file name of an evaluation's results in the run directory (another sim's: ``_<env>``)."""
    return f"eval_{checkpoint}_{mode}{'' if env == 'alohakit' else '_' + env}.json"


@dataclass
class RunInfo:
    """What a run directory says about its training.

    Attributes:
        config: The policy config the weights were built with: the ACTConfig (config.json's
            "policy"), or a baseline's config (its "config") when `name` is not "act".
        train: The training config (``TrainConfig`` as a dict).
        data: ``dir``, its ``format`` ("act" HDF5 files or "lerobot"), the train/val episode
            names (``train_episodes``, ``val_episodes``: file names, or LeRobot's
            ``episode_<index>``) and their sim seeds (``train_seeds``, ``val_seeds``; None
            for files without a seed), so evaluation can pick disjoint seeds.
        stats: Normalization stats.
        name: "act" or the baseline's name (alohakit.policies.baselines.registry.BASELINES).
        stages: Configs of the stages trained before the policy ({"byol": BYOLConfig}).
    """

    config: ACTConfig | BaselineConfig
    train: dict[str, Any]
    data: dict[str, Any]
    stats: Stats
    name: str = "act"
    stages: dict[str, BaselineConfig] = dataclasses.field(default_factory=dict)


def save_run(run_dir: str | os.PathLike, run: RunInfo) -> None:
    """Write config.json and stats.json into `run_dir` (created if needed)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    config = {"policy": run.config.to_dict(), "train": run.train, "data": run.data}
    if run.name != "act":  # the "policy" and "config" of save_baseline's config.json
        config = {"policy": run.name, "config": run.config.to_dict(),
                  "stages": {k: v.to_dict() for k, v in run.stages.items()}, "train": run.train, "data": run.data}
    tmp = _atomic(run_dir / CONFIG_FILE)
    tmp.write_text(json.dumps(config, indent=1))
    os.replace(tmp, run_dir / CONFIG_FILE)
    save_stats(run_dir / STATS_FILE, run.stats)


def load_run(run_dir: str | os.PathLike) -> RunInfo:
    """Read a run's config.json and stats.json.

    Raises:
        ValueError: the folder is not a run directory or its config is invalid.
    """
    run_dir = Path(run_dir)
    config_path = run_dir / CONFIG_FILE
    if not config_path.is_file() or not (run_dir / STATS_FILE).is_file():
        raise ValueError(
            f"{run_dir} is not a training run ({CONFIG_FILE} or {STATS_FILE} missing); pass the "
            f"--out folder of `alohakit train`"
        )
    config = json.loads(config_path.read_text())
    missing = {"policy", "train", "data"} - set(config)
    if missing:
        raise ValueError(f"{config_path}: lacks {sorted(missing)}; not written by alohakit train")
    stats, name = load_stats(run_dir / STATS_FILE), config["policy"]
    if not isinstance(name, str):
        return RunInfo(ACTConfig.from_dict(name), config["train"], config["data"], stats)
    if name not in CONFIGS or name in STAGES or "config" not in config:
        raise ValueError(f"{config_path}: policy {name!r} without its config; not written by alohakit train")
    stages = {k: CONFIGS[k].from_dict(v) for k, v in config.get("stages", {}).items()}
    return RunInfo(CONFIGS[name].from_dict(config["config"]), config["train"], config["data"], stats, name, stages)


def check_stats_fit(cfg: ACTConfig | BaselineConfig, stats: Stats, where: str) -> None:
    """Check that the stats' widths are the config's qpos, action and env_state sizes.

    Raises:
        ValueError: naming `where` (a run or data folder), the key and both sizes.
    """
    sizes = {"qpos": cfg.state_dim, "action": cfg.action_dim}
    if _env_state_dim(cfg):
        sizes["env_state"] = cfg.env_state_dim
    for key, size in sizes.items():
        width = len(stats[key]["mean"]) if key in stats else 0
        if width != size:
            raise ValueError(
                f"{where}: {key} has size {width} in the data but the policy config needs {size}; "
                f"the checkpoint and the data come from different robots or tasks"
            )


#: Training settings a resumed run must keep, or its batches, losses or choice of "best"
#: would change.
RESUME_FIXED = ("seed", "split_seed", "val_fraction", "val_samples", "grad_clip", "precision", "action_offset",
                "select", "eval_episodes")


def _stored_train(train: dict[str, Any]) -> dict[str, Any]:
    """A run's train settings with the values runs written before a setting existed used:
    the split by the training seed, fp32, no offset, selection by loss."""
    old = {"split_seed": train.get("seed"), "precision": "fp32", "action_offset": 0, "select": "loss",
           "eval_episodes": 10}
    return {**old, **train}


@dataclass
class PreparedRun:
    """The data side of a run: its policy config (`RunInfo.config`) fitted to the data, stats and
    episode split."""

    config: ACTConfig | BaselineConfig
    stats: Stats
    train_episodes: list[EpisodeInfo]
    val_episodes: list[EpisodeInfo]


def _env_state_dim(cfg: ACTConfig | BaselineConfig) -> int:
    return getattr(cfg, "env_state_dim", 0)  # the baselines read no env_state


def _fit_to_data(act: ACTConfig, infos: list[EpisodeInfo]) -> ACTConfig:
    """The state preset takes env_state_dim from the data (cube 7, insertion 14)."""
    if _env_state_dim(act) == 0:
        return act
    sizes = {i.env_state_dim for i in infos}
    if len(sizes) != 1 or 0 in sizes:
        bad = next(i for i in infos if i.env_state_dim != max(sizes) or i.env_state_dim == 0)
        raise ValueError(
            f"{bad.where}: env_state size {bad.env_state_dim} (0 = absent), others {sorted(sizes)}; "
            f"a policy with env_state needs sim episodes of one task that all record it"
        )
    return dataclasses.replace(act, env_state_dim=sizes.pop())


def prepare_run(act: ACTConfig | BaselineConfig, train: dict[str, Any], run_dir: str | os.PathLike,
                resume: bool, write: bool, name: str = "act",
                stages: dict[str, BaselineConfig] | None = None) -> PreparedRun:
    """Split, stats and config of a new run (written when `write`), or those of the run
    being resumed, checked against the data and the requested settings.

    Args:
        act: The requested ACT config (env_state_dim is taken from the data).
        train: The training config as a dict (``data_dir``, ``seed``, ``val_fraction``, ...).
        run_dir: The run directory.
        resume: Continue the run in `run_dir` rather than start one.
        write: Write config.json and stats.json (rank 0 only).
        name: The policy, "act" or a baseline (then `act` is its config).
        stages: Configs of the stages trained before the policy (RunInfo.stages).

    Raises:
        ValueError: the data lacks a camera or env_state, or its sizes do not fit the
            config; on resume, settings that differ from the run's or missing episodes.
    """
    run_dir = Path(run_dir)
    data_dir = train["data_dir"]
    infos = scan_episodes(open_readers(data_dir))
    act = _fit_to_data(act, infos)
    if resume:
        prepared = _resumed(act, train, run_dir, infos, name, stages or {})
    else:
        prepared = _new_split(act, train, infos)
    check_episodes(prepared.train_episodes + prepared.val_episodes, prepared.config.cameras,
                   _env_state_dim(prepared.config))
    check_stats_fit(prepared.config, prepared.stats, data_dir)
    if write and resume:
        _record_steps(run_dir, train.get("steps"))
    if write and not resume:
        data = {
            "dir": str(Path(data_dir).resolve()),
            "format": "lerobot" if is_lerobot_dir(data_dir) else "act",
            "train_episodes": [i.name for i in prepared.train_episodes],
            "val_episodes": [i.name for i in prepared.val_episodes],
            "train_seeds": [i.seed for i in prepared.train_episodes],
            "val_seeds": [i.seed for i in prepared.val_episodes],
        }
        save_run(run_dir, RunInfo(prepared.config, train, data, prepared.stats, name, stages or {}))
    return prepared


def _record_steps(run_dir: Path, steps: int | None) -> None:
    """A run resumed to another step count says so in its config.json: the experiment
    runner's minutes budgets resume a probe run of a few steps to the full budget."""
    run = load_run(run_dir)
    if steps is not None and run.train.get("steps") != steps:
        save_run(run_dir, dataclasses.replace(run, train={**run.train, "steps": steps}))


def _new_split(act: ACTConfig, train: dict[str, Any], infos: list[EpisodeInfo]) -> PreparedRun:
    train_infos, val_infos = split_episodes(infos, train["val_fraction"], train.get("split_seed", train["seed"]))
    stats = compute_dataset_stats([i.reader for i in train_infos], use_env_state=_env_state_dim(act) > 0)
    return PreparedRun(act, stats, train_infos, val_infos)


def _config_conflicts(stored: Any, asked: Any, prefix: str = "") -> list[str]:
    return [f"{prefix}{k}: run {v!r}, now {getattr(asked, k)!r}" for k, v in dataclasses.asdict(stored).items()
            if k != "backbone_weights" and getattr(asked, k) != v]


def _resumed(act: ACTConfig | BaselineConfig, train: dict[str, Any], run_dir: Path, infos: list[EpisodeInfo],
             name: str, stages: dict[str, BaselineConfig]) -> PreparedRun:
    """The stored run, checked against the requested settings and the data folder."""
    run = load_run(run_dir)
    if run.name != name:
        raise ValueError(f"--resume of {run_dir}: the run trained --policy {run.name}, not {name}")
    conflicts = _config_conflicts(run.config, act)
    conflicts += [c for k, v in run.stages.items() if k in stages for c in _config_conflicts(v, stages[k], f"{k}.")]
    stored = _stored_train(run.train)
    conflicts += [f"{k}: run {stored.get(k)!r}, now {train.get(k)!r}" for k in RESUME_FIXED
                  if k in train and stored.get(k) != train.get(k)]
    if conflicts:
        raise ValueError(
            f"--resume of {run_dir}: the command asks for settings the run was not trained with "
            f"({'; '.join(conflicts)}); drop those options (a run keeps its config) or train into a "
            f"new --out folder"
        )
    by_name = {i.name: i for i in infos}
    missing = [n for n in run.data["train_episodes"] + run.data["val_episodes"] if n not in by_name]
    if missing:
        raise ValueError(f"--resume of {run_dir}: episodes {missing[:5]} are not in {train['data_dir']}")
    return PreparedRun(run.config, run.stats, [by_name[n] for n in run.data["train_episodes"]],
                       [by_name[n] for n in run.data["val_episodes"]])


def checkpoint_path(run_dir: str | os.PathLike, checkpoint: str) -> Path:
    """RUN/<checkpoint>.safetensors for "best" or "last"."""
    if checkpoint not in CHECKPOINTS:
        raise ValueError(f"checkpoint must be one of {CHECKPOINTS}, got {checkpoint!r}")
    return Path(run_dir) / f"{checkpoint}.safetensors"


def train_state_path(run_dir: str | os.PathLike) -> Path:
    """RUN/train_state.pt, what ``--resume`` continues from."""
    return Path(run_dir) / TRAIN_STATE_FILE


def stage_dir(run_dir: str | os.PathLike, stage: str) -> Path:
    """RUN/<stage>/, the run directory of a stage trained before the policy (`STAGES`)."""
    if stage not in STAGES:
        raise ValueError(f"stage must be one of {STAGES}, got {stage!r}")
    return Path(run_dir) / stage


def build_model(cfg: ACTConfig | BaselineConfig, name: str = "act") -> torch.nn.Module:
    """The model (ACT, or the baseline `name`) of a stored config, for loading weights into.

    The backbone weights file the run started from is not needed (nor read): the
    checkpoint overwrites those weights.
    """
    from alohakit.policies.act import build_act
    from alohakit.policies.baselines.registry import build_baseline

    if name != "act":
        return build_baseline(name, dataclasses.replace(cfg, backbone_weights=None)
                              if hasattr(cfg, "backbone_weights") else cfg)
    return build_act(dataclasses.replace(cfg, backbone_weights=None))


def load_policy(
    run_dir: str | os.PathLike,
    checkpoint: str = "best",
    temporal_ensemble_m: float | None = None,
    query_every: int | None = None,
    device: str = "cpu",
    precision: str = "fp32",
) -> Policy:
    """A ready `ACTPolicy` from a run directory, or the baseline's `Policy` of a baseline run.

    Args:
        run_dir: The --out folder of `alohakit train`.
        checkpoint: "best" (lowest validation loss) or "last".
        temporal_ensemble_m: Ensembling weight m (Zhao et al. 2023, Section IV-A: 0.01);
            None disables it.
        query_every: Steps between policy queries without ensembling (None: chunk size).
            Both only for policies that predict chunks (ACT, ConvMLP, VINN).
        device: "cpu", "cuda", "mps" or "auto".
        precision: "fp32" or "bf16" (ACT only).

    Raises:
        ValueError: not a run directory, a checkpoint that does not fit its config, an
            inference option the policy does not take.
    """
    from alohakit.policies.baselines.registry import data_sized

    run = load_run(run_dir)
    check_stats_fit(run.config, run.stats, str(run_dir))
    model = build_model(run.config, run.name)
    load_weights(checkpoint_path(run_dir, checkpoint), model, data_sized(run.name))
    return policy_from_model(run, model, temporal_ensemble_m, query_every, device, precision)


def policy_from_model(run: RunInfo, model: torch.nn.Module, temporal_ensemble_m: float | None = None,
                      query_every: int | None = None, device: str = "cpu", precision: str = "fp32") -> Policy:
    """The Policy of a run's model as it is now (e.g. during training: the policy copies it)."""
    from alohakit.policies.act_policy import ACTPolicy
    from alohakit.policies.baselines.registry import baseline_policy

    if run.name != "act":
        return baseline_policy(run.name, model, run.config, run.stats, temporal_ensemble_m, query_every,
                               device=str(resolve_device(device)), precision=precision)
    return ACTPolicy(model, run.config, run.stats, temporal_ensemble_m=temporal_ensemble_m,
                     query_every=query_every, device=str(resolve_device(device)), precision=precision)
