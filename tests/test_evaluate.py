"""Evaluation: statistics against brute force, and the rollout machinery in the real sim
with policies that must succeed (replaying a scripted episode) or must fail (standing still).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest

from alohakit import evaluate as ev
from alohakit.robot import start_qpos


# --- statistics -----------------------------------------------------------------------


def _wilson_brute_force(k: int, n: int, z: float = ev.Z_95) -> tuple[float, float]:
    """Invert the score test on a fine grid: the p with (k/n - p)^2 <= z^2 p (1-p) / n."""
    p = np.linspace(0.0, 1.0, 2_000_001)
    inside = p[(k / n - p) ** 2 <= z * z * p * (1 - p) / n]
    return float(inside.min()), float(inside.max())


@pytest.mark.parametrize("k,n", [(0, 50), (1, 50), (25, 50), (43, 50), (49, 50), (50, 50), (0, 1), (1, 1), (3, 7)])
def test_wilson_interval_matches_score_test_inversion(k, n):
    low, high = ev.wilson_interval(k, n)
    bf_low, bf_high = _wilson_brute_force(k, n)
    assert low == pytest.approx(bf_low, abs=2e-6)
    assert high == pytest.approx(bf_high, abs=2e-6)
    assert 0.0 <= low <= k / n <= high <= 1.0


@pytest.mark.parametrize("k,n", [(-1, 5), (6, 5), (0, 0)])
def test_wilson_interval_rejects_bad_counts(k, n):
    with pytest.raises(ValueError, match="successes"):
        ev.wilson_interval(k, n)


def _rollout(seed: int, max_reward: int, ret: float, latencies_ms: list[float]) -> ev.Rollout:
    lat = np.array(latencies_ms) / 1e3
    return ev.Rollout(seed, max_reward, max_reward == 4, ret, len(lat), lat)


@pytest.mark.parametrize(
    "task,expected",
    [
        ("transfer_cube", {"Touched": 0.8, "Lifted": 0.6, "Transfer": 0.2}),
        ("insertion", {"Grasp": 0.6, "Contact": 0.4, "Insert": 0.2}),
    ],
)
def test_summarize_maps_stages_to_table1_columns(task, expected):
    rollouts = [
        _rollout(0, 0, 0.0, [1.0, 2.0]),
        _rollout(1, 1, 10.0, [3.0]),
        _rollout(2, 2, 20.0, [4.0, 5.0]),
        _rollout(3, 3, 30.0, [6.0]),
        _rollout(4, 4, 40.0, [7.0, 8.0, 9.0, 10.0]),
    ]
    s = ev.summarize(task, rollouts)
    assert s["stages"] == pytest.approx(expected)
    assert s["reward_reached"] == pytest.approx({"1": 0.8, "2": 0.6, "3": 0.4, "4": 0.2})
    assert (s["episodes"], s["successes"], s["success_rate"]) == (5, 1, 0.2)
    assert s["success_ci95"] == pytest.approx(list(ev.wilson_interval(1, 5)))
    assert s["mean_return"] == pytest.approx(20.0)
    all_ms = np.arange(1.0, 11.0)
    assert s["latency_ms"]["mean"] == pytest.approx(all_ms.mean())
    assert s["latency_ms"]["p99"] == pytest.approx(np.percentile(all_ms, 99))
    assert s["latency_ms"]["max"] == pytest.approx(10.0)


def test_summarize_rejects_unknown_task_and_empty_input():
    with pytest.raises(ValueError, match="task must be one of"):
        ev.summarize("stack_blocks", [_rollout(0, 4, 1.0, [1.0])])
    with pytest.raises(ValueError, match="at least one"):
        ev.summarize("transfer_cube", [])


def test_rollout_seeds_are_consecutive_and_disjoint_from_training():
    assert ev.rollout_seeds(100, 3, training_seeds=range(50)) == [100, 101, 102]
    with pytest.raises(ValueError, match="include 2 seeds of the training episodes"):
        ev.rollout_seeds(48, 5, training_seeds=range(50))
    with pytest.raises(ValueError, match="episodes must be"):
        ev.rollout_seeds(0, 0)
