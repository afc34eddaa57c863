"""The one in-memory episode format that sim recording, real recording and replay produce
and that training reads (the layout of the original ACT datasets,
tonyzhaozh/act ``record_sim_episodes.py``).

obs[0] is the reset observation; action[t] is the command sent after observing obs[t]; the
final observation is dropped, so every per-step array has the same length T.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from alohakit.robot import STATE_DIM


@dataclass
class Episode:
    """One demonstration, T steps.

    Attributes:
        qpos: (T, 14) joint positions, gripper normalized (0 closed, 1 open).
        qvel: (T, 14) joint velocities, same layout.
        action: (T, 14) commanded joint targets, gripper normalized.
        images: camera name -> (T, H, W, 3) uint8 RGB. May be empty.
        effort: (T, 14) motor currents; real robot only, else None.
        env_state: (T, S) object poses in the sim (cube 7; insertion peg 7 + socket 7),
            else None.
        sim: True for simulated episodes.
        attrs: extra scalar metadata written as HDF5 attributes that old readers ignore:
            for the sim ``task``, ``seed``, ``max_reward`` (highest stage reached),
            ``success``; for real episodes ``task``, ``mean_rate_hz``; always ``fps``.
    """

    qpos: np.ndarray
    qvel: np.ndarray
    action: np.ndarray
    images: dict[str, np.ndarray] = field(default_factory=dict)
    effort: np.ndarray | None = None
    env_state: np.ndarray | None = None
    sim: bool = True
    attrs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.qpos)
        for name in ("qpos", "qvel", "action", "effort"):
            arr = getattr(self, name)
            if arr is None:
                continue
            if arr.ndim != 2 or arr.shape != (n, STATE_DIM):
                raise ValueError(f"Episode.{name} must have shape ({n}, {STATE_DIM}), got {arr.shape}")
        if self.env_state is not None and (self.env_state.ndim != 2 or len(self.env_state) != n):
            raise ValueError(f"Episode.env_state must have shape ({n}, S), got {self.env_state.shape}")
        for cam, frames in self.images.items():
            if frames.ndim != 4 or frames.shape[0] != n or frames.shape[3] != 3 or frames.dtype != np.uint8:
                raise ValueError(
                    f"Episode.images[{cam!r}] must be ({n}, H, W, 3) uint8, "
                    f"got {frames.shape} {frames.dtype}"
                )

    def __len__(self) -> int:
        return len(self.qpos)

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(self.images)


class EpisodeBuilder:
    """Collects an episode step by step, in the step alignment above: ``add`` the
    observation an action was sent after, with that action; ``build`` stacks the rows.

    Args:
        sim: whether the episode comes from the simulation.
    """

    def __init__(self, sim: bool) -> None:
        self.sim = sim
        self._rows: dict[str, list[np.ndarray]] = {"qpos": [], "qvel": [], "action": [], "effort": [], "env_state": []}
        self._frames: dict[str, list[np.ndarray]] = {}

    def add(self, qpos, qvel, action, images: dict[str, np.ndarray] | None = None, effort=None,
            env_state=None) -> None:
        """One step: (14,) qpos, qvel, action; camera -> (H, W, 3) uint8; optional (14,)
        effort and (S,) env_state (given at every step or at none)."""
        for key, value in (("qpos", qpos), ("qvel", qvel), ("action", action), ("effort", effort),
                           ("env_state", env_state)):
            if value is not None:
                self._rows[key].append(np.asarray(value))
        for cam, image in (images or {}).items():
            self._frames.setdefault(cam, []).append(image)

    def __len__(self) -> int:
        return len(self._rows["qpos"])

    def build(self, attrs: dict[str, Any]) -> Episode:
        """The Episode of the steps added so far (its constructor checks the shapes)."""
        if not len(self):
            raise ValueError("an episode needs at least one step; none was added")

        def stacked(key: str) -> np.ndarray | None:
            rows = self._rows[key]
            return np.stack(rows) if rows else None

        return Episode(
            qpos=stacked("qpos"), qvel=stacked("qvel"), action=stacked("action"),
            images={cam: np.stack(f) for cam, f in self._frames.items()},
            effort=stacked("effort"), env_state=stacked("env_state"), sim=self.sim, attrs=dict(attrs),
        )
