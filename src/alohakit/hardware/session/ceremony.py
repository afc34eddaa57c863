"""The opening and closing of a teleoperation session (opening_ceremony in the original
aloha's aloha_scripts/record_episodes.py, github.com/tonyzhaozh/aloha).

Opening: reboot the follower grippers (clears an overload shutdown), set the operating
modes and the follower gripper current limit where they differ (EEPROM, so with torque off:
one joint at a time, the others holding, so no arm falls; a configured kit needs no write),
torque on with the goal set to the present position (no jump), move all arms to the start pose along an
interpolated path, the grippers to leader-mid / follower-closed, then release the leader
grippers and wait for the operator to close both (or press a key); then release the
leader arms. Closing an episode: leaders torque on where they are, follower grippers
open. Closing the session: all arms to the rest pose, watchdog cleared.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np

from alohakit.hardware.loop import DeadlineLoop
from alohakit.hardware.safety import GuardedArm
from alohakit.hardware.stored_config import compare, expected_registers, read_stored, write_joint
from alohakit.robot import ARM_JOINTS, FPS, START_ARM_POSE

log = logging.getLogger(__name__)

START_MOVE_S = 1.5  # the original opening_ceremony's move_time
GRIPPER_MOVE_S = 0.5
REST_MOVE_S = 2.0
SETTLE_S = 1.0  # at most this long after a move for clamped goals to arrive
#: The arms' folded rest pose (the original ALOHA's sleep pose), 6 joints (rad).
REST_ARM_POSE = (0.0, -1.7, 1.55, 0.12, 0.65, 0.0)

GRIPPER = ("gripper",)


def move(arms: list[GuardedArm], targets: list[np.ndarray], seconds: float) -> None:
    """Move arms together from where they are to (7,) targets, linearly over ``seconds``
    at FPS; NaN entries in a target keep that joint where it is. Where the step clamp
    held a goal back, the targets are then held for up to SETTLE_S more until every goal
    sent is the target itself. Moving no arms takes no time."""
    if not arms:
        return
    starts = [g.read().position.copy() for g in arms]
    ends = [np.where(np.isnan(t), s, t) for s, t in zip(starts, targets)]
    steps = max(1, round(seconds * FPS))
    for n in DeadlineLoop(cycles=steps + round(SETTLE_S * FPS)):
        a = min(1.0, (n + 1) / steps)
        reached = True
        for g, s, e in zip(arms, starts, ends):
            g.read()
            goal = (1 - a) * s + a * e
            reached &= bool(np.array_equal(g.command(goal), goal))
        if a == 1.0 and reached:
            return
    log.warning("move did not reach its targets within %.1f s (step clamp); continuing",
                seconds + SETTLE_S)


def _pose(arm_pose, gripper=np.nan) -> np.ndarray:
    return np.array([*arm_pose, gripper], dtype=np.float64)


def reboot_grippers(followers: list[GuardedArm]) -> None:
    """Reboot each follower gripper (clears an overload shutdown); returns once they
    answer again."""
    for g in followers:
        g.arm.bus.reboot(g.arm.spec.gripper.master_id)


#: The stored registers the opening sets (the rest is checked when the arm is opened).
SETUP_REGISTERS = ("Operating_Mode", "Current_Limit")


def setup(leaders: list[GuardedArm], followers: list[GuardedArm], current_limit: int) -> None:
    """Modes and gripper current limit where they differ, cleared watchdog, torque on
    without a jump."""
    for g in [*leaders, *followers]:
        configure(g, current_limit)
    for g in followers:
        g.set_watchdog(False)
    for g in [*leaders, *followers]:
        torque_on(g)


def configure(g: GuardedArm, current_limit: int) -> None:
    """Write SETUP_REGISTERS of the joints whose masters hold other values, one joint at a
    time with only that joint's torque off (its shadows hear the master's writes)."""
    spec = g.arm.spec
    masters = set(spec.master_ids)
    expected = {m: {r: v for r, v in values.items() if r in SETUP_REGISTERS}
                for m, values in expected_registers(spec, current_limit).items() if m in masters}
    differences = compare(spec, expected, read_stored(g.arm.bus, spec, SETUP_REGISTERS))
    for joint in {d.joint: None for d in differences}:
        ids = spec.joint(joint).ids
        write_joint(g.arm.bus, ids[:1], {ids[0]: {d.register: d.expected for d in differences if d.joint == joint}})


def torque_on(g: GuardedArm) -> None:
    """Torque on where it is off, after making every goal the present position (a joint
    already holding keeps holding where it is)."""
    bus, ids = g.arm.bus, g.arm.ids
    off = [i for i, on in zip(ids, bus.sync_read(ids, "Torque_Enable")) if not on]
    if off:
        g.hold(fresh=True)
        for motor_id in off:
            bus.write(motor_id, "Torque_Enable", 1)


def wait_for_start(leaders: list[GuardedArm], start_requested: Callable[[], bool] | None = None,
                   timeout_s: float | None = None) -> str:
    """Wait until the operator closes both leader grippers below their gesture threshold
    or ``start_requested()`` returns True.

    Returns:
        "gesture" or "key".

    Raises:
        TimeoutError: nothing happened within ``timeout_s``.
    """
    cycles = None if timeout_s is None else max(1, round(timeout_s * FPS))
    for _ in DeadlineLoop(cycles=cycles):
        if start_requested is not None and start_requested():
            return "key"
        if all(gripper_closed(g) for g in leaders):
            return "gesture"
    raise TimeoutError(f"the operator did not close both leader grippers within {timeout_s} s")


def gripper_closed(leader: GuardedArm) -> bool:
    """The leader's gripper is closed past its gesture threshold (normalized, so a rig
    whose gripper closes towards larger angles works too)."""
    spec = leader.arm.spec
    angle = leader.read().position[6]
    cal = spec.gripper_joint
    return bool(cal.normalize(angle) < cal.normalize(spec.gesture_closed_below))


def opening(leaders: list[GuardedArm], followers: list[GuardedArm], current_limit: int,
            start_requested: Callable[[], bool] | None = None,
            timeout_s: float | None = None, configure_motors: bool = True) -> str:
    """The opening ceremony; returns how the operator started ("gesture" or "key"; "none"
    without leaders, where nobody is waited for).

    Args:
        leaders, followers: the arms (either list may be empty: the sim teleop has no
            real followers, the real env no leaders).
        current_limit: follower gripper Current_Limit.
        start_requested: polled while waiting; True starts (a key press).
        timeout_s: give up waiting for the operator after this long.
        configure_motors: check the modes and current limit (the session's first opening);
            False only reboots the follower grippers and turns their torque on again.
    """
    reboot_grippers(followers)
    if configure_motors:
        setup(leaders, followers, current_limit)
    else:
        for g in followers:  # the reboot reset their RAM: torque off, watchdog cleared
            torque_on(g)
    arms = [*leaders, *followers]
    move(arms, [_pose(START_ARM_POSE)] * len(arms), START_MOVE_S)
    grippers = [_pose(START_ARM_POSE, g.arm.spec.gripper_joint.unnormalize(0.5)) for g in leaders]
    grippers += [_pose(START_ARM_POSE, g.arm.spec.gripper_joint.close) for g in followers]
    move(arms, grippers, GRIPPER_MOVE_S)
    how = "none"
    if leaders:
        for g in leaders:
            g.arm.torque(False, GRIPPER)
        how = wait_for_start(leaders, start_requested, timeout_s)
        for g in leaders:
            g.arm.torque(False, ARM_JOINTS)
    log.info("opening done (started by %s)", how)
    return how


def end_episode(leaders: list[GuardedArm], followers: list[GuardedArm]) -> None:
    """After an episode: leaders torque on where they are, follower grippers open."""
    for g in leaders:
        g.hold(fresh=True)
        g.arm.torque(True)
    opened = [_pose([np.nan] * 6, g.arm.spec.gripper_joint.open) for g in followers]
    move(followers, opened, GRIPPER_MOVE_S)


def closing(leaders: list[GuardedArm], followers: list[GuardedArm]) -> None:
    """End of the session: leaders torque on, grippers open, all arms to the rest pose,
    followers' watchdog cleared (torque stays on: the arms hold the rest pose)."""
    end_episode(leaders, followers)
    arms = [*leaders, *followers]
    move(arms, [_pose(REST_ARM_POSE)] * len(arms), REST_MOVE_S)
    for g in followers:
        g.set_watchdog(False)
