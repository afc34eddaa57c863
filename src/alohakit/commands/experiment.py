"""``alohakit experiment SPEC.toml``: train and evaluate a grid of cells under the protocol
(alohakit.experiment), resumable, into a table in the paper's layout."""

from __future__ import annotations

import argparse
import os
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", help="the experiment's TOML file (see experiments/ and the README)")
    parser.add_argument("--out", help="output folder: data/, train/, cells/, results.md, results.json, plots/; a "
                        "rerun resumes it (default: runs/<spec name>)")
    parser.add_argument("--jobs", type=int, default=1, help="cells trained at once, each in its own process "
                        f"with cores/jobs torch threads (default 1; this machine has {os.cpu_count()} cores)")
    parser.add_argument("--cells", nargs="+", default=(), metavar="GLOB",
                        help="run only the cells whose id matches one of these patterns (e.g. 'bet__*'; "
                        "--check lists the ids); cells finished earlier stay in the table")
    parser.add_argument("--check", action="store_true", help="only check the spec and list its cells")


def run(args: argparse.Namespace) -> int:
    from alohakit.experiment.spec import load_spec

    if args.jobs < 1:
        raise ValueError(f"--jobs must be at least 1, got {args.jobs}")
    spec = load_spec(args.spec)  # SpecError (a ValueError) names the table and key
    out = Path(args.out or Path("runs") / spec.name)
    if args.check:
        from alohakit.experiment.runner import training_dir

        for cell in spec.cells:
            budget = f"{cell.steps} steps" if cell.minutes is None else f"{cell.minutes:g} min"
            print(f"[[cell]] {cell.index}: {cell.id} ({cell.policy}, {cell.task}, data {cell.data.name}, {budget})")
        trainings = len({training_dir(out, cell) for cell in spec.cells})
        print(f"{args.spec}: {len(spec.cells)} cells" + (f" on {trainings} trainings" if trainings < len(spec.cells) else ""))
        return 0
    import logging

    from alohakit.experiment.aggregate import aggregate
    from alohakit.experiment.library_backend import LIBRARY
    from alohakit.experiment.runner import run_grid

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    results = run_grid(spec, out, LIBRARY, jobs=args.jobs, only=args.cells)
    summary = aggregate(spec.name, results, out)
    print(f"{out / 'results.md'}, {out / 'results.json'}" + "".join(f", {p}" for p in summary["plots"]))
    if summary["failed"]:
        lines = "; ".join(f"{f['cell']} ([[cell]] {f['index']}): {f['error']}" for f in summary["failed"])
        raise RuntimeError(f"{len(summary['failed'])} of {summary['cells']} cells failed (the others are in the "
                           f"table; rerun to retry them): {lines}")
    return 0
