"""``alohakit experiment``: the spec and its errors, the grid, resume, aggregation, a crashed
cell, and one tiny real cell through the CLI."""

from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest

from alohakit.cli import main
from alohakit.experiment.aggregate import aggregate
from alohakit.experiment.runner import PROBE_STEPS, Backend, run_cell, run_grid, training_dir
from alohakit.experiment.spec import SpecError, load_spec, parse_spec
from alohakit.metrics import wilson_interval

SPEC = """
name = "toy"
[defaults]
policy = "act"
preset = "state"
steps = 10
seeds = [0, 1]
val_rollouts = 2
test_rollouts = 4
checkpoints = ["best", "last"]
inference = ["chunked", "te0.01"]
episode_len = 50

[data.cube]
task = "transfer_cube"
episodes = 2
size = [48, 64]

[[cell]]
name = "act"
data = "cube"

[[cell]]
name = "k"
data = "cube"
sweep = {chunk_size = [1, 10, 50]}
"""


#: SPEC without the sweep; the k cell still trains another policy than the act cell (a
#: cell that trained the same as another would share its training).
UNSWEPT = SPEC.replace('sweep = {chunk_size = [1, 10, 50]}', 'set = {chunk_size = 20}')


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "spec.toml"
    path.write_text(text)
    return path


def test_the_grid_is_sweeps_times_seeds(tmp_path):
    spec = load_spec(write(tmp_path, SPEC))
    assert len(spec.cells) == 2 + 3 * 2
    assert [c.id for c in spec.cells[:4]] == ["act__seed0", "act__seed1", "k__chunk_size=1__seed0",
                                              "k__chunk_size=1__seed1"]
    k10 = spec.cells[4]
    assert k10.overrides == {"chunk_size": 10} and k10.point == {"chunk_size": 10} and k10.group == "k__chunk_size=10"
    assert k10.task == "transfer_cube" and k10.data.recipe["size"] == [48, 64] and k10.index == 2
    assert k10.checkpoints == ("best", "last") and k10.inference == ("chunked", "te0.01")


@pytest.mark.parametrize("change,message", [
    ('\n[[cell]]\ndata = "cube"\n[[cell]]\ndata = "cube"\npolcy = "act"\n', '[[cell]] 4, key "polcy": unknown key'),
    ('\n[[cell]]\ndata = "cube"\nset = {chunk_sise = 3}\n', '[[cell]] 3, key "set": unknown ACTConfig fields'),
    ('\n[[cell]]\ndata = "cube"\nsteps = 3\nminutes = 5\n', '[[cell]] 3, key "minutes": give the budget as steps or'),
    ('\n[[cell]]\ndata = "cube"\nsteps = 0\n', '[[cell]] 3, key "steps": must be an integer >= 1'),
    ('\n[[cell]]\nname = "x"\n', '[[cell]] 3, key "data": the cell has no data'),
    ('\n[[cell]]\ndata = "nowhere"\n', '[[cell]] 3, key "data": \'nowhere\' is neither'),
    ('\n[[cell]]\ndata = "cube"\ntask = "insertion"\n', '[[cell]] 3, key "task": insertion but data'),
    ('\n[[cell]]\ndata = "cube"\npolicy = "bet"\npreset = "cpu"\n', '[[cell]] 3, key "inference": bet predicts'),
    ('\n[[cell]]\ndata = "cube"\npolicy = "bet"\n', '[[cell]] 3, key "preset": bet has the presets cpu, paper'),
    ('\n[data.h]\ntask = "insertion"\noperator = "robot"\n', '[data.h], key "operator": must be one of'),
    ('\n[[cell]]\nname = "act"\ndata = "cube"\n', "appear twice"),
    ('\n[[cell]]\ndata = "cube"\nsplit_seed = 100002\n', '[[cell]] 3, key "split_seed": validation seeds 100002..100003 overlap'),
])
def test_bad_specs_name_the_table_and_key(tmp_path, change, message):
    with pytest.raises(SpecError) as error:
        load_spec(write(tmp_path, SPEC + change))
    assert message in str(error.value) and str(tmp_path / "spec.toml") in str(error.value)


def test_the_test_seeds_are_the_protocols_test_set():
    from alohakit.evaluate import DEFAULT_EVAL_SEED
    from alohakit.experiment.spec import DEFAULTS, TEST_SEED
    from alohakit.train_config import VALIDATION_ROLLOUT_SEED

    assert TEST_SEED == DEFAULT_EVAL_SEED and DEFAULTS["split_seed"] == VALIDATION_ROLLOUT_SEED


def test_impossible_budget_and_unknown_top_key():
    with pytest.raises(SpecError, match=r'\[\[cell\]\] 1, key "steps": the cell has no training budget'):
        parse_spec({"data": {"d": {"task": "insertion"}}, "cell": [{"data": "d"}]})
    with pytest.raises(SpecError, match='key "cels": unknown top-level key'):
        parse_spec({"cels": []})
    with pytest.raises(SpecError, match=r'\[\[cell\]\] 1, key "minutes": must be a number of minutes > 0'):
        parse_spec({"data": {"d": {"task": "insertion"}}, "cell": [{"data": "d", "minutes": -1}]})


# -- a fake backend: fast, records its calls in files (picklable module functions) --------

def _log(folder: str, entry: dict) -> None:
    with open(Path(folder) / "calls.jsonl", "a") as f:
        f.write(json.dumps(entry) + "\n")


def fake_record(out_dir, recipe):
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    _log(Path(out_dir).parents[0], {"record": recipe["task"]})


def fake_train(cell, data, run_dir, steps, resume):
    out = Path(run_dir).parents[2]
    _log(out, {"train": cell.id, "resume": resume, "steps": steps})
    if cell.overrides.get("chunk_size") == 1:
        raise RuntimeError("the fake diverged")
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    if (out / "interrupt").exists() and not resume:
        (out / "interrupt").unlink()
        (Path(run_dir) / "train_state.pt").write_text("")
        raise KeyboardInterrupt("stopped at step 5; continue with --resume")


#: (group seed) -> test successes of 4; validation: te wins for seed 1 only.
FAKE_SUCCESS = {("act", 0): 4, ("act", 1): 2, ("k__chunk_size=10", 0): 1, ("k__chunk_size=10", 1): 3,
                ("k__chunk_size=50", 0): 0, ("k__chunk_size=50", 1): 4,
                ("k", 0): 1, ("k", 1): 1, **{(f"k__inference={mode}", seed): 2 for mode in ("chunked", "te0.01")
                                             for seed in (0, 1)}}


def fake_evaluate(cell, run_dir, checkpoint, mode, seed, episodes, out, episode_len, seed_set, selection):
    _log(Path(run_dir).parents[2], {"eval": cell.id, "checkpoint": checkpoint, "mode": mode, "seed": seed,
                                    "seed_set": seed_set, "selection": selection})
    assert (seed_set == "validation") == (selection is None)
    if seed_set == "validation":
        k = int(mode == "te0.01" and cell.seed == 1) + int(checkpoint == "last")
    else:
        k = FAKE_SUCCESS[(cell.group, cell.seed)]
    results = {"episodes": episodes, "successes": k, "success_rate": k / episodes, "mean_return": float(k),
               "success_ci95": list(wilson_interval(k, episodes)), "latency_ms": {"mean": 1.0},
               "unstable_rollouts": int(cell.seed == 1), "stages": {"Touched": min(1.0, (k + 1) / episodes), "Lifted": k / episodes, "Transfer": k / episodes}}
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(json.dumps(results))
    return results


FAKE = Backend(record=fake_record, train=fake_train, evaluate=fake_evaluate)


def calls(out: Path) -> list[dict]:
    path = out / "calls.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def test_crash_is_reported_others_complete_and_a_rerun_skips_finished_cells(tmp_path):
    spec = load_spec(write(tmp_path, SPEC))
    out = tmp_path / "out"
    results = run_grid(spec, out, FAKE, log=lambda line: None)
    failed = [r for r in results if "error" in r]
    assert [r["cell"] for r in failed] == ["k__chunk_size=1__seed0", "k__chunk_size=1__seed1"]
    assert "RuntimeError: the fake diverged" in failed[0]["error"]
    assert (out / "cells" / "k__chunk_size=1__seed0" / "error.json").exists()
    done = [r for r in results if "error" not in r]
    assert len(done) == 6 and all((out / "cells" / r["cell"] / "result.json").exists() for r in done)
    # validation chose: last checkpoint always, te only for seed 1; the test seeds are apart
    assert {(r["seed"], r["chosen"]["checkpoint"], r["chosen"]["mode"]) for r in done} == {
        (0, "last", "chunked"), (1, "last", "te0.01")}
    evals = [c for c in calls(out) if "eval" in c]
    assert len(evals) == 6 * (4 + 1) and {(c["seed"], c["seed_set"]) for c in evals} == {
        (200_000, "validation"), (100_000, "test")}  # the protocol's two sets, as alohakit eval's
    test = next(c for c in evals if c["seed_set"] == "test" and c["eval"] == "act__seed1")
    assert test["selection"]["on"] == "validation rollouts, seeds 200000..200001"
    assert test["selection"]["chosen"] == {"checkpoint": "last", "mode": "te0.01"}

    first = len(calls(out))
    run_grid(spec, out, FAKE, log=lambda line: None)
    again = calls(out)[first:]
    # only the crashed cells are retried; the finished ones are neither trained nor evaluated
    assert {c.get("train") for c in again if "train" in c} == {"k__chunk_size=1__seed0", "k__chunk_size=1__seed1"}
    assert not [c for c in again if "eval" in c]


def test_an_interrupted_cell_resumes_its_training(tmp_path):
    spec = load_spec(write(tmp_path, UNSWEPT))
    out = tmp_path / "out"
    out.mkdir()
    (out / "interrupt").write_text("")
    with pytest.raises(KeyboardInterrupt):
        run_grid(spec, out, FAKE, log=lambda line: None)
    assert not list(out.glob("cells/*/result.json"))
    run_grid(spec, out, FAKE, log=lambda line: None)
    trains = [c for c in calls(out) if "train" in c]
    assert [(c["train"], c["resume"]) for c in trains] == [
        ("act__seed0", False), ("act__seed0", True), ("act__seed1", False), ("k__seed0", False), ("k__seed1", False)]
    assert len(list(out.glob("cells/*/result.json"))) == 4


def timed_train(cell, data, run_dir, steps, resume):
    """A policy with a slow first stage (as BYOL before BeT's GPT) and 0.25 s gradient steps."""
    fake_train(cell, data, run_dir, steps, resume)
    if not resume:
        (Path(run_dir) / "train_state.pt").write_text("")
        time.sleep(0.2)  # the first stage: 0.01 s a probe step if it were counted
    return 0.25


def test_a_minutes_budget_counts_the_gradient_steps_alone(tmp_path):
    spec = load_spec(write(tmp_path, UNSWEPT.replace("steps = 10\n", "minutes = 5\n").replace("seeds = [0, 1]", "seeds = [0]")))
    out = tmp_path / "out"
    backend = Backend(record=fake_record, train=timed_train, evaluate=fake_evaluate)
    run_grid(spec, out, backend, log=lambda line: None)
    budget = json.loads((training_dir(out, spec.cells[0]) / "budget.json").read_text())
    assert budget["steps"] == 5 * 60 / 0.25 and budget["step_s"] == 0.25
    trains = [(c["steps"], c["resume"]) for c in calls(out) if c.get("train") == "act__seed0"]
    assert trains == [(PROBE_STEPS, False), (1200, True)]  # the probe's run continues to the budget
    assert json.loads((out / "cells" / "act__seed0" / "result.json").read_text())["steps"] == 1200


def test_the_seeds_of_a_minutes_budget_train_the_first_probes_steps(tmp_path):
    # The fake machine slows down for each later seed: probed again, seed 1 would get 600 steps.
    def slowing_train(cell, data, run_dir, steps, resume):
        fake_train(cell, data, run_dir, steps, resume)
        (Path(run_dir) / "train_state.pt").write_text("")
        return 0.25 * (1 + cell.seed)

    spec = load_spec(write(tmp_path, UNSWEPT.replace("steps = 10\n", "minutes = 5\n")))
    out = tmp_path / "out"
    run_grid(spec, out, Backend(record=fake_record, train=slowing_train, evaluate=fake_evaluate), log=lambda line: None)
    trains = {cell: [(c["steps"], c["resume"]) for c in calls(out) if c.get("train") == cell]
              for cell in ("act__seed0", "act__seed1", "k__seed0", "k__seed1")}
    assert trains["act__seed0"] == [(PROBE_STEPS, False), (1200, True)]
    assert trains["act__seed1"] == [(1200, False)]  # no probe: seed 0's steps
    assert trains["k__seed0"] == [(PROBE_STEPS, False), (1200, True)]  # another training probes its own
    assert trains["k__seed1"] == [(1200, False)]
    act = [c for c in spec.cells if c.name == "act"]
    budget = json.loads((training_dir(out, act[1]) / "budget.json").read_text())
    assert budget["steps"] == 1200 and budget["from"] == training_dir(out, act[0]).name


def precision_train(cell, data, run_dir, steps, resume):
    """As a training on a machine whose `--precision auto` resolves by the seed: its run's
    config.json stores the precision resolved."""
    fake_train(cell, data, run_dir, steps, resume)
    precision = ("bf16", "fp32")[cell.seed]
    (Path(run_dir) / "config.json").write_text(json.dumps({"train": {"precision": precision}}))


def test_each_seed_shows_the_precision_its_run_trained_in(tmp_path):
    spec = load_spec(write(tmp_path, UNSWEPT))
    out = tmp_path / "out"
    backend = Backend(record=fake_record, train=precision_train, evaluate=fake_evaluate)
    results = run_grid(spec, out, backend, log=lambda line: None)
    assert [(r["cell"], r["precision"]) for r in results] == [
        ("act__seed0", "bf16"), ("act__seed1", "fp32"), ("k__seed0", "bf16"), ("k__seed1", "fp32")]
    # a result written before results kept the precision gets it from the run; one whose run
    # folder is gone says so in the table rather than guess
    for cell in ("act__seed0", "k__seed1"):
        path = out / "cells" / cell / "result.json"
        path.write_text(json.dumps({k: v for k, v in json.loads(path.read_text()).items() if k != "precision"}))
    (training_dir(out, spec.cells[3]) / "run" / "config.json").unlink()
    results = run_grid(spec, out, backend, log=lambda line: None)
    assert [r["precision"] for r in results] == ["bf16", "fp32", "bf16", None]
    aggregate("t", results, out)
    table = (out / "results.md").read_text()
    assert "| ACT (act) | transfer_cube | cube | 1 | 10 | fp32 | 2/4 |" in table
    assert "| ACT (k) | transfer_cube | cube | 1 | 10 | not kept | 1/4 |" in table


def test_only_the_chosen_cells_run_and_the_finished_ones_stay_in_the_results(tmp_path):
    spec = load_spec(write(tmp_path, SPEC))
    out = tmp_path / "out"
    first = run_grid(spec, out, FAKE, log=lambda line: None, only=["act__*"])
    assert [r["cell"] for r in first] == ["act__seed0", "act__seed1"]
    second = run_grid(spec, out, FAKE, log=lambda line: None, only=["k__chunk_size=10__seed1"])
    assert [r["cell"] for r in second] == ["act__seed0", "act__seed1", "k__chunk_size=10__seed1"]
    assert [c["train"] for c in calls(out) if "train" in c] == ["act__seed0", "act__seed1", "k__chunk_size=10__seed1"]
    with pytest.raises(ValueError, match=r"no cell of .*spec.toml matches bet__\*; its cells: act__seed0, "):
        run_grid(spec, out, FAKE, log=lambda line: None, only=["bet__*"])


@pytest.mark.parametrize("jobs", [1, 2])
def test_cells_that_differ_only_in_inference_share_one_training(tmp_path, jobs):
    # Figure 8b's layout: ensembling on and off, each its own cell, both seeds
    spec = load_spec(write(tmp_path, SPEC.replace('sweep = {chunk_size = [1, 10, 50]}',
                                                  'sweep = {inference = [["chunked"], ["te0.01"]]}')
                           .replace('[[cell]]\nname = "act"\ndata = "cube"\n\n', '')))
    out = tmp_path / "out"
    lines = []
    results = run_grid(spec, out, FAKE, jobs=jobs, log=lines.append)
    assert [r["cell"] for r in results] == ["k__inference=chunked__seed0", "k__inference=chunked__seed1",
                                            "k__inference=te0.01__seed0", "k__inference=te0.01__seed1"]
    assert "4 to run (2 trainings)" in lines[1]
    assert sorted(c["train"] for c in calls(out) if "train" in c) == ["k__inference=chunked__seed0",
                                                                      "k__inference=chunked__seed1"]
    assert not [r["error"] for r in results if "error" in r]
    runs = {r["seed"]: set() for r in results}
    for r in results:
        runs[r["seed"]].add(r["run"])
        assert {c["mode"] for c in r["validation"]} == set(r["point"]["inference"])  # each its own candidates
    assert all(len(paths) == 1 for paths in runs.values()) and runs[0] != runs[1]
    assert all((out / path / ".." / "trained.json").exists() for paths in runs.values() for path in paths)
    # a training a cell of another budget does not share
    other = replace(spec.cells[0], id="other", steps=11)
    assert training_dir(out, other) != training_dir(out, spec.cells[0])
    # a cell trained before trainings were shared resumes its own run
    (out / "cells" / "other" / "run").mkdir(parents=True)
    assert training_dir(out, other) == out / "cells" / "other"
    # and one whose run was deleted is refused, not trained again elsewhere
    (out / "cells" / "other" / "run").rmdir()
    (out / "cells" / "other" / "trained.json").write_text("{}")
    with pytest.raises(FileNotFoundError, match="run/ is gone"):
        run_cell(other, out, FAKE)
    assert not training_dir(out, other).exists()


def stoppable_train(cell, data, run_dir, steps, resume):
    """Trains until a stop signal, as alohakit.train does: saves, then KeyboardInterrupt."""
    from alohakit.process_group import StopRequest

    Path(run_dir).mkdir(parents=True, exist_ok=True)
    with StopRequest() as stop:
        (Path(run_dir) / "started").write_text("")
        while not stop.requested:
            time.sleep(0.01)
    (Path(run_dir) / "train_state.pt").write_text("saved at a step boundary")
    raise KeyboardInterrupt("stopped; continue with --resume")


def test_sigterm_stops_the_worker_cells_which_save_first(tmp_path):
    spec = load_spec(write(tmp_path, UNSWEPT))
    out = tmp_path / "out"
    runs = [training_dir(out, cell) / "run" for cell in spec.cells]  # act seed 0, 1, k seed 0, 1

    def terminate_once_training():
        deadline = time.monotonic() + 120
        while not all((r / "started").exists() for r in runs[:2]) and time.monotonic() < deadline:
            time.sleep(0.05)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=terminate_once_training, daemon=True).start()
    backend = Backend(record=fake_record, train=stoppable_train, evaluate=fake_evaluate)
    with pytest.raises(KeyboardInterrupt, match="SIGTERM"):
        run_grid(spec, out, backend, jobs=2, log=lambda line: None)
    # both running cells saved before their workers ended; the queued ones never started
    assert [(r / "train_state.pt").exists() for r in runs] == [True, True, False, False]
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def one_step_train(cell, data, run_dir, steps, resume):
    """A run as VINN's at chunk size 1: config.json, best and last one file."""
    fake_train(cell, data, run_dir, steps, resume)
    run = Path(run_dir)
    chunk = cell.overrides.get("chunk_size", 1)
    (run / "config.json").write_text(json.dumps({"policy": "vinn", "config": {"chunk_size": chunk}}))
    (run / "best.safetensors").write_bytes(b"weights")
    (run / "last.safetensors").write_bytes(b"weights" if chunk == 1 else b"others")


def test_a_candidate_that_is_the_same_policy_is_not_rolled_out_again(tmp_path):
    spec = load_spec(write(tmp_path, SPEC.replace("seeds = [0, 1]", "seeds = [0]")
                           .replace("[1, 10, 50]", "[10]")))
    out = tmp_path / "out"
    run_grid(spec, out, Backend(record=fake_record, train=one_step_train, evaluate=fake_evaluate),
             log=lambda line: None)
    rolled = {(c["eval"], c["checkpoint"], c["mode"]) for c in calls(out) if c.get("seed_set") == "validation"}
    # chunk size 1, best == last: one policy; chunk size 10, other last weights: best and last x 2 modes
    assert rolled == {("act__seed0", "best", "chunked"), *(("k__chunk_size=10__seed0", c, m)
                      for c in ("best", "last") for m in ("chunked", "te0.01"))}
    copy = json.loads((out / "cells" / "act__seed0" / "val" / "last_te0.01.json").read_text())
    assert copy["same_policy_as"] == "best/chunked" and len(list(out.glob("cells/*/val/*.json"))) == 8


def test_a_vinn_cell_trains_its_byol_stage_at_the_usual_validation_cadence(tmp_path, monkeypatch):
    import alohakit.train_baselines as train_baselines
    from alohakit.experiment.library_backend import library_train

    spec = load_spec(write(tmp_path, SPEC.replace('policy = "act"\npreset = "state"', 'policy = "vinn"\npreset = "cpu"')
                           .replace("steps = 10", "steps = 1").replace('sweep = {chunk_size = [1, 10, 50]}', '')))
    seen = {}

    def train_baseline(name, cfg, train, run_dir, **kw):
        seen.update(name=name, train=train, byol_dir=kw["byol_dir"])
        return train_baselines.TrainResult(run_dir=run_dir, step=1)

    monkeypatch.setattr(train_baselines, "train_baseline", train_baseline)
    library_train(spec.cells[0], "data", str(tmp_path / "out" / "cells" / spec.cells[0].id / "run"), 1, False)
    # one gradient step, but its BYOL stage's 1000: validating and saving each was 5x slower
    assert seen["name"] == "vinn" and seen["train"].steps == 1 and seen["train"].val_every == 500
    assert seen["byol_dir"].parent == tmp_path / "out" / "byol" and seen["byol_dir"].name.startswith("cube__seed0__")


def test_aggregate_matches_hand_computed_figures(tmp_path):
    spec = load_spec(write(tmp_path, SPEC))
    out = tmp_path / "out"
    summary = aggregate("toy", run_grid(spec, out, FAKE, log=lambda line: None), out)
    by = {g["group"]: g for g in summary["groups"]}
    # act: seeds 4/4 and 2/4 -> 100 % and 50 %: mean 75, sample std sqrt(((25)^2 + (25)^2) / 1) = 35.36
    mean, std = by["act"]["success"]
    assert mean == pytest.approx(75) and std == pytest.approx(math.sqrt(2 * 25 ** 2))
    assert by["act"]["stages"]["Touched"]["mean"] == pytest.approx((100 + 75) / 2)
    # k=50: 0/4 and 4/4: Wilson 95 % of 0/4 is [0, 0.4899]
    seeds = by["k__chunk_size=50"]["seeds"]
    assert seeds[0]["ci95"][0] == 0 and seeds[0]["ci95"][1] == pytest.approx(0.48990, abs=1e-4)
    assert seeds[1]["ci95"][1] == 1 and seeds[1]["ci95"][0] == pytest.approx(0.51010, abs=1e-4)
    table = (out / "results.md").read_text()
    assert "| ACT | 88 ± 18 | 75 ± 35 | 75 ± 35 |" in table
    assert "| ACT (chunk_size=10) | 75 ± 35 | 50 ± 35 | 50 ± 35 |" in table
    assert "| ACT | transfer_cube | cube | 1 | 10 | not kept | 2/4 | 15–85 % | last/te0.01 | 1 |" in table
    assert "| ACT | transfer_cube | cube | 0 | 10 | not kept | 4/4 | 51–100 % | last/chunked | 0 |" in table
    assert "k__chunk_size=1__seed0 ([[cell]] 2): RuntimeError: the fake diverged" in table
    assert json.loads((out / "results.json").read_text())["groups"][0]["success"] == [75, pytest.approx(std)]
    assert [Path(p).name for p in summary["plots"]] == ["sweep_chunk_size.png"]
    assert (out / "plots" / "sweep_chunk_size.png").stat().st_size > 1000


def test_sweep_plot_axis_is_a_number_line_only_for_numbers():
    """use_vae's True and False are ints to Python; plotted as 1 and 0 they drew a line through
    values that do not exist (use_vae = 0.4)."""
    from alohakit.experiment.aggregate import numeric_sweep

    assert numeric_sweep([1, 10, 100]) and numeric_sweep([0.01, 0.1])
    assert not numeric_sweep([True, False])
    assert not numeric_sweep(["frozen", "group"]) and not numeric_sweep([["chunked"], ["te0.01"]])


def test_cli_check_and_bad_spec(tmp_path, capsys):
    path = write(tmp_path, SPEC)
    assert main(["experiment", str(path), "--check"]) == 0
    assert "8 cells\n" in capsys.readouterr().out
    same = write(tmp_path, SPEC.replace('sweep = {chunk_size = [1, 10, 50]}', ''))  # k trains as act
    assert main(["experiment", str(same), "--check"]) == 0
    assert "4 cells on 2 trainings" in capsys.readouterr().out
    bad = write(tmp_path, SPEC + '\n[[cell]]\ndata = "cube"\npolcy = "act"\n')
    assert main(["experiment", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert 'alohakit experiment: error: ' in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_one_tiny_real_cell_through_the_cli(tmp_path, capsys, one_torch_thread):
    spec = write(tmp_path, """
name = "tiny"
[data.cube]
task = "transfer_cube"
episodes = 2
size = [48, 64]
episode_len = 30
keep_failed = true
[[cell]]
data = "cube"
preset = "state"
set = {chunk_size = 10}
steps = 2
val_rollouts = 1
test_rollouts = 1
inference = ["chunked"]
""")
    out = tmp_path / "out"
    assert main(["experiment", str(spec), "--out", str(out)]) == 0
    result = json.loads((out / "cells" / "act-transfer_cube-cube__seed0" / "result.json").read_text())
    assert result["test"]["episodes"] == 1 and result["episode_len"] == 30 and result["chosen"] == {"checkpoint": "best", "mode": "chunked"}
    assert len(list((out / "data" / "cube").glob("episode_*.hdf5"))) == 2
    cell = out / "cells" / "act-transfer_cube-cube__seed0"
    val = json.loads((cell / "val" / "best_chunked.json").read_text())["settings"]
    test = json.loads((cell / "test.json").read_text())["settings"]
    assert val["seed_set"] == "validation" and test["seed_set"] == "test"
    assert test["selection"]["mode"]["on"] == "validation rollouts, seeds 200000..200000"
    assert "| ACT |" in (out / "results.md").read_text()
    capsys.readouterr()
    assert main(["experiment", str(spec), "--out", str(out)]) == 0  # finished: nothing rerun
    assert "1 cells: 1 done" in capsys.readouterr().out


def test_table_reads_like_the_papers_table_1():
    """Rows in the paper's order, per task its three stage columns, scripted | human in each
    cell whatever order the spec gave the data in."""
    from alohakit.experiment.aggregate import markdown

    def group(label, task, data, operator, figures):
        names = {"transfer_cube": ("Touched", "Lifted", "Transfer"), "insertion": ("Grasp", "Contact", "Insert")}[task]
        return {"label": label, "name": label.lower(), "point": {}, "task": task, "data": data, "operator": operator, "chosen": {},
                "seeds": [{"seed": 0, "steps": 10, "successes": 1, "episodes": 2, "ci95": [0.1, 0.9],
                           "chosen": {"checkpoint": "best", "mode": "chunked"}}],
                "stages": {n: {"mean": v, "std": 0.0} for n, v in zip(names, figures)}}

    gs = [group("ACT", "insertion", "ins_h", "human", (76, 66, 20)), group("ACT", "transfer_cube", "tc_h", "human", (82, 60, 50)),
          group("ACT", "transfer_cube", "tc_s", "scripted", (97, 90, 86)), group("ACT", "insertion", "ins_s", "scripted", (93, 90, 32)),
          group("BeT", "transfer_cube", "tc_s", "scripted", (60, 51, 27))]
    table = markdown("t", gs, [])
    assert ("| method | Cube Transfer: Touched | Cube Transfer: Lifted | Cube Transfer: Transfer | "
            "Bimanual Insertion: Grasp | Bimanual Insertion: Contact | Bimanual Insertion: Insert |") in table
    assert "| BeT | 60 \\| – | 51 \\| – | 27 \\| – | – \\| – | – \\| – | – \\| – |" in table
    assert "| ACT | 97 \\| 82 | 90 \\| 60 | 86 \\| 50 | 93 \\| 76 | 90 \\| 66 | 32 \\| 20 |" in table
    assert table.index("| BeT |") < table.index("| ACT |")
    assert "Cube Transfer: tc_s (scripted) | tc_h (human)" in table
    # a result from before the env counted diverged rollouts says so rather than 0
    assert "| BeT | transfer_cube | tc_s | 0 | 10 | not kept | 1/2 | 10–90 % | best/chunked | not counted |" in table


def test_cells_of_one_method_on_one_data_get_rows_of_their_own():
    """insertion_push_cpu's ACT cells (dilated, state) on one data: one "ACT" row would show
    only the first; each gets its name. An ACT cell on other data alone keeps a shared row."""
    from alohakit.experiment.aggregate import markdown

    def group(name, data, insert):
        return {"label": "ACT", "name": name, "point": {}, "task": "insertion", "data": data,
                "operator": "scripted", "seeds": [{"seed": 0, "steps": 10, "successes": 1, "episodes": 2, "ci95": [0.1, 0.9],
                                                   "chosen": {"checkpoint": "best", "mode": "chunked"}}],
                "stages": {"Grasp": {"mean": 90.0, "std": 0.0}, "Contact": {"mean": 80.0, "std": 0.0},
                           "Insert": {"mean": insert, "std": 0.0}}}

    table = markdown("t", [group("dilated", "push", 2), group("state", "push", 40), group("wrist", "wrist", 0)], [])
    assert "| ACT (dilated) | 90 \\| – | 80 \\| – | 2 \\| – |" in table
    assert "| ACT (state) | 90 \\| – | 80 \\| – | 40 \\| – |" in table
    assert "| ACT (wrist) | – \\| 90 | – \\| 80 | – \\| 0 |" in table
    assert "| ACT (state) | insertion | push | 0 | 10 | not kept | 1/2 |" in table
    shared = markdown("t", [group("a", "push", 2), group("b", "wrist", 0)], [])
    assert "| ACT | 90 \\| 90 | 80 \\| 80 | 2 \\| 0 |" in shared
    # fig8ab: a set-only cell (ensembling at k = 100) beside its method's chunk-size sweep
    swept = [{**group("act-k", "push", 2), "point": {"chunk_size": k}} for k in (10, 100)]
    beside = markdown("t", [*swept, group("act-te", "push", 5)], [])
    assert "| ACT (chunk_size=10) |" in beside and "| ACT (act-te) | 90 | 80 | 5 |" in beside


def test_a_swept_candidate_list_reads_as_the_spec_writes_it():
    """Figure 8b sweeps inference over one-mode lists: its rows read inference=te0.01, not
    inference=['te0.01']."""
    from alohakit.experiment.aggregate import markdown, sweep_series

    stages = {n: {"mean": 50.0, "std": 0.0} for n in ("Touched", "Lifted", "Transfer")}
    gs = [{"label": "ACT", "name": "act", "point": {"inference": modes, "chunk_size": 100}, "task": "transfer_cube",
           "data": "tc_s", "operator": "scripted", "chosen": {}, "success": (50.0, 0.0), "stages": stages,
           "seeds": [{"seed": 0, "steps": 10, "successes": 1, "episodes": 2, "ci95": [0.1, 0.9],
                      "chosen": {"checkpoint": "best", "mode": modes[0]}}]}
          for modes in (["te0.01"], ["chunked", "te0.01"])]
    table = markdown("t", gs, [])
    assert "| ACT (inference=te0.01, chunk_size=100) |" in table
    assert "| ACT (inference=chunked,te0.01, chunk_size=100) |" in table and "['" not in table
    assert list(sweep_series(gs)["chunk_size"]) == ["act (inference=te0.01)", "act (inference=chunked,te0.01)"]


def test_every_shipped_spec_parses_with_the_cell_count_the_readme_gives():
    """experiments/*.toml are what users run: each must parse, name its cells uniquely, and
    have the number of cells its row of the README's spec table says."""
    import re

    root = Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text()
    counts = {m[1]: int(m[2]) for m in re.finditer(r"^\| `([\w.]+\.toml)` \|.*\| (\d+) \|$", readme, re.M)}
    specs = sorted((root / "experiments").glob("*.toml"))
    assert specs and set(counts) == {p.name for p in specs}
    for path in specs:
        ids = [c.id for c in load_spec(path).cells]
        assert len(ids) == len(set(ids)) == counts[path.name], path.name
