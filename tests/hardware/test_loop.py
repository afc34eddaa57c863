"""The deadline loop against a fake clock: slots from the start time, missed deadlines,
given-up slots, and the statistics' formulas."""

import numpy as np
import pytest

from alohakit.hardware.loop import DeadlineLoop, LoopStats


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t

    def sleep(self, s):
        assert s > 0
        self.t += s


def test_cycles_are_scheduled_from_the_start_not_after_the_work():
    clock = FakeClock()
    loop = DeadlineLoop(0.02, cycles=50, clock=clock, sleep=clock.sleep)
    starts = []
    for n in loop:
        starts.append(clock.t)
        clock.t += 0.013 if n % 2 else 0.004  # work of varying length, always < period
    np.testing.assert_allclose(np.diff(starts), 0.02, atol=1e-12)
    s = loop.stats.summary()
    assert s.cycles == 50 and s.missed == 0
    assert s.rate_hz == pytest.approx(50.0)


def test_overruns_count_as_missed_and_lost_slots_are_skipped():
    clock = FakeClock()
    loop = DeadlineLoop(0.02, cycles=6, clock=clock, sleep=clock.sleep)
    starts = []
    for n in loop:
        starts.append(clock.t - 100.0)
        if n == 1:
            clock.t += 0.025  # ends 5 ms into slot 2: slot 2 runs late
        if n == 3:
            clock.t += 0.050  # ends 1.5 periods past slot 4: slot 4 given up
    # slots: 0, 20, 45 (late), 60, 110 (slot 5, late by 10 ms), 120 (slot 6)
    np.testing.assert_allclose(starts, [0, 0.02, 0.045, 0.06, 0.11, 0.12], atol=1e-12)
    assert loop.stats.missed == 1 + 2  # slot 2 late; slot 4 given up and slot 5 late


def test_summary_formulas_against_brute_force():
    rng = np.random.default_rng(0)
    stats = LoopStats()
    t = np.cumsum(rng.uniform(0.015, 0.03, 200))
    stats.starts.extend(t)
    s = stats.summary()
    periods = np.diff(t)
    assert s.rate_hz == pytest.approx(199 / (t[-1] - t[0]))
    assert s.p99_period_ms == pytest.approx(np.sort(periods)[int(round(0.99 * 198))] * 1e3, rel=0.05)
    assert s.max_period_ms == pytest.approx(periods.max() * 1e3)
    last = stats.summary(last=10)
    assert last.cycles == 10 and last.rate_hz == pytest.approx(9 / (t[-1] - t[-10]))


def test_bad_period_is_rejected():
    with pytest.raises(ValueError, match="period"):
        DeadlineLoop(0)
