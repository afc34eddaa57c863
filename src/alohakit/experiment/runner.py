"""Running an experiment's cells: record shared data once, train, choose, test, resume.

Per training, in OUT/train/<policy>__<data>__seed<n>__<hash>/ (`training_dir`): ``run/``
(the training run), ``budget.json`` (steps a minutes budget came to), ``trained.json``
(training finished); the cells whose training is the same and that differ only in how it is
evaluated (Figure 8b's ensembling on and off) share it. Per cell, in OUT/cells/<id>/:
``val/<checkpoint>_<mode>.json`` (one validation evaluation per candidate), ``test.json``
(the chosen candidate on the test seeds), ``result.json`` (written atomically last: a cell
with it is never rerun) or ``error.json`` (the cell crashed; a rerun tries it again). Every
step checks for its file first, so a rerun after Ctrl-C or a crash continues where the cell
stopped, its training with ``resume=True``. OUT/byol/<data>__seed<n>__<hash>/ is the BYOL
stage the VINN and BeT cells of one data, seed and BYOL config share (trained once, by
whichever comes first).

The protocol: training episodes (the data), validation rollouts (seeds from the cell's
split_seed, default the protocol's validation set from 200000) choose the checkpoint and
inference mode, and test rollouts of that choice only (the protocol's test set, seeds from
`TEST_SEED` = 100000, as ``alohakit eval`` reports) are the figures. The selection is done
here, on `alohakit.evaluate_run.run_eval`'s ``seed``/``seed_set``/``episodes``/``out``; the
test results JSON records it (settings.selection.mode).
"""

from __future__ import annotations

import concurrent.futures
import filecmp
import fnmatch
import hashlib
import json
import multiprocessing
import os
import signal
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from alohakit.experiment.spec import TEST_SEED, Cell, DataSource, Spec

#: OUT/<STOP_FILE> while a stopped grid waits for its workers: cells queued to them do not start.
STOP_FILE = ".stopping"

#: steps between validations and saves unless a cell sets val_every; a run validates at its
#: last step too. Not tied to the cell's steps: VINN's 1 step would make its BYOL stage, which
#: trains with the same settings, validate and save at every one of its 1000 steps.
DEFAULT_VAL_EVERY = 500

#: steps of the short first run that measures a minutes budget's step rate.
PROBE_STEPS = 20


@dataclass(frozen=True)
class Backend:
    """What the runner calls; tests inject fast fakes (module-level, so picklable).

    record(out_dir, recipe) records a recipe's folder (resumable); train(cell, data_dir,
    run_dir, steps, resume) trains and returns its seconds per gradient step or None;
    evaluate(cell, run_dir, checkpoint, mode, seed, episodes, out, episode_len, seed_set,
    selection) evaluates and returns the results dict (as run_eval); seed_set is
    "validation" or "test", selection (test only) what was chosen on which seeds."""

    record: Callable[..., Any]
    train: Callable[..., Any]
    evaluate: Callable[..., dict[str, Any]]


def write_json(path: Path, data: Any) -> None:
    """Atomically: a temporary file renamed into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    os.replace(tmp, path)


def _read(path: Path) -> Any:
    return json.loads(path.read_text())


def cell_dir(out: Path, cell: Cell) -> Path:
    return out / "cells" / cell.id


def training_dir(out: Path, cell: Cell) -> Path:
    """The folder of the cell's training (run/, budget.json, trained.json): one for every cell
    of the same policy, preset, overrides, BYOL config, data, seed, budget, validation cadence
    and device, whatever its candidates and rollouts. A cell trained before trainings were
    shared (its run in OUT/cells/<id>/run) keeps its own."""
    own = cell_dir(out, cell)
    if (own / "run").exists():
        return own
    what = [cell.policy, cell.preset, cell.overrides, cell.byol, cell.data.name, cell.seed, cell.steps,
            cell.minutes, cell.val_every, cell.device]
    return out / "train" / f"{cell.policy}__{cell.data.name}__seed{cell.seed}__{short_hash(what)}"


def short_hash(what) -> str:
    """Ten hex digits of the SHA-1 of `what` as sorted JSON: a folder name's part that changes
    with any setting the folder's contents depend on."""
    return hashlib.sha1(json.dumps(what, sort_keys=True, default=str).encode()).hexdigest()[:10]


def data_dir(out: Path, source: DataSource) -> Path:
    return Path(source.dir) if source.dir is not None else out / "data" / source.name


def run_cell(cell: Cell, out: Path, backend: Backend) -> dict[str, Any]:
    """Train, choose on validation, test; the cell's result (cached in result.json)."""
    where = cell_dir(out, cell)
    result_path = where / "result.json"
    if result_path.exists():
        return _read(result_path)
    data = data_dir(out, cell.data)
    trained_in = training_dir(out, cell)
    if trained_in != where and (where / "trained.json").exists():
        # A cell trained before trainings were shared whose run/ was deleted: training it
        # again would quietly replace its weights (and its budget's steps) with new ones.
        raise FileNotFoundError(f"{where} says the cell was trained there ({where / 'trained.json'}) but its run/ "
                                f"is gone, so it cannot be evaluated from its weights; to train it again, delete "
                                f"{where / 'trained.json'} and {where / 'budget.json'}")
    run = trained_in / "run"
    steps = _steps(cell, out, trained_in, data, run, backend)
    if not (trained_in / "trained.json").exists():
        started = time.monotonic()
        backend.train(cell, str(data), str(run), steps, _has_state(run))
        write_json(trained_in / "trained.json", {"steps": steps, "seconds_last_session": time.monotonic() - started})
    episode_len = cell.episode_len  # None: run_eval takes the data's (length and render mode)
    candidates = []
    for checkpoint in cell.checkpoints:
        for mode in cell.inference:
            path = where / "val" / f"{checkpoint}_{mode}.json"
            if path.exists():
                res = _read(path)
            elif same := _same_policy(run, checkpoint, mode, candidates):
                res = {**_read(where / "val" / f"{same['checkpoint']}_{same['mode']}.json"),
                       "same_policy_as": f"{same['checkpoint']}/{same['mode']}"}
                write_json(path, res)  # not rolled out again: it would act the same on the same seeds
            else:
                res = backend.evaluate(cell, str(run), checkpoint, mode, cell.split_seed, cell.val_rollouts,
                                       str(path), episode_len, "validation", None)
            candidates.append({"checkpoint": checkpoint, "mode": mode, "success_rate": res["success_rate"],
                               "mean_return": res["mean_return"]})
    # highest validation success, then return; ties keep the spec's order
    pick = max(candidates, key=lambda c: (c["success_rate"], c["mean_return"], -candidates.index(c)))
    test_path = where / "test.json"
    selection = {"chosen_by": "validation success, then mean return (experiment: checkpoint x inference mode)",
                 "on": f"validation rollouts, seeds {cell.split_seed}..{cell.split_seed + cell.val_rollouts - 1}",
                 "chosen": {"checkpoint": pick["checkpoint"], "mode": pick["mode"]}}
    test = _read(test_path) if test_path.exists() else backend.evaluate(
        cell, str(run), pick["checkpoint"], pick["mode"], TEST_SEED, cell.test_rollouts,
        str(test_path), episode_len, "test", selection)
    result = {
        "cell": cell.id, "group": cell.group, "name": cell.name, "label": cell.label, "index": cell.index,
        "point": cell.point, "seed": cell.seed, "policy": cell.policy, "task": cell.task, "data": cell.data.name,
        "operator": (cell.data.recipe or {}).get("operator"), "steps": steps, "run": str(run.relative_to(out)),
        "episode_len": test.get("settings", {}).get("episode_len", episode_len),
        "validation": candidates, "chosen": {"checkpoint": pick["checkpoint"], "mode": pick["mode"]},
        "test": {key: test[key] for key in ("episodes", "successes", "success_rate", "success_ci95", "stages",
                                            "mean_return", "unstable_rollouts", "latency_ms") if key in test},
    }
    result = _with_precision(result, out)
    write_json(result_path, result)
    (where / "error.json").unlink(missing_ok=True)
    return result


def _with_precision(result: dict[str, Any], out: Path) -> dict[str, Any]:
    """The result with the precision its run trained in, as the run's config.json stored it
    resolved (`--precision auto` gives bf16 or fp32 by the machine, so seeds of one cell can
    differ); None where that file is gone. Results written before they kept it get it here."""
    from alohakit.checkpoint import CONFIG_FILE

    if "error" in result or result.get("precision") is not None:
        return result
    run = result.get("run")  # a result from before trainings were shared names no run folder
    config = out / run / CONFIG_FILE if run else None
    precision = _read(config).get("train", {}).get("precision") if config and config.exists() else None
    return {**result, "precision": precision}


def _same_policy(run: Path, checkpoint: str, mode: str, done: list[dict[str, Any]]) -> dict[str, Any] | None:
    """A candidate in `done` that is the same policy as (checkpoint, mode): the same weights
    (VINN's best and last are one file; a best that is the last) and the same mode or, at a
    chunk size of 1, any mode (chunked, te<m> and every1 then all act on a fresh prediction
    of the one step)."""
    from alohakit.checkpoint import CONFIG_FILE, checkpoint_path

    config = run / CONFIG_FILE
    chunk_size = json.loads(config.read_text()).get("config", {}).get("chunk_size") if config.exists() else None
    weights = checkpoint_path(run, checkpoint)
    for other in done:
        if other["mode"] != mode and chunk_size != 1:
            continue
        theirs = checkpoint_path(run, other["checkpoint"])
        if weights.exists() and theirs.exists() and (os.path.samefile(weights, theirs)
                                                     or filecmp.cmp(weights, theirs, shallow=False)):
            return other
    return None


def _has_state(run: Path) -> bool:
    from alohakit.checkpoint import train_state_path

    return train_state_path(run).exists()


def _steps(cell: Cell, out: Path, trained_in: Path, data: Path, run: Path, backend: Backend) -> int:
    """The cell's step budget; a minutes budget is measured once (budget.json) by a short
    first run of PROBE_STEPS, whose run the full training then resumes. The rate is the
    median gradient step's (TrainResult.step_seconds): data loading, a BYOL stage that runs
    first (VINN, BeT) and the first step's warm-up are not part of the budget. A seed that
    starts when its group has a budget (another seed's) trains its steps without a probe:
    a probe of PROBE_STEPS reads the machine's speed of the moment, which would otherwise
    enter the spread over the seeds."""
    if cell.minutes is None:
        return cell.steps
    path = trained_in / "budget.json"
    if path.exists():
        return _read(path)["steps"]
    sibling = _group_budget(cell, out)
    if sibling is not None:
        budget = {**_read(sibling), "from": sibling.parent.name}
        write_json(path, budget)
        return budget["steps"]
    started = time.monotonic()
    step_seconds = backend.train(cell, str(data), str(run), PROBE_STEPS, _has_state(run))
    if not step_seconds:  # a backend that does not time its steps: the whole call
        step_seconds = (time.monotonic() - started) / PROBE_STEPS
    steps = max(PROBE_STEPS, int(cell.minutes * 60 / max(step_seconds, 1e-9)))
    write_json(path, {"minutes": cell.minutes, "probe_steps": PROBE_STEPS, "step_s": step_seconds, "steps": steps})
    return steps


def _group_budget(cell: Cell, out: Path) -> Path | None:
    """The budget.json of another training seed of the cell's group (the same training but
    for its seed), the earliest written; None if no other seed has one."""
    found = []
    for path in out.glob(f"train/{cell.policy}__{cell.data.name}__seed*__*/budget.json"):
        seed = path.parent.name.rsplit("__seed", 1)[1].split("__", 1)[0]
        if not seed.isdigit() or int(seed) == cell.seed:
            continue
        other = replace(cell, seed=int(seed), id=f"{cell.group}__seed{seed}")
        if path.parent == training_dir(out, other):
            found.append(path)
    return min(found, key=lambda p: p.stat().st_mtime, default=None)


# -- the grid --------------------------------------------------------------------------


def _guarded(cell: Cell, out: Path, backend: Backend, threads: int) -> dict[str, Any]:
    """run_cell, a crash turned into error.json and an {"error": ...} result."""
    if (out / STOP_FILE).exists():  # the grid is stopping: a cell already queued does not start
        raise KeyboardInterrupt(f"{cell.id}: not started, the grid was stopped")
    if threads:
        import torch

        torch.set_num_threads(threads)
    try:
        return run_cell(cell, out, backend)
    except Exception as error:  # one cell's crash never stops the others
        report = {"cell": cell.id, "index": cell.index, "error": f"{type(error).__name__}: {error}",
                  "traceback": traceback.format_exc()}
        write_json(cell_dir(out, cell) / "error.json", report)
        return report


def _guarded_in_turn(cells: list[Cell], out: Path, backend: Backend, threads: int) -> list[dict[str, Any]]:
    """The cells of one training, one after the other in one worker: the first trains it."""
    return [_guarded(cell, out, backend, threads) for cell in cells]


def record_data(spec: Spec, out: Path, backend: Backend, log: Callable[[str], None]) -> dict[str, str]:
    """Records each recipe the cells use once; data name -> error of the ones that failed."""
    failed = {}
    used = {c.data.name: c.data for c in spec.cells if c.data.recipe is not None}
    for name, source in used.items():
        log(f"data {name}: {source.recipe['episodes']} {source.recipe['operator']} episodes of "
            f"{source.recipe['task']} in {data_dir(out, source)} (those not there yet are recorded now)")
        try:
            backend.record(str(data_dir(out, source)), source.recipe)
        except Exception as error:
            failed[name] = f"{type(error).__name__}: {error}"
            log(f"data {name}: failed: {failed[name]}")
    return failed


def run_grid(spec: Spec, out: str | os.PathLike, backend: Backend, jobs: int = 1,
             log: Callable[[str], None] = print, only: Sequence[str] = ()) -> list[dict[str, Any]]:
    """Every cell's result (or error), in spec order; finished cells are read, not rerun.

    With `only` (glob patterns of cell ids), the other cells are not run: those finished
    earlier are still read into the results, the rest are left out of them."""
    out = Path(out)
    if jobs < 1:
        raise ValueError(f"--jobs must be at least 1, got {jobs}")
    chosen = [c for c in spec.cells if not only or any(fnmatch.fnmatchcase(c.id, p) for p in only)]
    chosen_ids = {c.id for c in chosen}
    if not chosen:
        raise ValueError(f"no cell of {spec.path} matches {', '.join(only)}; its cells: "
                         f"{', '.join(c.id for c in spec.cells)}")
    finished = {c.id: _with_precision(_read(cell_dir(out, c) / "result.json"), out) for c in spec.cells
                if (cell_dir(out, c) / "result.json").exists()}
    (out / STOP_FILE).unlink(missing_ok=True)
    failed_data = record_data(replace(spec, cells=chosen), out, backend, log)
    results: dict[str, dict[str, Any]] = {}
    todo = []
    for cell in spec.cells:
        if cell.id in finished:
            results[cell.id] = finished[cell.id]
        elif cell.id not in chosen_ids:
            continue
        elif cell.data.name in failed_data:
            results[cell.id] = {"cell": cell.id, "index": cell.index,
                                "error": f"its data {cell.data.name!r} could not be recorded: "
                                         f"{failed_data[cell.data.name]}"}
        else:
            todo.append(cell)
    trainings: dict[Path, list[Cell]] = {}
    for cell in todo:
        trainings.setdefault(training_dir(out, cell), []).append(cell)
    log(f"{len(spec.cells)} cells: {len(results)} done or without data, {len(todo)} to run"
        + (f" ({len(trainings)} training{'s' * (len(trainings) > 1)})" if len(trainings) < len(todo) else "")
        + (f", {len(spec.cells) - len(results) - len(todo)} not chosen" if only else ""))
    threads = max(1, (os.cpu_count() or 1) // jobs) if jobs > 1 else 0
    if jobs == 1:
        for cell in todo:
            results[cell.id] = _guarded(cell, out, backend, threads)
            _log_cell(results[cell.id], log)
    else:
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=context) as pool, _TermAsInterrupt() as term:
            # a training's cells go to one worker in turn, so that two never train it at once
            futures = [pool.submit(_guarded_in_turn, cells, out, backend, threads) for cells in trainings.values()]
            try:
                for future in concurrent.futures.as_completed(futures):
                    for result in future.result():
                        results[result["cell"]] = result
                        _log_cell(result, log)
            except BaseException:
                if term.received:  # Ctrl-C reached the workers itself; a SIGTERM only us
                    (out / STOP_FILE).write_text("")
                    for process in list(pool._processes.values()):  # noqa: SLF001 (no public handle)
                        process.terminate()  # a training saves at its next step and stops
                pool.shutdown(wait=True, cancel_futures=True)
                raise
    return [results[c.id] for c in spec.cells if c.id in results]


class _TermAsInterrupt:
    """SIGTERM raises KeyboardInterrupt in the main process while cells run in workers, so
    the workers are stopped (and save) rather than left training without a parent."""

    def __init__(self) -> None:
        self.received = False
        self._previous = None

    def _handle(self, signum, frame) -> None:
        self.received = True
        raise KeyboardInterrupt("SIGTERM: the running cells were stopped; rerun the command to resume them")

    def __enter__(self) -> _TermAsInterrupt:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGTERM, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGTERM, self._previous)


def _log_cell(result: dict[str, Any], log: Callable[[str], None]) -> None:
    if "error" in result:
        log(f"cell {result['cell']} ([[cell]] {result['index']}) failed: {result['error']}")
    else:
        test = result["test"]
        log(f"cell {result['cell']}: {result['chosen']['checkpoint']}/{result['chosen']['mode']}, test success "
            f"{test['successes']}/{test['episodes']}")
