"""Overlapped inference: the next action chunk is computed in the background while the
current one executes, so a model slower than the control period never stalls the loop.

A worker thread runs ``policy.predict_chunk(obs)`` (torch releases the GIL inside its
ops, so the control loop keeps running). ``select_action`` never waits for the model:

* Whenever the worker is idle, it is given the current observation (step s). Its chunk
  covers steps s .. s+k-1, whatever step it arrives at, and is used at its true offset:
  at step t, row t - s.
* A chunk is planned to be in use from step s + d (``delay_steps``; by default d is the
  number of steps the rollout's first chunk took). One that arrives later is used from its
  arrival; the steps in between take their action from an older chunk than planned, and
  are counted (``late``). One that arrives earlier waits for s + d, so with a model that
  keeps up the executed actions do not depend on its timing.
* The action of step t is the newest usable chunk's row (no ensembling) or the weighted
  mean over every usable chunk covering t with weights exp(-m * i), i = 0 the oldest (the
  paper's temporal ensembling, Zhao et al. 2023, Section IV-A, over the chunks that exist).
* Until the first chunk is usable the action is the present pose (the observation's qpos at
  the first step); then it ramps linearly to the policy's action over ``ramp_steps`` steps
  (soft start). A step that no chunk covers later on holds the last action and is counted
  as a miss.

The loop's own timing is measured here too (the interval between ``select_action`` calls is
the control period): `OverlapStats` has the rate, the p99 period and the counts.
"""

from __future__ import annotations

import math
import os
import queue
import threading
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class OverlapStats:
    """One rollout of an `OverlappedPolicy`.

    Attributes:
        steps: actions returned.
        queries: observations handed to the model; chunks: chunks that arrived.
        delay_steps: the planned delay d (steps from an observation to its chunk's use).
        rate_hz: mean rate of ``select_action`` calls, (steps - 1) / seconds.
        p99_period_ms, max_period_ms: of the time between consecutive calls.
        startup: steps that held the present pose before the first chunk was usable.
        late: steps whose action came from an older chunk than planned (the planned one
            was still being computed).
        missed: steps after the start that no chunk covered (the last action held).
        model_ms_mean, model_ms_p99: wall time of the model queries.
    """

    steps: int
    queries: int
    chunks: int
    delay_steps: int | None
    rate_hz: float
    p99_period_ms: float
    max_period_ms: float
    startup: int
    late: int
    missed: int
    model_ms_mean: float
    model_ms_p99: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def line(self) -> str:
        return (f"{self.rate_hz:.2f} Hz, p99 period {self.p99_period_ms:.1f} ms (max {self.max_period_ms:.1f}); "
                f"{self.chunks} chunks, planned delay {self.delay_steps} steps, model {self.model_ms_mean:.0f} ms "
                f"mean / {self.model_ms_p99:.0f} ms p99; {self.late} steps from an older chunk than planned, "
                f"{self.missed} misses, {self.startup} startup steps")


@dataclass
class ChunkRecord:
    """One query: observed at ``step``, arrived at step ``arrived`` (None: in flight),
    used from step ``usable_from``."""

    step: int
    chunk: np.ndarray | None = None
    arrived: int | None = None
    usable_from: int | None = None
    latency_s: float = 0.0


class OverlappedPolicy:
    """A chunk-predicting policy run in the background (see the module docstring).

    Args:
        policy: has ``predict_chunk(obs) -> (k, A)`` (ACTPolicy, the chunked baselines);
            its ``reset()`` is called by ours.
        temporal_ensemble_m: None executes the newest usable chunk; a number m ensembles
            the usable chunks with weights exp(-m * i), i = 0 the oldest (paper: 0.01).
        delay_steps: planned steps from an observation to the first use of its chunk
            (>= 1); None: the steps the rollout's first chunk took.
        ramp_steps: soft-start length (0: jump to the policy's first action).
        niceness: added to the worker thread's nice value (Linux: per thread, inherited by
            the OpenMP threads torch starts from it), so the control loop, the bus and the
            camera threads preempt the model on a machine with few cores; 0 leaves it.

    Attributes:
        records: the rollout's queries (`ChunkRecord`), in order.
        sources: for every step, the steps of the chunks its action came from (empty when
            the pose was held).
        latencies_s: wall time of each ``select_action`` call (never the model's).
    """

    #: Tells the evaluator that this policy's steps must follow the real clock (it paces
    #: the sim at robot.FPS, as the robot paces itself).
    needs_real_time = True

    def __init__(self, policy: Any, temporal_ensemble_m: float | None = None, delay_steps: int | None = None,
                 ramp_steps: int = 5, niceness: int = 10, clock=time.perf_counter) -> None:
        if not callable(getattr(policy, "predict_chunk", None)):
            raise ValueError(f"overlapped inference needs a policy that predicts action chunks "
                             f"(predict_chunk); {type(policy).__name__} has none")
        if delay_steps is not None and delay_steps < 1:
            raise ValueError(f"OverlappedPolicy delay_steps must be >= 1 (or None: measured), got {delay_steps}")
        if ramp_steps < 0:
            raise ValueError(f"OverlappedPolicy ramp_steps must be >= 0, got {ramp_steps}")
        if temporal_ensemble_m is not None and not math.isfinite(temporal_ensemble_m):
            raise ValueError(f"OverlappedPolicy temporal_ensemble_m must be finite, got {temporal_ensemble_m!r}")
        self.policy, self.m, self.ramp_steps = policy, temporal_ensemble_m, ramp_steps
        self._fixed_delay, self._clock, self._niceness = delay_steps, clock, niceness
        self._requests: queue.SimpleQueue = queue.SimpleQueue()
        self._results: queue.SimpleQueue = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._generation = 0
        self.reset()

    # ------------------------------------------------------------------ the Policy interface

    def reset(self) -> None:
        """Start a new rollout; a chunk still being computed for the last one is dropped."""
        self._generation += 1
        if hasattr(self.policy, "reset"):
            self.policy.reset()
        self.records: list[ChunkRecord] = []
        self.sources: list[tuple[int, ...]] = []
        self.latencies_s: list[float] = []
        self._times: list[float] = []
        self._pending: ChunkRecord | None = None
        self._delay = self._fixed_delay
        self._t = 0
        self._hold: np.ndarray | None = None
        self._first_use: int | None = None
        self._counts = {"startup": 0, "late": 0, "missed": 0}

    def select_action(self, obs: dict[str, Any]) -> np.ndarray:
        """The (A,) float64 action of this step; never waits for the model."""
        start = self._clock()
        self._times.append(start)
        t = self._t
        if self._hold is None:
            self._hold = np.array(obs["qpos"], dtype=np.float64)
        self._collect()
        if self._pending is None:
            self._submit(obs, t)
        action = self._action(t)
        self._hold = action
        self._t += 1
        self.latencies_s.append(self._clock() - start)
        return action.copy()

    def close(self) -> None:
        """Stop the worker thread (it is a daemon thread: also fine to leave running)."""
        if self._thread is not None:
            self._requests.put(None)
            self._thread.join(timeout=5)
            self._thread = None

    def stats(self) -> OverlapStats:
        """Figures of the rollout so far."""
        periods = np.diff(self._times)
        lat = np.array([r.latency_s for r in self.records if r.arrived is not None]) * 1e3
        return OverlapStats(
            steps=self._t, queries=len(self.records), chunks=len(lat), delay_steps=self._delay,
            rate_hz=float(len(periods) / (self._times[-1] - self._times[0])) if len(periods) else 0.0,
            p99_period_ms=float(np.percentile(periods, 99) * 1e3) if len(periods) else 0.0,
            max_period_ms=float(periods.max() * 1e3) if len(periods) else 0.0,
            model_ms_mean=float(lat.mean()) if len(lat) else 0.0,
            model_ms_p99=float(np.percentile(lat, 99)) if len(lat) else 0.0,
            **self._counts,
        )

    def rollout_stats(self) -> dict[str, Any]:
        """`stats` as a dict, for the evaluator's results JSON."""
        return self.stats().to_dict()

    # ------------------------------------------------------------------ the worker

    def _submit(self, obs: dict[str, Any], step: int) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._work, name="overlapped-inference", daemon=True)
            self._thread.start()
        # The env may reuse its buffers: the worker gets its own copy of the observation.
        # (The sim's lazy images render here, before the env steps on.)
        copy = {key: ({c: np.array(v) for c, v in value.items()} if isinstance(value, Mapping) else np.array(value))
                for key, value in obs.items()}
        self._pending = ChunkRecord(step)
        self.records.append(self._pending)
        self._requests.put((self._generation, self._pending, copy))

    def _work(self) -> None:
        if self._niceness and hasattr(os, "setpriority"):
            try:  # this thread only (a Linux thread is a task of its own)
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), os.getpriority(os.PRIO_PROCESS, 0)
                               + self._niceness)
            except OSError:
                pass
        while (item := self._requests.get()) is not None:
            generation, record, obs = item
            start = self._clock()
            try:
                chunk, error = np.asarray(self.policy.predict_chunk(obs), dtype=np.float64), None
            except BaseException as exc:  # handed to the control loop, which raises it
                chunk, error = None, exc
            self._results.put((generation, record, chunk, error, self._clock() - start))

    def _collect(self) -> None:
        """Take in every chunk that has arrived (at the current step)."""
        while True:
            try:
                generation, record, chunk, error, latency = self._results.get_nowait()
            except queue.Empty:
                return
            if generation != self._generation:
                continue  # computed for a previous rollout
            self._pending = None
            if error is not None:
                raise RuntimeError(f"the policy failed on the observation of step {record.step}") from error
            record.chunk, record.arrived, record.latency_s = chunk, self._t, latency
            if self._delay is None:
                self._delay = max(1, self._t - record.step)
            record.usable_from = max(record.step + self._delay, self._t)

    # ------------------------------------------------------------------ the action of a step

    def _action(self, t: int) -> np.ndarray:
        usable = [r for r in self.records
                  if r.usable_from is not None and r.usable_from <= t < r.step + len(r.chunk)]
        self.sources.append(tuple(r.step for r in usable))
        if not usable:
            self._counts["startup" if self._first_use is None else "missed"] += 1
            return self._hold
        pending = self._pending
        if pending is not None and self._delay is not None and pending.step + self._delay <= t:
            self._counts["late"] += 1
        if self._first_use is None:
            self._first_use = t
            self._start = self._hold
        target = self._ensembled(usable, t)
        j = t - self._first_use + 1
        if j < self.ramp_steps:
            return self._start + (j / self.ramp_steps) * (target - self._start)
        return target

    def _ensembled(self, usable: list[ChunkRecord], t: int) -> np.ndarray:
        if self.m is None:
            newest = usable[-1]
            return newest.chunk[t - newest.step]
        steps = np.array([r.step for r in usable], dtype=np.float64)
        log_w = -self.m * (steps - steps[0])  # i = s - s_oldest
        w = np.exp(log_w - log_w.max())
        rows = np.stack([r.chunk[t - r.step] for r in usable])
        return (w[:, None] * rows).sum(axis=0) / w.sum()
