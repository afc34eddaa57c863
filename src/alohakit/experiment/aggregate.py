"""An experiment's figures from its cells' results: the markdown table in the paper's
layout (Table 1: a row per method, the stage columns of each task, "scripted | human" when
a task has both), the per-seed Wilson intervals, JSON, and a plot per sweep (success
against the swept value; Figure 8a's layout).

Figures are test-rollout percentages; mean and sample standard deviation (n - 1) over the
training seeds of a group (a cell at one sweep point); the 95 % Wilson interval of each
seed's test success.
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path
from typing import Any

from alohakit.metrics import wilson_interval


def _mean_std(values: list[float]) -> tuple[float, float]:
    mean = sum(values) / len(values)
    if len(values) < 2:
        return mean, 0.0
    return mean, math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1))


def groups(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per group (cell at one sweep point) with its seeds' figures, spec order."""
    by_group: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        if "error" not in r:
            by_group.setdefault(r["group"], []).append(r)
    out = []
    for group, rs in by_group.items():
        first = rs[0]
        stages = {name: _mean_std([100 * r["test"]["stages"][name] for r in rs]) for name in first["test"]["stages"]}
        seeds = []
        for r in rs:
            k, n = r["test"]["successes"], r["test"]["episodes"]
            low, high = wilson_interval(k, n)
            seeds.append({"seed": r["seed"], "steps": r["steps"], "precision": r.get("precision"), "successes": k,
                          "episodes": n, "ci95": [low, high], "chosen": r["chosen"],
                          "unstable": r["test"].get("unstable_rollouts")})
        out.append({
            "group": group, "name": first["name"], "policy": first["policy"], "label": first["label"],
            "index": first["index"],
            "point": first["point"], "task": first["task"], "data": first["data"], "operator": first["operator"],
            "seeds": seeds,
            "success": _mean_std([100 * r["test"]["success_rate"] for r in rs]),
            "stages": {name: {"mean": m, "std": s} for name, (m, s) in stages.items()},
        })
    return out


#: the paper's Table 1: its rows in order (any other label after them) and its task titles.
_PAPER_ROWS = ("BC-ConvMLP", "BeT", "RT-1", "VINN", "ACT")
_TASK_TITLES = {"transfer_cube": "Cube Transfer", "insertion": "Bimanual Insertion"}


def _fmt(mean: float, std: float, n: int) -> str:
    return f"{mean:.0f}" if n < 2 else f"{mean:.0f} ± {std:.0f}"


def value_text(value: Any) -> str:
    """A swept value as the spec writes its candidates: ['te0.01'] as te0.01, two as a,b (no |:
    it would split a markdown table's cell)."""
    return ",".join(map(str, value)) if isinstance(value, list) else str(value)


def _row_labels(gs: list[dict[str, Any]]) -> list[str]:
    """Each group's row: its method and sweep point, and its cell's name too where two groups
    of that method and point would share a task's data column (insertion_push_cpu's ACT cells
    on one data) or where a group without a point, named other than its policy, has swept
    groups of its method on its data beside it (fig8ab's VINN ensembling cell by the
    chunk-size rows); groups that differ only in data share a row, as Table 1's scripted | human."""
    def label(g: dict[str, Any], name: bool) -> str:
        point = [g["name"]] * name + [f"{k}={value_text(v)}" for k, v in g["point"].items()]
        return f"{g['label']} ({', '.join(point)})" if point else g["label"]

    plain = [label(g, False) for g in gs]
    columns: dict[str, list[tuple[str, str]]] = {}
    for g, row in zip(gs, plain):
        columns.setdefault(row, []).append((g["task"], g["data"]))
    clashing = {row for row, cols in columns.items() if len(set(cols)) < len(cols)}
    methods = Counter((g["label"], g["task"], g["data"]) for g in gs)

    def beside_sweeps(g: dict[str, Any]) -> bool:
        return not g["point"] and g["name"] != g.get("policy") and methods[g["label"], g["task"], g["data"]] > 1

    return [label(g, row in clashing or beside_sweeps(g)) for g, row in zip(gs, plain)]


def markdown(title: str, gs: list[dict[str, Any]], failed: list[dict[str, Any]]) -> str:
    """The Table 1 layout, then the per-seed intervals, then the failed cells."""
    from alohakit.sim.human_operator import OPERATORS
    from alohakit.sim.suite import SUITE

    tasks = sorted(dict.fromkeys(g["task"] for g in gs), key=lambda t: (t not in SUITE, list(SUITE).index(t)
                                                                           if t in SUITE else 0))
    operator = {(g["task"], g["data"]): g["operator"] for g in gs}
    # scripted | human, as the paper's cells (operators in OPERATORS order); a data folder of no
    # known operator after them
    datas = {t: sorted(dict.fromkeys(g["data"] for g in gs if g["task"] == t),
                       key=lambda d: (OPERATORS.index(operator[(t, d)]) if operator[(t, d)] in OPERATORS
                                      else len(OPERATORS))) for t in tasks}
    labels = _row_labels(gs)
    rows = sorted(dict.fromkeys(labels),
                  key=lambda r: next((i for i, name in enumerate(_PAPER_ROWS) if r.split(" (")[0] == name),
                                     len(_PAPER_ROWS)))
    header, rule = ["method"], ["---"]
    for t in tasks:
        for stage, _ in SUITE[t].milestones:
            header.append(f"{_TASK_TITLES.get(t, t)}: {stage}")
            rule.append("---:")
    def reads(t: str) -> str:
        return " | ".join(f"{d} ({operator[(t, d)]})" if operator[(t, d)] else d for d in datas[t])

    lines = [f"# {title}", "", "Test success (%) per stage, mean ± std over training seeds; each task's cells "
             "read " + "; ".join(f"{_TASK_TITLES.get(t, t)}: {reads(t)}" for t in tasks) + ".", "",
             "| " + " | ".join(header) + " |", "| " + " | ".join(rule) + " |"]
    for row in rows:
        cells = [row]
        for t in tasks:
            for stage, _ in SUITE[t].milestones:
                parts = []
                for d in datas[t]:
                    g = next((g for g, label in zip(gs, labels) if label == row and g["task"] == t
                              and g["data"] == d), None)
                    parts.append("–" if g is None else _fmt(g["stages"][stage]["mean"], g["stages"][stage]["std"],
                                                            len(g["seeds"])))
                cells.append(" | ".join(parts).replace("|", "\\|"))
        lines.append("| " + " | ".join(cells) + " |")
    # A minutes budget is fixed in steps by the probe at the cell's start (runner.py), so seeds
    # of one cell can differ in steps with the machine's speed; the table shows what each got.
    lines += ["", "Each seed: the gradient steps it trained and their precision (\"not kept\" where its run's "
              "config.json is gone), test successes, 95 % Wilson interval, the checkpoint and mode chosen on "
              "validation, and the test rollouts in which the sim diverged (MuJoCo reset the state; no stage counts "
              "after it; \"not counted\" for a cell evaluated before the env counted them).", "",
              "| method | task | data | seed | steps | precision | success | 95 % CI | chosen | diverged |",
              "| --- | --- | --- | ---: | ---: | --- | ---: | --- | --- | ---: |"]
    for g, label in zip(gs, labels):
        for s in g["seeds"]:
            diverged = "not counted" if s.get("unstable") is None else str(s["unstable"])
            lines.append(f"| {label} | {g['task']} | {g['data']} | {s['seed']} | {s['steps']} | "
                         f"{s.get('precision') or 'not kept'} | {s['successes']}/"
                         f"{s['episodes']} | {100 * s['ci95'][0]:.0f}–{100 * s['ci95'][1]:.0f} % | "
                         f"{s['chosen']['checkpoint']}/{s['chosen']['mode']} | {diverged} |")
    if failed:
        lines += ["", "Failed cells (rerun the experiment to retry them):", ""]
        lines += [f"- {f['cell']} ([[cell]] {f['index']}): {f['error']}" for f in failed]
    return "\n".join(lines) + "\n"


def sweep_series(gs: list[dict[str, Any]]) -> dict[str, dict[str, list[tuple[Any, float, float]]]]:
    """swept key -> line (cell name and the other swept values) -> [(value, mean, std)]."""
    series: dict[str, dict[str, list]] = {}
    for g in gs:
        for key, value in g["point"].items():
            others = ", ".join(f"{k}={value_text(v)}" for k, v in g["point"].items() if k != key)
            line = f"{g['name']}" + (f" ({others})" if others else "")
            series.setdefault(key, {}).setdefault(line, []).append((value, *g["success"]))
    return series


def numeric_sweep(values: list[Any]) -> bool:
    """Whether swept values lie on a number line (chunk sizes), not categories: a bool is an
    int to Python, but use_vae's two values have no value between them."""
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def plot_sweeps(gs: list[dict[str, Any]], out_dir: Path) -> list[Path]:
    """One png per swept key: test success against the value, a line per cell, std bars."""
    series = sweep_series(gs)
    if not series:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for key, lines in series.items():
        fig, ax = plt.subplots(figsize=(6, 4))
        numeric = numeric_sweep([v for pts in lines.values() for v, _, _ in pts])
        for line, pts in lines.items():
            xs = [v if numeric else value_text(v) for v, _, _ in pts]
            # A line between categories (use_vae False/True, a backbone_norm) would draw values
            # that do not exist: points only.
            ax.errorbar(xs, [m for _, m, _ in pts], yerr=[s for _, _, s in pts], marker="o", capsize=3,
                        linestyle="-" if numeric else "none", label=line)
        if numeric and min(v for pts in lines.values() for v, _, _ in pts) > 0:
            ax.set_xscale("log")
        if not numeric:
            ax.margins(x=0.25)
        ax.set_xlabel(key)
        ax.set_ylabel("test success (%)")
        ax.set_ylim(-2, 102)
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = out_dir / f"sweep_{key}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths


def aggregate(title: str, results: list[dict[str, Any]], out: Path) -> dict[str, Any]:
    """Writes OUT/results.md, OUT/results.json and OUT/plots/sweep_<key>.png."""
    from alohakit.experiment.runner import write_json

    gs = groups(results)
    failed = [r for r in results if "error" in r]
    summary = {"title": title, "groups": gs, "failed": [{k: f[k] for k in ("cell", "index", "error")} for f in failed],
               "cells": len(results)}
    write_json(out / "results.json", summary)
    tmp = out / "results.md.tmp"
    tmp.write_text(markdown(title, gs, failed))
    tmp.replace(out / "results.md")
    summary["plots"] = [str(p) for p in plot_sweeps(gs, out / "plots")]
    return summary
