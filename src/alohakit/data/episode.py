"""The one in-memory episode format that sim recording, real recording and replay produce
and that training reads (REFERENCE section 2 for the step alignment).

obs[0] is the reset observation; action[t] is the command sent after observing obs[t]; the
final observation is dropped, so every per-step array has the same length T.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from alohakit.robot import STATE_DIM

#: Camera names of the simulated ALOHA and of the real rig (REFERENCE sections 1 and 4).
SIM_CAMERAS = ("top", "angle", "front_close", "left_wrist", "right_wrist")
REAL_CAMERAS = ("cam_high", "cam_low", "cam_left_wrist", "cam_right_wrist")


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
