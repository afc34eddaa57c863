"""The experiment spec (TOML) and its grid: what ``alohakit experiment SPEC.toml`` runs.

A spec names data (``[data.NAME]``: a recorded folder, or a record-sim recipe recorded once
into OUT/data/NAME and shared by every cell that names it) and a list of ``[[cell]]``
tables; ``[defaults]`` gives any cell key to every cell. A cell's ``sweep`` table maps a
key (a cell key, or otherwise a field of the policy's config) to a list of values; the
cell expands into the product of the sweeps times its training ``seeds``, one `Cell` each.

tomllib reports no line numbers, so every error names the table and key instead
(``[[cell]] 3, key "polcy"``), with the spec's path in front. No torch here: the command
checks a spec before anything heavy is imported or any file is made.
"""

from __future__ import annotations

import itertools
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from alohakit.policies.baselines.configs import CONFIGS, make_baseline_config
from alohakit.policies.baselines.configs import PRESETS as BASELINE_PRESETS
from alohakit.policies.baselines.registry import BASELINES, BYOL_STAGE, CHUNKED
from alohakit.policies.config import PRESETS, make_config
from alohakit.sim.human_operator import OPERATORS
from alohakit.sim.spec import SIM_CAMERAS
from alohakit.sim.suite import TASK_NAMES
from alohakit.train_config import VALIDATION_ROLLOUT_SEED

POLICIES = ("act", *BASELINES)
TOP_KEYS = ("name", "description", "defaults", "data", "cell")
#: cell key -> what it holds (the README's "Experiments" table lists the same).
CELL_KEYS = {
    "name": "a label for the cell's rows and folders (default: policy-task-data)",
    "label": "the row of the Table 1 layout (default: the policy's name)",
    "policy": f"one of {', '.join(POLICIES)}",
    "preset": "the policy's preset (cpu, paper; ACT also state)",
    "set": "table of config fields, e.g. {chunk_size = 50}",
    "byol": "table of the BYOL stage's fields (vinn, bet)",
    "sweep": "table key -> list of values; the cell is run for each",
    "task": f"one of {', '.join(TASK_NAMES)} (default: the data's)",
    "data": "a [data.NAME] of this spec, or a folder of episodes",
    "seeds": "training seeds, e.g. [0, 1, 2]",
    "steps": "training budget in gradient steps",
    "minutes": "training budget in minutes (steps measured by a short first run)",
    "val_every": "steps between validations (default 500; the last step is always validated)",
    "checkpoints": "candidates chosen between on validation rollouts: best, last",
    "inference": "candidate inference modes: chunked, te<m> (e.g. te0.01), every<n>, step",
    "val_rollouts": "validation rollouts per candidate (choose checkpoint and mode)",
    "test_rollouts": "test rollouts of the chosen candidate (the reported figures)",
    "split_seed": "first validation rollout seed (default 200000, the protocol's validation set); the test "
                  "rollouts are the protocol's test set, seeds from 100000",
    "episode_len": "rollout length (default: the data's; run_eval refuses one that differs from it)",
    "device": "training device (auto, cpu, cuda, mps)",
    "eval_workers": "rollout worker processes per cell (default 1)",
}
DATA_DIR_KEYS = ("dir", "task")
RECIPE_KEYS = ("task", "operator", "episodes", "seed", "cameras", "size", "render", "episode_len", "keep_failed")
DEFAULTS: dict[str, Any] = {
    "preset": "cpu", "set": {}, "byol": {}, "sweep": {}, "seeds": [0], "checkpoints": ["best"],
    "val_rollouts": 10, "test_rollouts": 50, "split_seed": VALIDATION_ROLLOUT_SEED, "device": "auto", "eval_workers": 1,
}
#: first test rollout seed: the protocol's test set (alohakit.evaluate.DEFAULT_EVAL_SEED, what
#: ``alohakit eval`` reports on; a test checks they agree), apart from the validation set.
TEST_SEED = 100_000


class SpecError(ValueError):
    """A spec that cannot run; the message names the file, the table and the key."""


@dataclass(frozen=True)
class DataSource:
    """A cell's episodes: a folder (``dir``) or a record-sim recipe (``recipe``)."""

    name: str
    dir: str | None = None
    recipe: dict[str, Any] | None = None
    task: str | None = None


@dataclass(frozen=True)
class Cell:
    """One training run and its evaluation: a spec cell at one sweep point and one seed."""

    id: str
    index: int  # the [[cell]] it came from, 1-based
    name: str
    label: str
    point: dict[str, Any]  # sweep key -> value
    seed: int
    policy: str
    preset: str
    overrides: dict[str, Any]
    byol: dict[str, Any]
    task: str
    data: DataSource
    steps: int | None
    minutes: float | None
    val_every: int | None
    checkpoints: tuple[str, ...]
    inference: tuple[str, ...]
    val_rollouts: int
    test_rollouts: int
    split_seed: int
    episode_len: int | None
    device: str
    eval_workers: int

    @property
    def group(self) -> str:
        """The cell without its seed: the seeds of one group are averaged."""
        return self.id.rsplit("__seed", 1)[0]


@dataclass
class Spec:
    path: str
    name: str
    description: str
    data: dict[str, DataSource]
    cells: list[Cell] = field(default_factory=list)


def parse_mode(mode: str) -> tuple[float | None, int | None]:
    """Inference mode text -> (temporal_ensemble_m, query_every); ValueError otherwise."""
    if mode in ("chunked", "step"):
        return None, None
    if m := re.fullmatch(r"te([0-9.eE+-]+)", mode):
        return float(m.group(1)), None
    if m := re.fullmatch(r"every([0-9]+)", mode):
        return None, int(m.group(1))
    raise ValueError(f"inference mode {mode!r}: use chunked, te<m> (e.g. te0.01), every<n> or step")


def load_spec(path: str | Path) -> Spec:
    """Read and check ``path``; SpecError naming the table and key of the first problem."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise SpecError(f"{path}: not valid TOML: {error}") from None
    return parse_spec(doc, str(path))


def parse_spec(doc: dict[str, Any], path: str = "spec") -> Spec:
    def fail(where: str, message: str) -> SpecError:
        return SpecError(f"{path}: {where}: {message}")

    for key in doc:
        if key not in TOP_KEYS:
            raise fail(f'key "{key}"', f"unknown top-level key; valid: {', '.join(TOP_KEYS)}")
    defaults = doc.get("defaults", {})
    _check_keys(defaults, CELL_KEYS, "[defaults]", fail)
    data = {name: _data_source(name, table, fail) for name, table in doc.get("data", {}).items()}
    entries = doc.get("cell", [])
    if not isinstance(entries, list) or not entries:
        raise fail("[[cell]]", "the spec has no [[cell]] table: nothing to run")
    spec = Spec(path, str(doc.get("name", Path(path).stem)), str(doc.get("description", "")), data)
    for index, entry in enumerate(entries, start=1):
        where = f"[[cell]] {index}"
        _check_keys(entry, CELL_KEYS, where, fail)
        inherited = {k: v for k, v in defaults.items()  # a cell's own budget replaces the defaults'
                     if not (k in ("steps", "minutes") and ("steps" in entry or "minutes" in entry))}
        spec.cells += _expand({**DEFAULTS, **inherited, **entry}, index, data, path, lambda key, msg, w=where:
                              fail(f'{w}, key "{key}"', msg))
    ids = [c.id for c in spec.cells]
    twice = sorted({i for i in ids if ids.count(i) > 1})
    if twice:
        raise fail("[[cell]]", f"cells {twice} appear twice; give them different names or sweeps")
    return spec


def _check_keys(table: dict[str, Any], valid, where: str, fail) -> None:
    for key in table:
        if key not in valid:
            raise fail(f'{where}, key "{key}"', f"unknown key; valid: {', '.join(valid)}")


def _data_source(name: str, table: dict[str, Any], fail) -> DataSource:
    where = f"[data.{name}]"
    if "dir" in table:
        _check_keys(table, DATA_DIR_KEYS, where, fail)
        task = table.get("task")
        if task is not None and task not in TASK_NAMES:
            raise fail(f'{where}, key "task"', f"unknown task {task!r}; valid: {', '.join(TASK_NAMES)}")
        return DataSource(name, dir=str(table["dir"]), task=task)
    _check_keys(table, RECIPE_KEYS, where, fail)
    recipe = {"operator": "scripted", "episodes": 50, "seed": 0, "cameras": ["top"], "size": [480, 640],
              "render": "fast", "episode_len": None, "keep_failed": False, **table}
    checks = (
        ("task", recipe.get("task") in TASK_NAMES, f"one of {', '.join(TASK_NAMES)} (a recipe needs its task)"),
        ("operator", recipe["operator"] in OPERATORS, f"one of {', '.join(OPERATORS)}"),
        ("episodes", _int(recipe["episodes"], 1), "an integer >= 1"),
        ("seed", _int(recipe["seed"], 0), "an integer >= 0"),
        ("cameras", isinstance(recipe["cameras"], list) and recipe["cameras"]
         and set(recipe["cameras"]) <= set(SIM_CAMERAS), f"a non-empty list of {', '.join(SIM_CAMERAS)}"),
        ("size", isinstance(recipe["size"], list) and len(recipe["size"]) == 2
         and all(_int(v, 8) for v in recipe["size"]), "[height, width], e.g. [240, 320]"),
        ("episode_len", recipe["episode_len"] is None or _int(recipe["episode_len"], 1), "an integer >= 1"),
        ("keep_failed", isinstance(recipe["keep_failed"], bool), "true or false"),
    )
    for key, ok, what in checks:
        if not ok:
            raise fail(f'{where}, key "{key}"', f"must be {what}, got {recipe.get(key)!r}")
    return DataSource(name, recipe=recipe, task=recipe["task"])


def _int(value: Any, low: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= low


def _expand(entry: dict[str, Any], index: int, data: dict[str, DataSource], path: str, fail) -> list[Cell]:
    """The cells of one [[cell]] table: its sweep points times its seeds."""
    sweep = entry["sweep"]
    if not isinstance(sweep, dict):
        raise fail("sweep", "must be a table key -> list of values")
    for key, values in sweep.items():
        if not isinstance(values, list) or not values:
            raise fail(f"sweep.{key}", "must be a non-empty list of values")
        if key in ("sweep", "seeds", "name", "label"):
            raise fail(f"sweep.{key}", "cannot be swept (list several seeds in \"seeds\")")
    cells = []
    for values in itertools.product(*sweep.values()):
        point = dict(zip(sweep, values))
        settings = {**entry, "set": dict(entry["set"])}
        for key, value in point.items():
            if key in CELL_KEYS:
                settings[key] = value
            else:
                settings["set"][key] = value
        cells += _cells(settings, point, index, data, path, fail)
    return cells


def _cells(s: dict[str, Any], point: dict[str, Any], index: int, data: dict[str, DataSource], path: str,
           fail) -> list[Cell]:
    policy = s.get("policy", "act")
    if policy not in POLICIES:
        raise fail("policy", f"unknown policy {policy!r}; valid: {', '.join(POLICIES)}")
    source = _cell_data(s, data, path, fail)
    task = s.get("task", source.task)
    if task is None:
        raise fail("task", f"data {source.name!r} does not say its task: give the cell a task")
    if task not in TASK_NAMES:
        raise fail("task", f"unknown task {task!r}; valid: {', '.join(TASK_NAMES)}")
    if source.task is not None and source.task != task:
        raise fail("task", f"{task} but data {source.name!r} holds {source.task} episodes")
    _check_config(policy, s, fail)
    steps, minutes = _budget(policy, s, fail)
    seeds = s["seeds"]
    if not (isinstance(seeds, list) and seeds and all(_int(v, 0) for v in seeds) and len(set(seeds)) == len(seeds)):
        raise fail("seeds", f"must be a non-empty list of distinct integers >= 0, got {seeds!r}")
    modes = _modes(policy, s, fail)
    checkpoints = s["checkpoints"]
    if not (isinstance(checkpoints, list) and checkpoints and set(checkpoints) <= {"best", "last"}):
        raise fail("checkpoints", f"must be a non-empty list of best, last; got {checkpoints!r}")
    for key in ("val_rollouts", "test_rollouts", "eval_workers"):
        if not _int(s[key], 1):
            raise fail(key, f"must be an integer >= 1, got {s[key]!r}")
    for key, low in (("split_seed", 0), ("episode_len", 1), ("val_every", 1)):
        if s.get(key) is not None and not _int(s[key], low):
            raise fail(key, f"must be an integer >= {low}, got {s[key]!r}")
    if s["split_seed"] < TEST_SEED + s["test_rollouts"] and TEST_SEED < s["split_seed"] + s["val_rollouts"]:
        raise fail("split_seed", f"validation seeds {s['split_seed']}..{s['split_seed'] + s['val_rollouts'] - 1} "
                   f"overlap the test seeds {TEST_SEED}..{TEST_SEED + s['test_rollouts'] - 1}; choose on seeds "
                   "apart from the reported ones (the default is 200000)")
    name = str(s.get("name") or f"{policy}-{task}-{source.name}")
    base = _slug(name + "".join(f"__{k}={_text(v)}" for k, v in point.items()))
    return [
        Cell(id=f"{base}__seed{seed}", index=index, name=name, label=str(s.get("label") or _label(policy)),
             point=point, seed=seed, policy=policy, preset=s["preset"], overrides=s["set"], byol=s["byol"],
             task=task, data=source, steps=steps, minutes=minutes, val_every=s.get("val_every"),
             checkpoints=tuple(checkpoints), inference=modes, val_rollouts=s["val_rollouts"],
             test_rollouts=s["test_rollouts"], split_seed=s["split_seed"], episode_len=s.get("episode_len"),
             device=s["device"], eval_workers=s["eval_workers"])
        for seed in seeds
    ]


def _cell_data(s: dict[str, Any], data: dict[str, DataSource], path: str, fail) -> DataSource:
    name = s.get("data")
    if name is None:
        raise fail("data", f"the cell has no data: name a [data.NAME] ({', '.join(data) or 'none in the spec'}) "
                           "or a folder of episodes")
    if not isinstance(name, str):
        raise fail("data", f"must be a string, got {name!r}")
    if name in data:
        return data[name]
    folder = (Path(path).parent / name) if not Path(name).is_absolute() else Path(name)
    if not folder.is_dir():
        raise fail("data", f"{name!r} is neither a [data.NAME] of the spec ({', '.join(data) or 'none'}) "
                           f"nor a folder ({folder} does not exist)")
    return DataSource(Path(name).name, dir=str(folder))


def _check_config(policy: str, s: dict[str, Any], fail) -> None:
    for key in ("set", "byol"):
        if not isinstance(s[key], dict):
            raise fail(key, "must be a table of config fields")
    presets = PRESETS if policy == "act" else BASELINE_PRESETS[policy]
    if s["preset"] not in presets:
        raise fail("preset", f"{policy} has the presets {', '.join(sorted(presets))}, not {s['preset']!r}")
    if s["byol"] and policy not in BYOL_STAGE:
        raise fail("byol", f"only {' and '.join(BYOL_STAGE)} have a BYOL stage")
    try:
        if policy == "act":
            make_config(s["preset"], **_typed(s["set"]))
        else:
            make_baseline_config(policy, s["preset"], **_typed(s["set"]))
            if policy in BYOL_STAGE:
                make_baseline_config("byol", s["preset"], **_typed(s["byol"]))
    except (ValueError, TypeError) as error:
        unknown = [k for k in s["set"] if policy != "act" and k not in CONFIGS[policy].__dataclass_fields__]
        raise fail(f"set.{unknown[0]}" if unknown else "set", str(error)) from None


def _typed(overrides: dict[str, Any]) -> dict[str, Any]:
    """TOML lists -> tuples, as the config fields hold them."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}


def _budget(policy: str, s: dict[str, Any], fail) -> tuple[int | None, float | None]:
    steps, minutes = s.get("steps"), s.get("minutes")
    if steps is not None and minutes is not None:
        raise fail("minutes", "give the budget as steps or as minutes, not both")
    if steps is None and minutes is None:
        if policy == "vinn":
            return 1, None  # VINN takes no gradient step
        raise fail("steps", "the cell has no training budget: give steps (or minutes)")
    if steps is not None and not _int(steps, 1):
        raise fail("steps", f"must be an integer >= 1, got {steps!r}")
    if minutes is not None and not (isinstance(minutes, (int, float)) and not isinstance(minutes, bool)
                                    and minutes > 0):
        raise fail("minutes", f"must be a number of minutes > 0, got {minutes!r}")
    return steps, (float(minutes) if minutes is not None else None)


def _modes(policy: str, s: dict[str, Any], fail) -> tuple[str, ...]:
    modes = s.get("inference") or (["chunked", "te0.01"] if policy == "act" or policy in CHUNKED else ["step"])
    if not isinstance(modes, list):
        raise fail("inference", f"must be a list of modes, got {modes!r}")
    for mode in modes:
        try:
            parse_mode(mode)
        except (ValueError, TypeError) as error:
            raise fail("inference", str(error)) from None
        if policy not in ("act", *CHUNKED) and mode != "step":
            raise fail("inference", f"{policy} predicts one action per step: its only mode is step, got {mode!r}")
    return tuple(modes)


def _label(policy: str) -> str:
    return {"act": "ACT", "convmlp": "BC-ConvMLP", "vinn": "VINN", "bet": "BeT", "rt1": "RT-1"}[policy]


def _text(value: Any) -> str:
    return ",".join(map(str, value)) if isinstance(value, list) else str(value)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=,+-]", "_", text)
