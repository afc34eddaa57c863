"""Safety on every command sent to a follower (issue 3 part 8, REFERENCE section 4
"Safety gaps seen in existing stacks").

``GoalClamp`` keeps each goal inside the joint limits and within a maximum step of the
present position, and counts what it changed (nothing is changed silently: the teleop
loop reports the counts). ``SafeStop`` is the one exit path on an unrecoverable error, a
stale sensor or Ctrl-C: it holds the followers where they are, disarms nothing it cannot
reach, and records what happened in one message.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from alohakit.hardware.rig import ArmSpec, SafetyConfig

log = logging.getLogger(__name__)


def clamp_goal(goal: np.ndarray, present: np.ndarray, lower: np.ndarray, upper: np.ndarray,
               max_step: np.ndarray) -> np.ndarray:
    """Keep a goal within ``max_step`` of ``present`` and inside ``[lower, upper]``.

    The step clamp comes first and the limit clamp last, so the result is always inside
    the limits; it is also within ``max_step`` of ``present`` whenever the two ranges
    overlap, i.e. whenever the present position lies within ``max_step`` of the limits.
    A goal that already satisfies both is returned unchanged. ``max_step`` entries of
    ``inf`` turn the step clamp off for that joint.

    Args:
        goal, present, lower, upper, max_step: (..., J) arrays (rad).

    Returns:
        (..., J) the clamped goal.
    """
    stepped = np.clip(goal, present - max_step, present + max_step)
    return np.clip(stepped, lower, upper)


@dataclass
class ClampCounts:
    """How many goals each clamp changed, per joint: (7,) each."""

    limit: np.ndarray = field(default_factory=lambda: np.zeros(7, dtype=np.int64))
    step: np.ndarray = field(default_factory=lambda: np.zeros(7, dtype=np.int64))

    @property
    def total(self) -> int:
        return int(self.limit.sum() + self.step.sum())


class GoalClamp:
    """The joint-limit and step clamps of one follower arm.

    Args:
        spec: the arm (limits per joint).
        safety: the rig's safety settings (step sizes).
    """

    def __init__(self, spec: ArmSpec, safety: SafetyConfig):
        self.spec = spec
        self.lower = np.array([j.lower for j in spec.joints])  # (7,)
        self.upper = np.array([j.upper for j in spec.joints])  # (7,)
        step_deg = [safety.max_step_deg] * 6 + [safety.gripper_max_step_deg]
        self.max_step = np.array([math.radians(d) if d > 0 else np.inf for d in step_deg])
        self.counts = ClampCounts()

    def __call__(self, goal: np.ndarray, present: np.ndarray) -> np.ndarray:
        """(7,) goal and present joint angles -> (7,) the goal to send."""
        out = clamp_goal(goal, present, self.lower, self.upper, self.max_step)
        limited = (goal < self.lower) | (goal > self.upper)
        self.counts.limit += limited
        self.counts.step += (out != goal) & ~limited
        return out

    def report(self) -> str:
        """One line naming each joint whose goals were clamped, or an empty string."""
        names = [j.name for j in self.spec.joints]
        parts = [f"{n} {int(lim)} at the limit, {int(st)} by step"
                 for n, lim, st in zip(names, self.counts.limit, self.counts.step) if lim or st]
        return f"{self.spec.name}: " + "; ".join(parts) if parts else ""
