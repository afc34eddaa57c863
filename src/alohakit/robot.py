"""The bimanual ALOHA robot: joint names, the 14-d state/action layout, start pose, timing,
and the gripper calibration maths shared by the sim and the real robot.

The layout and constants are those of the original code (tonyzhaozh/act ``constants.py``
for the sim, tonyzhaozh/aloha ``aloha_scripts/constants.py`` for the robot). The gripper
constants here are the original ALOHA build's; a real rig reads its own from its rig file
(hardware/rig.py), so these are defaults, not truths.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ARMS = ("left", "right")
ARM_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
#: Per arm: 6 arm joints then the gripper. Left arm first (the original datasets' order).
STATE_NAMES = tuple(f"{arm}_{joint}" for arm in ARMS for joint in (*ARM_JOINTS, "gripper"))
STATE_DIM = len(STATE_NAMES)  # 14
ACTION_DIM = STATE_DIM  # actions use the same layout as qpos
GRIPPER_INDICES = (6, 13)  # index of each arm's gripper in the 14-d vector

FPS = 50  # control rate, Hz
DT = 1.0 / FPS  # 0.02 s

#: Rewards are stages 0..MAX_REWARD, a later stage overriding an earlier one; an episode
#: succeeds when its highest stage reaches MAX_REWARD (the paper's Table 1 protocol). The real
#: env reports 0: success on the robot is the operator's verdict.
MAX_REWARD = 4

#: The real rig's four cameras (the paper, Section 3: two wrist cameras, one top, one front).
REAL_CAMERAS = ("cam_high", "cam_low", "cam_left_wrist", "cam_right_wrist")

#: Start pose of each arm's 6 joints (rad); fingers at +/-0.02239 m in the sim.
START_ARM_POSE = (0.0, -0.96, 1.16, 0.0, -0.3, 0.0)
START_FINGER_POSITION = 0.02239


@dataclass(frozen=True)
class GripperCalibration:
    """Open and close values of one gripper quantity (a finger position in m or a joint
    angle in rad); maps it to and from the normalized range 0 = closed, 1 = open."""

    open: float
    close: float

    def __post_init__(self) -> None:
        if self.open == self.close:
            raise ValueError(f"gripper calibration needs open != close, got both {self.open}")

    def normalize(self, x):
        return (x - self.close) / (self.open - self.close)

    def unnormalize(self, n):
        return n * (self.open - self.close) + self.close

    @property
    def span(self) -> float:
        return self.open - self.close


# Original ALOHA build (tonyzhaozh/aloha aloha_scripts/constants.py, MASTER_/PUPPET_GRIPPER_*).
LEADER_GRIPPER_POSITION = GripperCalibration(open=0.02417, close=0.01244)
LEADER_GRIPPER_JOINT = GripperCalibration(open=0.3083, close=-0.6842)
FOLLOWER_GRIPPER_POSITION = GripperCalibration(open=0.05800, close=0.01844)
FOLLOWER_GRIPPER_JOINT = GripperCalibration(open=1.4910, close=-0.6213)


def leader_to_follower_gripper_joint(
    leader_joint,
    leader: GripperCalibration = LEADER_GRIPPER_JOINT,
    follower: GripperCalibration = FOLLOWER_GRIPPER_JOINT,
):
    """Leader gripper joint angle -> follower gripper joint angle, through the normalized
    range (the paper's teleop mapping: only the gripper is remapped)."""
    return follower.unnormalize(leader.normalize(leader_joint))


def start_qpos(gripper_normalized: float | None = None) -> np.ndarray:
    """The 14-d start state: START_ARM_POSE per arm and the sim's start finger position,
    normalized, as the gripper entry (unless ``gripper_normalized`` is given)."""
    g = (
        FOLLOWER_GRIPPER_POSITION.normalize(START_FINGER_POSITION)
        if gripper_normalized is None
        else gripper_normalized
    )
    return np.array([*START_ARM_POSE, g, *START_ARM_POSE, g], dtype=np.float64)
