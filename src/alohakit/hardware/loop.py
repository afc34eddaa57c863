"""The deadline timer at robot.FPS and its live statistics.

The original sleeps DT after the work (the original aloha's aloha_scripts/real_env.py,
RealEnv.step), so every cycle lasts DT plus the work and the loop runs below its rate. Here cycle n is scheduled at
``start + n * period``: the work's duration does not shift later cycles. A cycle that
starts after its slot is a missed deadline; one that is more than a whole period late
gives up the slots it missed (counted too) instead of bursting to catch up.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from alohakit.robot import DT


@dataclass(frozen=True)
class LoopSummary:
    """Statistics of a run of cycles.

    Attributes:
        cycles: cycles run.
        seconds: time from the first cycle's start to the last one's.
        rate_hz: mean rate, (cycles - 1) / seconds.
        p99_period_ms: 99th percentile of the time between consecutive cycle starts.
        max_period_ms: the longest such time.
        missed: cycles that started after their slot, plus slots given up.
    """

    cycles: int
    seconds: float
    rate_hz: float
    p99_period_ms: float
    max_period_ms: float
    missed: int

    def line(self) -> str:
        return (f"{self.rate_hz:6.2f} Hz over {self.cycles} cycles, p99 period "
                f"{self.p99_period_ms:5.1f} ms (max {self.max_period_ms:5.1f}), "
                f"{self.missed} missed deadlines")


class LoopStats:
    """Cycle start times and missed deadlines; ``summary(window)`` over the last cycles."""

    def __init__(self, maxlen: int | None = None):
        self.starts: deque[float] = deque(maxlen=maxlen)
        self.missed = 0

    def summary(self, last: int | None = None) -> LoopSummary:
        starts = np.asarray(self.starts)[-last:] if last else np.asarray(self.starts)
        periods = np.diff(starts)  # (cycles - 1,)
        if len(periods) == 0:
            return LoopSummary(len(starts), 0.0, 0.0, 0.0, 0.0, self.missed)
        seconds = float(starts[-1] - starts[0])
        return LoopSummary(
            cycles=len(starts),
            seconds=seconds,
            rate_hz=len(periods) / seconds,
            p99_period_ms=float(np.percentile(periods, 99) * 1e3),
            max_period_ms=float(periods.max() * 1e3),
            missed=self.missed,
        )


class DeadlineLoop:
    """Sleep until each cycle's slot: ``for n in loop: work()`` runs at ``1/period`` Hz.

    Args:
        period: seconds between slots (DT = 0.02 for 50 Hz).
        cycles: stop after this many cycles (None: run until ``stop()``).
        clock, sleep: injectable for tests.
    """

    def __init__(self, period: float = DT, cycles: int | None = None,
                 clock=time.perf_counter, sleep=time.sleep):
        if period <= 0:
            raise ValueError(f"DeadlineLoop period must be positive, got {period}")
        self.period, self.cycles = period, cycles
        self.clock, self.sleep = clock, sleep
        self.stats = LoopStats()
        self._stopped = False

    def stop(self) -> None:
        self._stopped = True

    def __iter__(self):
        start = self.clock()
        slot = 0  # index of the next scheduled cycle
        n = 0
        while not self._stopped and (self.cycles is None or n < self.cycles):
            deadline = start + slot * self.period
            now = self.clock()
            if now < deadline:
                self.sleep(deadline - now)
            elif n > 0 and now > deadline + 1e-4:
                self.stats.missed += 1
                behind = int((now - deadline) // self.period)
                if behind >= 1:  # a whole period late: skip the lost slots
                    self.stats.missed += behind
                    slot += behind
            self.stats.starts.append(self.clock())
            yield n
            n += 1
            slot += 1
