"""Safety on every command sent to a follower (the step limit is LeRobot's
``max_relative_target``; the watchdog the motors' Bus_Watchdog).

``GoalClamp`` keeps each goal inside the joint limits and within a maximum step of the
present position, and counts what it changed (nothing is changed silently: the teleop
loop reports the counts). ``SafeStop`` is the one exit path on an unrecoverable error, a
stale sensor or Ctrl-C: it holds every follower it can still reach where it is (the
motors' Bus_Watchdog stops the others) and says what happened in one message. Every
follower command goes through ``GuardedArm.command``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import signal
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import serial

from alohakit.hardware.arm import Arm, ArmState
from alohakit.hardware.cameras import StaleCameraError
from alohakit.hardware.dynamixel.errors import MotorError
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


#: Joints that turn a full circle, so their angle wraps at +-pi (ticks 0 and 4095 of one turn,
#: https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/#present-position132): a leader that
#: crosses pi reads about -pi. Their goals are taken the short way round from the present position.
TURNING_JOINTS = ("forearm_roll", "wrist_rotate")


def short_way(goal: np.ndarray, reference: np.ndarray, turning: np.ndarray) -> np.ndarray:
    """The goal, with each ``turning`` joint's angle replaced by its equivalent (modulo
    2 pi) nearest ``reference``: a goal that wrapped from +pi to -pi stays a small step
    (the limit clamp then stops the joint at its limit) instead of a turn the long way."""
    out = np.array(goal, dtype=np.float64)
    wraps = turning & (np.abs(out - reference) > math.pi)
    out[wraps] = reference[wraps] + (out[wraps] - reference[wraps] + math.pi) % (2 * math.pi) - math.pi
    return out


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
        self.turning = np.array([j.name in TURNING_JOINTS for j in spec.joints])  # (7,)
        self.counts = ClampCounts()
        self.last: np.ndarray | None = None  # (7,) the last goal sent; None: step from present

    def __call__(self, goal: np.ndarray, present: np.ndarray) -> np.ndarray:
        """(7,) goal and present joint angles -> (7,) the goal to send.

        A follower's gripper steps from its last goal, not from where it is: closed on an
        object it stays short of the goal, and a step from the present position would cap
        the squeeze at a 10 degree error, far below the Current_Limit that is the gripper's
        real safety (current-based position mode, https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/#operating-mode11).
        forearm_roll and wrist_rotate goals go the short way round (``short_way``)."""
        reference = np.array(present, dtype=np.float64)
        if self.last is not None and self.spec.role == "follower":
            reference[6] = self.last[6]
        goal = short_way(goal, reference, self.turning)
        out = clamp_goal(goal, reference, self.lower, self.upper, self.max_step)
        self.last = out.copy()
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


class GuardedArm:
    """An arm whose every command passes the clamps: the only way alohakit commands a
    follower (leaders get the same limit clamps when the ceremony moves them).

    Args:
        arm: the arm.
        safety: the rig's safety settings.
    """

    def __init__(self, arm: Arm, safety: SafetyConfig):
        self.arm, self.safety = arm, safety
        self.clamp = GoalClamp(arm.spec, safety)
        self.follower = arm.spec.role == "follower"
        self.state: ArmState | None = None
        self.rearmed = 0  # times the watchdog had to be re-armed after a quiet spell
        self._armed = False
        self._last_command_s = 0.0

    @property
    def name(self) -> str:
        return self.arm.name

    def read(self) -> ArmState:
        """Read the arm (full state for a follower, positions for a leader)."""
        if self.follower:
            self.state = self.arm.read_state()
        else:
            zeros = np.zeros(7)
            self.state = ArmState(self.arm.read_positions(), zeros, zeros)
        return self.state

    def command(self, goal: np.ndarray) -> np.ndarray:
        """Clamp a (7,) goal against the last read position and send it; returns what was
        sent. Reads first if nothing has been read yet."""
        present = (self.state or self.read()).position
        sent = self.clamp(goal, present)
        now = time.perf_counter()
        if self._armed and now - self._last_command_s > self.safety.watchdog_ms / 1e3:
            # The host went quiet for longer than the watchdog: the motors have stopped
            # and refuse goals until it is cleared (https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/#bus-watchdog98). Sync writes get
            # no reply, so without this the goals would be dropped silently.
            log.warning("%s: %.0f ms since the last command (watchdog %d ms); re-arming",
                        self.name, (now - self._last_command_s) * 1e3, self.safety.watchdog_ms)
            self.set_watchdog(False)
            self.set_watchdog(True)
            self.rearmed += 1
        self.arm.write_goals(sent)
        self._last_command_s = time.perf_counter()
        return sent

    def tolerate_gripper_overload(self) -> None:
        """A follower gripper's overload shutdown (the most common ALOHA fault: the gripper
        squeezed too long) no longer stops the loop: the gripper goes limp, the arm goes on,
        ``gripper_fault`` says so, and the opening's gripper reboot clears it."""
        self.arm.bus.tolerated.add(self.arm.spec.gripper.master_id)

    @property
    def gripper_fault(self) -> bool:
        """The gripper reported an overload since its last reboot (tolerate_gripper_overload)."""
        return self.arm.spec.gripper.master_id in self.arm.bus.alerts

    def set_watchdog(self, armed: bool) -> None:
        """Arm (the rig's watchdog_ms) or clear Bus_Watchdog on every joint. Writing 0
        also clears a watchdog that fired, which otherwise blocks new goals."""
        armed = armed and self.safety.watchdog_units > 0
        ids = self.arm.ids  # one sync write for the seven joints
        self.arm.bus.sync_write(ids, "Bus_Watchdog", [self.safety.watchdog_units if armed else 0] * len(ids))
        self._armed = armed
        self._last_command_s = time.perf_counter()

    def hold(self, fresh: bool = False) -> None:
        """Make where the arm is its goal, inside the joint limits (raises if the arm cannot
        be reached).

        Args:
            fresh: read the arm now first (the ceremony, before torque goes on: the motors
                keep their last goal). Without it (a safe stop) the last good state is
                used, and nothing is written when there is none: the read that just failed
                is not retried, and what a fresh read returns after a fault (a late reply
                to an abandoned request) must never become a goal.
        """
        if fresh:
            self.read()
        if self.state is None:
            log.warning("%s: never read, so nothing to hold; its Bus_Watchdog stops it if armed", self.name)
            return
        present = self.state.position
        self.arm.write_goals(clamp_goal(present, present, self.clamp.lower, self.clamp.upper, self.clamp.max_step))
        self.clamp.last = None  # the next step starts from the present position


class SafeStop(RuntimeError):
    """A loop stopped and the followers were held; the message says what happened.

    Attributes:
        interrupted: True when the cause was Ctrl-C.
    """

    def __init__(self, message: str, interrupted: bool = False):
        super().__init__(message)
        self.interrupted = interrupted


def describe_motor_error(error: MotorError, arms: list[GuardedArm]) -> str:
    """A motor error with the arm and joint it came from."""
    for g in arms:
        spec = g.arm.spec
        if spec.port == error.port:
            joint = next((j.name for j in spec.joints if error.motor_id in j.ids), None)
            where = f"{spec.name} {joint} (motor {error.motor_id})" if joint else spec.name
            return f"{where}: {error}"
    return str(error)


def hold_all(arms: list[GuardedArm]) -> str:
    """Hold every follower where it is; never raises. Returns what could be held."""
    held, failed = [], []
    for g in arms:
        if not g.follower:
            continue
        try:
            g.hold()
            held.append(g.name)
        except (MotorError, OSError) as e:  # that arm's bus is gone: its watchdog stops it
            failed.append(g.name)
            log.error("could not hold %s: %s", g.name, e)
    parts = []
    if held:
        parts.append(f"holding position: {', '.join(held)}")
    if failed:
        parts.append(f"unreachable (stopped by their Bus_Watchdog if armed): {', '.join(failed)}")
    return "; ".join(parts) or "no follower to hold"


@contextlib.contextmanager
def terminate_as_interrupt():
    """Inside the block SIGTERM raises KeyboardInterrupt, so ``kill`` takes Ctrl-C's path
    (hold the followers, the summary, exit 130). Only in the main thread; restored after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def stop_safely(arms: list[GuardedArm]):
    """Turn a motor error, a stale camera, a port that went away (a USB unplug: pyserial's
    SerialException, an OSError), Ctrl-C or SIGTERM inside the block into a held robot and
    one SafeStop saying what happened.

    Raises:
        SafeStop: from the original exception.
    """
    try:
        yield
    except KeyboardInterrupt as e:
        held = hold_all(arms)
        # The SafeStop carries the message; whoever catches it prints it once. A warning
        # here (Python prints those by default) printed it twice, glued to the stats line.
        log.info("Ctrl-C: stopped; %s", held)
        raise SafeStop(f"stopped by Ctrl-C; {held}", interrupted=True) from e
    except (MotorError, StaleCameraError, serial.SerialException, ConnectionError) as e:
        what = describe_motor_error(e, arms) if isinstance(e, MotorError) else str(e)
        if isinstance(e, serial.SerialException):
            what = f"a motor port went away (USB unplugged?): {e}"
        held = hold_all(arms)
        log.info("safe stop: %s; %s", what, held)
        raise SafeStop(f"safe stop: {what}; {held}") from e
