"""The Policy interface shared by ACT and the baselines (docs/ARCHITECTURE.md, "Policy")."""

from __future__ import annotations

import time
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Policy(Protocol):
    """A closed-loop controller: one observation in, one 14-d joint action out."""

    def reset(self) -> None:
        """Forget all state of the previous rollout (call at the start of each rollout)."""

    def select_action(self, obs: dict[str, Any]) -> np.ndarray:
        """Action for the current step.

        Args:
            obs: The env observation: "qpos" (14,), "images" {camera: (H, W, 3) uint8},
                "env_state" (S,), as docs/ARCHITECTURE.md ("Env") defines it.

        Returns:
            (14,) float64 joint-space action.
        """


class PolicyClock:
    """Seconds of a policy's own work on one observation: the wall time since the clock was
    made, less what the sim spent meanwhile rendering the observation's lazy camera images
    (their `render_seconds`, sim.render.LazyImages), which is the env's cost. A real
    robot's images are read before the policy gets them and carry no such attribute."""

    def __init__(self, obs: dict[str, Any]) -> None:
        self._images = obs.get("images")
        self._rendered, self._start = self._render_seconds(), time.perf_counter()

    def _render_seconds(self) -> float:
        return getattr(self._images, "render_seconds", 0.0)

    def seconds(self) -> float:
        return time.perf_counter() - self._start - (self._render_seconds() - self._rendered)
