"""The Policy interface shared by ACT and the baselines (docs/ARCHITECTURE.md, "Policy")."""

from __future__ import annotations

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
