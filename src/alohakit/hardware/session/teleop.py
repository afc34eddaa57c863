"""Leader-to-follower teleoperation at robot.FPS.

Each cycle reads both followers (the observation), reads both leaders (the action: six
joint angles one to one and the gripper as a normalized leader joint angle, as
get_action in the original aloha's aloha_scripts/record_episodes.py), and sends the followers the leader joints plus the gripper mapped
through the two calibrations, every goal through the safety clamps. The deadline loop
(hardware/loop.py) schedules each cycle from the start time.

A leader's forearm_roll and wrist_rotate turn a full circle and read about -pi just past
+pi: each cycle takes their angle nearest the previous cycle's (``unwrap``), so the recorded
action stays continuous instead of jumping by 2 pi; the follower goal then goes the short
way through the clamps' own re-expression (safety.short_way).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from alohakit.hardware.bus_threads import BusThreads
from alohakit.hardware.loop import DeadlineLoop, LoopSummary
from alohakit.hardware.rig import ArmSpec
from alohakit.hardware.safety import TURNING_JOINTS, ClampCounts, GuardedArm, short_way
from alohakit.robot import FPS, leader_to_follower_gripper_joint

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TeleopSample:
    """One cycle: the follower observation before the command and the leader action.

    Attributes:
        qpos, qvel, effort: (14,) follower state (gripper normalized, effort in mA).
        action: (14,) leader joints, gripper as the normalized leader joint angle.
        sent: (14,) joint goals sent to the followers (rad, gripper as a joint angle).
    """

    qpos: np.ndarray
    qvel: np.ndarray
    effort: np.ndarray
    action: np.ndarray
    sent: np.ndarray


def leader_action(spec: ArmSpec, position: np.ndarray) -> np.ndarray:
    """(7,) leader joint angles -> the arm's (7,) action slice (gripper normalized)."""
    action = position.copy()
    action[6] = spec.gripper_joint.normalize(position[6])
    return action


def follower_goal(leader: ArmSpec, follower: ArmSpec, position: np.ndarray) -> np.ndarray:
    """(7,) leader joint angles -> (7,) follower joint goals: arm joints one to one, the
    gripper through the normalized range of both calibrations."""
    goal = position.copy()
    goal[6] = leader_to_follower_gripper_joint(position[6], leader.gripper_joint, follower.gripper_joint)
    return goal


def unwrap(spec: ArmSpec, position: np.ndarray, previous: np.ndarray | None) -> np.ndarray:
    """(7,) leader joint angles with each full-turn joint (safety.TURNING_JOINTS) replaced by
    its equivalent (modulo 2 pi) nearest ``previous`` (the last cycle's unwrapped angles;
    None on the first cycle: the reading as it is)."""
    if previous is None:
        return position
    turning = np.array([j.name in TURNING_JOINTS for j in spec.joints])  # (7,)
    return short_way(position, previous, turning)


class Teleop:
    """Leaders drive followers, side by side (left first, as in the 14-d layout).

    Args:
        leaders: (left, right) leader arms.
        followers: (left, right) follower arms, watchdog armed by the caller.
    """

    def __init__(self, leaders: list[GuardedArm], followers: list[GuardedArm]):
        if len(leaders) != len(followers):
            raise ValueError(f"teleop pairs leaders with followers; got {len(leaders)} and {len(followers)}")
        self.leaders, self.followers = leaders, followers
        self._threads = BusThreads(len(leaders) + len(followers))  # the four buses side by side
        for f in followers:  # report the clamps of this session, not of the ceremony
            f.clamp.counts = ClampCounts()
        self._leads: list[np.ndarray | None] = [None] * len(leaders)  # last unwrapped leader angles

    def step(self) -> TeleopSample:
        """One cycle: read followers and leaders (all buses at once), command followers (both
        at once)."""
        n = len(self.followers)
        reads = self._threads.map(lambda read: read(), [*(f.read for f in self.followers),
                                                         *(g.arm.read_positions for g in self.leaders)])
        leads = [unwrap(g.arm.spec, lead, last) for g, lead, last in zip(self.leaders, reads[n:], self._leads)]
        self._leads = leads
        goals = [follower_goal(g.arm.spec, f.arm.spec, lead) for g, f, lead in zip(self.leaders, self.followers, leads)]
        sent = self._threads.map(lambda fg: fg[0].command(fg[1]), list(zip(self.followers, goals)))
        qpos, qvel, effort = zip(*(f.arm.observe(state) for f, state in zip(self.followers, reads[:n])))
        action = [leader_action(g.arm.spec, lead) for g, lead in zip(self.leaders, leads)]
        return TeleopSample(*(np.concatenate(x) for x in (qpos, qvel, effort, action, sent)))

    def clamp_report(self) -> str:
        return "; ".join(r for r in (f.clamp.report() for f in self.followers) if r)


def run_teleop(teleop: Teleop, cycles: int | None = None,
               on_sample: Callable[[int, TeleopSample], bool | None] | None = None,
               on_second: Callable[[LoopSummary], None] | None = None) -> LoopSummary:
    """Run the teleop loop at robot.FPS on the deadline timer.

    Args:
        teleop: the arms.
        cycles: stop after this many cycles (None: until ``on_sample`` returns True or
            Ctrl-C).
        on_sample: called with (cycle, sample) every cycle; True stops the loop.
        on_second: called about once a second with the statistics of the last second.

    Returns:
        The statistics of the whole run.
    """
    loop = DeadlineLoop(cycles=cycles)
    for n in loop:
        sample = teleop.step()
        if on_sample is not None and on_sample(n, sample):
            loop.stop()
        if on_second is not None and n and n % FPS == 0:
            on_second(loop.stats.summary(last=51))
    return loop.stats.summary()
