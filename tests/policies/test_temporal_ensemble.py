"""Temporal ensembling against the paper's formula evaluated by brute force."""

from __future__ import annotations

import numpy as np
import pytest

from alohakit.policies.temporal_ensemble import TemporalEnsembler


def brute_force(chunks: np.ndarray, t: int, m: float) -> np.ndarray:
    """tonyzhaozh/act imitate_episodes.py (temporal_agg): mean over chunks s <= t covering t,
    weights exp(-m*i), i=0 the oldest."""
    k = chunks.shape[1]
    covering = list(range(max(0, t - k + 1), t + 1))  # oldest first
    exponents = -m * np.arange(len(covering))
    weights = np.exp(exponents - exponents.max())  # the common factor cancels; no overflow
    preds = np.stack([chunks[s, t - s] for s in covering])  # (n, A)
    return (weights[:, None] * preds).sum(0) / weights.sum()


@pytest.mark.parametrize("m", [0.01, 0.1, -0.01, 0.0, 2.0])
@pytest.mark.parametrize("k", [1, 4, 10])
def test_matches_the_brute_force_formula_over_a_whole_episode(k, m):
    rng = np.random.default_rng(0)
    length = 3 * k + 7  # first steps (fewer than k chunks), steady state, the end
    chunks = rng.normal(size=(length, k, 5))
    ens = TemporalEnsembler(k, 5, m)
    for t in range(length):
        np.testing.assert_allclose(ens.update(chunks[t]), brute_force(chunks, t, m), rtol=1e-10, atol=1e-12)


def test_reset_starts_a_new_episode():
    rng = np.random.default_rng(1)
    chunks = rng.normal(size=(6, 3, 2))
    ens = TemporalEnsembler(3, 2, 0.01)
    for c in rng.normal(size=(5, 3, 2)):
        ens.update(c)
    ens.reset()
    for t in range(6):
        np.testing.assert_allclose(ens.update(chunks[t]), brute_force(chunks, t, 0.01), rtol=1e-10)


def test_long_episodes_stay_finite_with_large_m():
    ens = TemporalEnsembler(100, 14, 5.0)
    chunk = np.ones((100, 14))
    for _ in range(2000):
        action = ens.update(chunk)
    np.testing.assert_allclose(action, 1.0)


@pytest.mark.parametrize("m", [10.0, -10.0])
def test_weights_beyond_float_range_still_match_the_formula(m):
    # m * (k - 1) = 990 > 709: exp of it overflows a float64.
    rng = np.random.default_rng(2)
    k, length = 100, 230
    chunks = rng.normal(size=(length, k, 3))
    ens = TemporalEnsembler(k, 3, m)
    for t in range(length):
        np.testing.assert_allclose(ens.update(chunks[t]), brute_force(chunks, t, m), rtol=1e-9, atol=1e-12)


def test_first_step_is_the_first_prediction_and_shapes_are_checked():
    ens = TemporalEnsembler(4, 2, 0.01)
    chunk = np.arange(8.0).reshape(4, 2)
    np.testing.assert_array_equal(ens.update(chunk), chunk[0])
    with pytest.raises(ValueError, match=r"chunks of shape \(4, 2\)"):
        ens.update(np.zeros((5, 2)))
