"""A stochastic operator model: human-like variations of the scripted waypoint plans.

The paper's human sim data (Section 5) were teleoperated: each episode takes its own path,
at its own pace, with pauses, grasps the object where the hand happens to land, hands over
or inserts in one of several ways, and shakes a little. `HumanOperator` draws all of that
per episode from one seed, on top of the task's scripted plan (``alohakit.sim.waypoints``,
named by the task registry), and is executed by the same mocap rollout and joint replay
(``alohakit.scripted``), so a kept episode is one that succeeded after the replay.

Per episode (numpy's default_rng(seed)):

* mode: one of the task's `MODES` (transfer: where the hand-over happens; insertion:
  which arm reaches the meeting point first, and at which height), plus a jitter of
  `MODE_JITTER_M` around it;
* grasp point: the grasp waypoints shifted along the object by up to `GRASP_OFFSET_M`;
* approach path: each free-space segment bent through a via-point (a half-sine bump of
  up to `VIA_POINT_M`, zero at both ends, so the waypoints are still reached);
* speed profile: a time warp shared by both arms (so the hand-over stays synchronized):
  each segment between waypoint times stretched by a log-normal factor, eased between
  constant speed and a minimum-jerk profile, with 0-2 pauses of `PAUSE_STEPS`, and the
  whole plan fitted into the human episode length (`HUMAN_EPISODE_LEN`: the paper's
  human data, transfer 400 steps, insertion 500);
* care: the transfer's lift, carry and hand-over (plan steps 170-310) never faster than
  `CAREFUL_STRETCH` times the scripted pace, the free-space segments hurried to make up
  for it (`Layout.careful`): at the drawn pace the cube fell after the hand-over in 8 of
  20 replays, 3 of 20 with the care;
* tremor: band-limited Gaussian noise (`TREMOR_BAND_HZ`, `TREMOR_STD_M` per axis) on
  both hands' positions, steadied to `STEADY_SHARE` of it (over `STEADY_RAMP` plan steps)
  from the task's fine phase on (`Layout.steady`: the hand-over, the insertion), as an
  operator slows down and steadies the hands there. At full amplitude through the fine
  phase the peg missed the hole in 7 of 20 insertion episodes (stage 3, contact, never
  4) and 9 of 20 kept transfers let the cube fall after the left gripper had touched it
  (scored a success by the paper's max-reward rule; final stage 0); without tremor the 7
  failing insertion seeds all went in (benchmarks/bench_operator.py, the README has the
  counts).

Pure numpy; the scripted operator is untouched (``alohakit.scripted.ScriptedPolicy``), but
for "scripted-push", which is the scripted plan with this model's push alone (`pressed`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from alohakit.robot import FPS
from alohakit.sim.suite import task_info
from alohakit.sim.waypoints import Waypoint, interpolate

#: Steps per episode of the paper's human sim datasets (tonyzhaozh/act constants.py).
HUMAN_EPISODE_LEN = {"transfer_cube": 400, "insertion": 500}
#: Who demonstrates: the paper's scripted policy; the same with the hands pressed together
#: after the insertion (`pressed`: the public plan stops exactly where the peg meets the pin,
#: so most scripted insertions touch it for 2-3 steps and spring back); the operator model.
OPERATORS = ("scripted", "scripted-push", "human")
MODE_JITTER_M = 0.01
GRASP_OFFSET_M = 0.006
VIA_POINT_M = 0.04
PAUSE_STEPS = (5, 20)
TREMOR_BAND_HZ = (0.5, 3.0)
TREMOR_STD_M = 0.0015
STEADY_SHARE = 0.25
CAREFUL_STRETCH = 1.2
STEADY_RAMP = 20


@dataclass(frozen=True)
class Layout:
    """Which waypoints of a task's plan (index in the left and right lists) play which part."""

    meet: tuple[int, int]  # first waypoint at the meeting point, left and right
    grasp: tuple[tuple[int, ...], tuple[int, ...]]  # waypoints around the grasped object
    free: tuple[tuple[int, ...], tuple[int, ...]]  # segments (ending at waypoint i) in free space
    grasp_axes: tuple[float, float, float]  # relative grasp offset range per axis
    push: tuple[int, float] = (0, 0.0)  # from waypoint i on, the hands pressed this much further together (x)
    steady: float = float("inf")  # plan time from which the tremor ramps down to STEADY_SHARE
    careful: tuple[float, float] | None = None  # plan-time span never faster than CAREFUL_STRETCH x the plan


LAYOUTS = {
    "transfer_cube": Layout(meet=(1, 4), grasp=((), (1, 2, 3)), free=((1,), (1, 4)), grasp_axes=(1.0, 0.6, 0.0),
                            steady=210,  # the right arm nears the meeting point
                            careful=(170, 310)),  # lift, carry and hand over
    "insertion": Layout(meet=(4, 4), grasp=((1, 2, 3), (1, 2, 3)), free=((1, 4), (1, 4)), grasp_axes=(1.0, 0.0, 0.0),
                        push=(5, 0.015), steady=255),  # the first arm reaches the meeting point
}

#: name -> (meeting point offset xyz, steps the left and right arms reach it earlier).
MODES = {
    "transfer_cube": {
        "handover-mid": ((0.0, 0.0, 0.0), (0, 0)),
        "handover-high-left": ((-0.04, 0.0, 0.05), (0, 0)),
    },
    "insertion": {
        "socket-first-high": ((0.0, 0.0, 0.04), (30, 0)),
        "peg-first-high": ((0.0, 0.0, 0.04), (0, 15)),
    },
}


def human_episode_len(task: str) -> int:
    return HUMAN_EPISODE_LEN.get(task, task_info(task).episode_len)


def _shift(w: Waypoint, dxyz=(0.0, 0.0, 0.0), dt: int = 0) -> Waypoint:
    return Waypoint(w.t - dt, tuple(float(a + b) for a, b in zip(w.xyz, dxyz)), w.quat, w.gripper)


def _press(w: Waypoint, i: int, arm: int, layout: Layout) -> Waypoint:
    """Waypoint ``i`` of ``arm`` (0 left) with the layout's push: from its push waypoint on,
    the hands pressed together along x, as an operator presses until the peg is in."""
    if not layout.push[1] or i < layout.push[0]:
        return w
    return _shift(w, ((1 if arm == 0 else -1) * layout.push[1], 0.0, 0.0))


def pressed(task: str, plans: tuple[list[Waypoint], list[Waypoint]]) -> tuple[list[Waypoint], list[Waypoint]]:
    """The scripted plans of ``task`` with the operator model's push (``Layout.push``);
    ValueError for a task the push does not change."""
    layout = LAYOUTS.get(task)
    if layout is None or not layout.push[1]:
        raise ValueError(f"operator scripted-push changes only {', '.join(pushing_tasks())}, not {task!r}: "
                         f"use operator scripted")
    left, right = ([_press(w, i, arm, layout) for i, w in enumerate(plan)] for arm, plan in enumerate(plans))
    return left, right


def pushing_tasks() -> tuple[str, ...]:
    """The tasks whose plan the operator model pushes (what scripted-push applies to)."""
    return tuple(task for task, layout in LAYOUTS.items() if layout.push[1])


def _tremor(rng: np.random.Generator, steps: int) -> np.ndarray:
    """(steps, 2, 3) band-limited Gaussian noise, TREMOR_STD_M per axis."""
    spectrum = np.fft.rfft(rng.standard_normal((2, 3, steps)), axis=-1)
    freqs = np.fft.rfftfreq(steps, d=1.0 / FPS)
    spectrum[..., (freqs < TREMOR_BAND_HZ[0]) | (freqs > TREMOR_BAND_HZ[1])] = 0
    noise = np.fft.irfft(spectrum, n=steps, axis=-1)
    noise *= TREMOR_STD_M / max(noise.std(), 1e-12)
    return np.moveaxis(noise, -1, 0)


class HumanOperator:
    """Open-loop human-like policy for the mocap env: ``action(t)`` -> (16,), as
    ``alohakit.scripted.ScriptedPolicy``; everything is drawn from ``seed`` at construction.

    Args:
        task: a name of the task registry (one with a `LAYOUTS` entry).
        object_pose: env_state at t = 0.
        start: (2, 7) mocap poses at t = 0.
        seed: draws this episode's operator.
        episode_len: steps of the episode (default `human_episode_len`).
    """

    def __init__(self, task: str, object_pose: np.ndarray, start: np.ndarray, seed: int,
                 episode_len: int | None = None) -> None:
        if task not in LAYOUTS:
            raise ValueError(f"no human operator model for task {task!r}; tasks: {', '.join(LAYOUTS)}")
        rng = np.random.default_rng(seed)
        self.episode_len = episode_len or human_episode_len(task)
        layout = LAYOUTS[task]
        names = list(MODES[task])
        self.mode = names[int(rng.integers(len(names)))]
        offset, early = MODES[task][self.mode]
        meet = np.add(offset, rng.uniform(-MODE_JITTER_M, MODE_JITTER_M, 3))
        plans = task_info(task).waypoints(np.asarray(object_pose), np.asarray(start))
        self.arms = []
        for arm, plan in enumerate(plans):
            grasp = rng.uniform(-1, 1, 3) * np.multiply(layout.grasp_axes, GRASP_OFFSET_M)
            wps = []
            for i, w in enumerate(plan):
                if i >= layout.meet[arm]:
                    w = _shift(w, meet, early[arm] if i == layout.meet[arm] else 0)
                elif i in layout.grasp[arm]:
                    w = _shift(w, grasp)
                wps.append(_press(w, i, arm, layout))
            bumps = {i: self._via(rng) for i in layout.free[arm]}
            self.arms.append((wps, bumps))
        self._warp(rng, sorted({w.t for wps, _ in self.arms for w in wps}), layout.careful)
        self.tremor = _tremor(rng, self.episode_len)
        self.steady = layout.steady

    @staticmethod
    def _via(rng: np.random.Generator) -> np.ndarray:
        bump = rng.normal(0.0, VIA_POINT_M / 2, 3)
        bump[2] = abs(bump[2])  # arc over, never under
        return bump * min(1.0, VIA_POINT_M / max(np.linalg.norm(bump), 1e-12))

    def _warp(self, rng: np.random.Generator, knots: list[int], careful: tuple[float, float] | None = None) -> None:
        """Human time of each plan knot (shared by both arms), and each segment's easing; the
        segments inside ``careful`` last at least CAREFUL_STRETCH times the plan's, the others
        take up the difference."""
        durations = np.diff(knots) * np.clip(np.exp(rng.normal(0.0, 0.15, len(knots) - 1)), 0.75, 1.35)
        pauses = np.zeros(len(knots) - 1)
        for i in rng.choice(np.arange(1, len(knots) - 2), size=int(rng.integers(0, 3)), replace=False):
            pauses[i] = rng.integers(*PAUSE_STEPS)
        target = self.episode_len * rng.uniform(0.93, 0.99)
        durations *= (target - pauses.sum()) / durations.sum()
        if careful is not None:
            slow = (np.asarray(knots[:-1]) >= careful[0]) & (np.asarray(knots[1:]) <= careful[1])
            durations[slow] = np.maximum(durations[slow], CAREFUL_STRETCH * np.diff(knots)[slow])
            durations[~slow] *= (target - pauses.sum() - durations[slow].sum()) / durations[~slow].sum()
        starts = np.concatenate([[0.0], np.cumsum(durations + pauses)[:-1]])
        # segment i: hold for pauses[i], then move from knot i to i + 1 in durations[i]
        self.knots, self.starts, self.pauses, self.durations = np.asarray(knots, float), starts, pauses, durations
        self.ease = rng.uniform(0.3, 0.7, len(durations))  # share of minimum jerk in each segment

    def plan_time(self, t: float) -> float:
        """The scripted plan's time at human step ``t``."""
        i = int(np.searchsorted(self.starts, t, side="right") - 1)
        if i < 0:
            return float(self.knots[0])
        frac = np.clip((t - self.starts[i] - self.pauses[i]) / self.durations[i], 0.0, 1.0)
        jerk = frac ** 3 * (10 - 15 * frac + 6 * frac ** 2)
        frac = (1 - self.ease[i]) * frac + self.ease[i] * jerk
        return float(self.knots[i] + frac * (self.knots[i + 1] - self.knots[i]))

    def tremor_scale(self, plan_t: float) -> float:
        """1 before the fine phase, ramping to STEADY_SHARE over STEADY_RAMP plan steps."""
        ramp = np.clip((plan_t - self.steady) / STEADY_RAMP, 0.0, 1.0)
        return float(1.0 - (1.0 - STEADY_SHARE) * ramp)

    def action(self, t: int) -> np.ndarray:
        ts = self.plan_time(t)
        out = []
        for arm, (wps, bumps) in enumerate(self.arms):
            pose = interpolate(wps, ts)
            for i, bump in bumps.items():
                a, b = wps[i - 1].t, wps[i].t
                if a < ts < b:
                    pose[:3] += np.sin(np.pi * (ts - a) / (b - a)) * bump
            pose[:3] += self.tremor_scale(ts) * self.tremor[min(t, self.episode_len - 1), arm]
            out.append(pose)
        return np.concatenate(out)
