"""Learning measurements: success against training wall time.

(a) ``state`` preset on 50 scripted Transfer Cube episodes: success over 50 rollouts after
    15 minutes of training (target: at least 90 %).
(b) ``cpu`` preset with the top camera (120x160) on 50 scripted episodes: success after 15,
    30 and 60 minutes (target: at least 50 % within 60 minutes).

Each is evaluated with chunked execution (query every k steps) and with temporal
ensembling (m = 0.01, Zhao et al. 2023, Section IV-A), on rollout seeds disjoint from the data's.

Training runs against a wall-clock budget: at each time mark the trainer is stopped
through its own Ctrl-C path (it finishes the step, saves the last checkpoint and its
exact train state), the weights are kept as ``marks/<M>min.safetensors``, the checkpoint is
evaluated, and training resumes exactly where it stopped. Evaluation time is not training
time. The training time counted includes loading the data at each (re)start.

    python benchmarks/bench_learning.py state   # (a): 15 min of training, ~20 min in all
    python benchmarks/bench_learning.py cpu     # (b): 60 min of training, ~1.5-2 h with the evals
    python benchmarks/bench_learning.py state --episodes 4 --marks 1 --eval-episodes 4  # a smoke run

Needs a quiet machine: timings taken while other jobs run measure the load, not us.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import threading
import time
from pathlib import Path

SETTINGS = {
    # preset -> recorded camera size (the cpu preset's image_size; the state preset reads
    # no image, the recorder stores the smallest one), default marks (min), target.
    "state": {"size": (48, 64), "marks": (15,), "target": (0.90, 15)},
    "cpu": {"size": (120, 160), "marks": (15, 30, 60), "target": (0.50, 60)},
}
TASK = "transfer_cube"


def parse_mode(text: str) -> tuple[float | None, int | None]:
    """``chunked`` | ``te<M>`` | ``every<N>`` -> (temporal_ensemble_m, query_every)."""
    if text == "chunked":
        return None, None
    if text.startswith("te"):
        return float(text[2:]), None
    if text.startswith("every"):
        return None, int(text[5:])
    raise ValueError(f"mode {text!r}: use chunked, te<M> (e.g. te0.01) or every<N> (e.g. every1)")


class _Budget:
    """Stops a training after ``seconds`` by the trainer's own Ctrl-C path (SIGINT to this
    process: the trainer finishes the step, saves, and raises KeyboardInterrupt)."""

    def __init__(self, seconds: float):
        self.fired = False
        self._timer = threading.Timer(seconds, self._fire)

    def _fire(self) -> None:
        self.fired = True
        os.kill(os.getpid(), signal.SIGINT)

    def __enter__(self) -> _Budget:
        self._timer.start()
        return self

    def __exit__(self, *exc) -> None:
        self._timer.cancel()


def train_until(policy, cfg, run_dir: Path, seconds: float) -> float:
    """Train (resuming ``run_dir`` if it holds a run) for ``seconds`` of wall time.

    Returns:
        The wall time it took (a little over ``seconds``: the step in flight finishes).
    """
    from alohakit.checkpoint import train_state_path
    from alohakit.train import train

    resume = train_state_path(run_dir).exists()
    start = time.perf_counter()
    with _Budget(seconds) as budget:
        try:
            train(policy, cfg, run_dir, resume=resume)
        except KeyboardInterrupt:
            if not budget.fired:
                raise  # the user's Ctrl-C
    if not train_state_path(run_dir).exists():
        raise RuntimeError(f"the budget of {seconds:.0f} s ended before the first step; give more time")
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("preset", choices=sorted(SETTINGS), help="state: (a); cpu: (b)")
    parser.add_argument("--episodes", type=int, default=50, help="scripted training episodes")
    parser.add_argument("--marks", help="comma-separated training minutes to evaluate at "
                        "(default: state 15; cpu 15,30,60)")
    parser.add_argument("--eval-episodes", type=int, default=50, help="rollouts per evaluation")
    parser.add_argument("--modes", default="chunked,te0.01", help="inference modes: chunked, te<M>, every<N>")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="recording/eval processes")
    parser.add_argument("--precision", choices=("fp32", "bf16"), default="bf16",
                        help="training precision (bf16: autocast on AMX, the loss curve checked by "
                             "bench_act_speed.py; weights stay fp32)")
    parser.add_argument("--out", help="folder (default runs/bench_<preset>); data is reused if present")
    args = parser.parse_args()

    import logging

    logging.basicConfig(level=logging.WARNING)
    from alohakit.evaluate_run import run_eval
    from alohakit.checkpoint import checkpoint_path, load_train_state, train_state_path
    from alohakit.record_sim import RecordConfig, record
    from alohakit.sim.spec import SimSpec
    from alohakit.policies.config import make_config
    from alohakit.train import TrainConfig

    setting = SETTINGS[args.preset]
    marks = [float(m) for m in args.marks.split(",")] if args.marks else list(setting["marks"])
    modes = [m.strip() for m in args.modes.split(",")]
    for m in modes:
        parse_mode(m)
    out = Path(args.out or f"runs/bench_{args.preset}")
    data_dir, run_dir, marks_dir = out / f"data_{args.episodes}", out / "run", out / "marks"
    if train_state_path(run_dir).exists():
        raise SystemExit(f"{run_dir} already holds a run; remove it (the data in {data_dir} is kept) "
                         f"or pass another --out")

    t = time.perf_counter()
    height, width = setting["size"]
    record(data_dir, RecordConfig(SimSpec(TASK, cameras=("top",), height=height, width=width), args.episodes),
           workers=args.workers)
    print(f"data: {args.episodes} episodes in {data_dir} ({time.perf_counter() - t:.0f} s)")

    policy = make_config(args.preset)
    # steps: effectively unbounded; the wall-clock budget stops the run.
    cfg = TrainConfig(data_dir=str(data_dir), steps=10**9, val_every=500, device="cpu",
                      precision=args.precision)
    marks_dir.mkdir(parents=True, exist_ok=True)
    trained_s, rows = 0.0, []
    for mark in marks:
        trained_s += train_until(policy, cfg, run_dir, mark * 60 - trained_s)
        step = load_train_state(train_state_path(run_dir))["step"]
        shutil.copy(checkpoint_path(run_dir, "last"), marks_dir / f"{mark:g}min.safetensors")
        print(f"{mark:g} min mark: {step} steps in {trained_s:.0f} s of training", flush=True)
        for mode in modes:
            te, every = parse_mode(mode)
            t = time.perf_counter()
            res = run_eval(run_dir, task=TASK, episodes=args.eval_episodes, checkpoint="last",
                           temporal_ensemble=te, query_every=every, videos=1, workers=args.workers,
                           out=out / f"eval_{mark:g}min_{mode}.json")
            rows.append({"mark_min": mark, "train_s": trained_s, "steps": step, "mode": mode,
                         "successes": res["successes"], "episodes": res["episodes"],
                         "success_rate": res["success_rate"], "success_ci95": res["success_ci95"],
                         "stages": res["stages"], "latency_ms": res["latency_ms"], "results": res["results_path"]})
            low, high = res["success_ci95"]
            print(f"  {mode:>8}: {res['successes']}/{res['episodes']} = {100 * res['success_rate']:.0f}% "
                  f"(95% CI {100 * low:.0f}-{100 * high:.0f}%), evaluated in {time.perf_counter() - t:.0f} s",
                  flush=True)

    target, within = setting["target"]
    print(f"\n{args.preset} preset ({args.precision}), {args.episodes} scripted episodes, "
          f"{args.eval_episodes} rollouts each")
    print(f"{'minutes':>8} {'steps':>7} {'mode':>8} {'success':>8} {'95% CI':>12}")
    for r in rows:
        low, high = r["success_ci95"]
        print(f"{r['mark_min']:>8g} {r['steps']:>7} {r['mode']:>8} {100 * r['success_rate']:>7.0f}% "
              f"{100 * low:>5.0f}-{100 * high:.0f}%")
    reached = [r for r in rows if r["mark_min"] <= within and r["success_rate"] >= target]
    verdict = (f"target met: {100 * target:.0f}% within {within} min ({reached[0]['mode']} at "
               f"{reached[0]['mark_min']:g} min)" if reached else
               f"target not met: {100 * target:.0f}% within {within} min")
    print(verdict)
    (out / "summary.json").write_text(json.dumps({"preset": args.preset, "precision": args.precision,
                                                  "episodes": args.episodes,
                                                  "rows": rows, "verdict": verdict}, indent=2) + "\n")
    print(f"summary: {out / 'summary.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
