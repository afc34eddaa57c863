"""Temporal ensembling of overlapping action chunks (Zhao et al. 2023, Section IV-A;
tonyzhaozh/act imitate_episodes.py, ``temporal_agg``).

Queried every step, the policy has predicted step t in every chunk from steps
s = max(0, t-k+1) .. t. The executed action is their weighted mean with weights
w_i = exp(-m * i), i = 0 the oldest prediction. Since i = s - s_oldest and the
normalization cancels a common factor, the weight of chunk s can be taken as
exp(-m * (s - t)) for every chunk covering t: it only depends on the chunk's age.

So the ensembler keeps, for each of the next k steps, the weighted mean of the predictions
so far and the log of their weight sum, in a ring buffer. Each step it ages all entries
(adds m to the log weights), folds the new chunk in with weight 1 and pops the current
step: O(k) work per step instead of re-weighting up to k stored chunks. Weights live in
the log domain because e^(m(k-1)) overflows a float64 once m(k-1) > 709 (m = 10 with
k = 100, say); the mean moves towards a new prediction by 1 / (1 + e^logW), which is
finite for any weight.
"""

from __future__ import annotations

import math

import numpy as np


class TemporalEnsembler:
    """Online weighted average of all chunks that predicted the current step.

    Args:
        chunk_size: k, the length of every chunk.
        action_dim: Size of one action.
        m: Weight decay per step of age; w_i = exp(-m * i), i = 0 the oldest (m > 0 favours
            old predictions, the paper's choice m = 0.01; m < 0 favours new ones).
    """

    def __init__(self, chunk_size: int, action_dim: int, m: float) -> None:
        if chunk_size < 1:
            raise ValueError(f"TemporalEnsembler chunk_size must be >= 1, got {chunk_size}")
        if not math.isfinite(m):
            raise ValueError(f"TemporalEnsembler m must be a finite number, got {m!r}")
        self.chunk_size = chunk_size
        self.m = m
        self._means = np.zeros((chunk_size, action_dim))  # (k, A) weighted means, ring over steps
        self._log_weights = np.full(chunk_size, -np.inf)  # (k,) log of each slot's weight sum
        self._t = 0

    def reset(self) -> None:
        """Start a new episode."""
        self._means[:] = 0.0
        self._log_weights[:] = -np.inf
        self._t = 0

    def update(self, chunk: np.ndarray) -> np.ndarray:
        """Add the chunk predicted at the current step and return the action to execute.

        Args:
            chunk: (k, A) actions for steps t .. t+k-1.

        Returns:
            (A,) float64 ensembled action for step t; the ensembler then moves to t+1.
        """
        k = self.chunk_size
        if chunk.shape != self._means.shape:
            raise ValueError(f"TemporalEnsembler expects chunks of shape {self._means.shape}, got {chunk.shape}")
        self._log_weights += self.m  # every stored prediction ages one step
        slots = (self._t + np.arange(k)) % k  # ring slot of steps t .. t+k-1
        # share of the new prediction (weight 1 = e^0) in each slot: 1 / (1 + W)
        share = np.exp(-np.logaddexp(self._log_weights[slots], 0.0))  # (k,), 1 for an empty slot
        self._means[slots] += share[:, None] * (chunk - self._means[slots])
        self._log_weights[slots] = np.logaddexp(self._log_weights[slots], 0.0)
        now = self._t % k
        action = self._means[now].copy()
        # the slot is reused for step t+k, whose first prediction comes from chunk t+1
        self._means[now] = 0.0
        self._log_weights[now] = -np.inf
        self._t += 1
        return action
