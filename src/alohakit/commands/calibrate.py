"""``alohakit calibrate``: record a rig's joint offsets and gripper constants, write the
rig file.

    alohakit calibrate --rig FILE [--out FILE] [--arms leader_left follower_left ...]

With torque off, the operator puts every arm in its zero pose (all six arm joints at
0 rad: upper arm straight up, forearm level, wrist straight, as in the arm's kinematic
drawing) and presses Enter: each joint's offset becomes the value that makes that pose
read 0. Then for each gripper: open it fully (Enter), close it fully (Enter); the two
joint angles become the gripper's joint calibration (the original aloha's
aloha_scripts/constants.py, MASTER_GRIPPER_JOINT_OPEN and its kin), and the finger
positions at open and close are typed in (measured with calipers; Enter keeps the file's
value). Leaders keep a start-gesture threshold between
the two. The gripper's joint limits are widened to hold both ends.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from alohakit.hardware.arm import Arm, open_arms
from alohakit.hardware.rig import ArmSpec, RigConfig, load_rig, save_rig
from alohakit.robot import GripperCalibration

GRIPPER_LIMIT_MARGIN = 0.1  # rad beyond the calibrated ends
GESTURE_FRACTION = 0.4  # start-gesture threshold: this far from close towards open


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rig", default=None, help="rig file to calibrate (default: the shipped original build)")
    parser.add_argument("--out", default=None,
                        help="where to write the calibrated rig file (default: --rig itself; required "
                             "without --rig, the shipped file is not overwritten)")
    parser.add_argument("--arms", nargs="+", default=None,
                        help="arm names to calibrate (default: all arms of the rig)")
    parser.add_argument("--skip-offsets", action="store_true", help="keep the joint offsets")


def raw_angles(arm: Arm) -> np.ndarray:
    """(7,) joint angles without the offsets (direction applied)."""
    return arm.read_positions() - arm.offset


def with_offsets(spec: ArmSpec, raw: np.ndarray) -> ArmSpec:
    """The arm spec whose six arm joints read 0 at ``raw`` (the gripper keeps its offset)."""
    joints = tuple(replace(j, offset=float(-raw[k])) if k < 6 else j for k, j in enumerate(spec.joints))
    return replace(spec, joints=joints)


def with_gripper(spec: ArmSpec, joint_open: float, joint_close: float,
                 position: GripperCalibration) -> ArmSpec:
    """The arm spec with a new gripper calibration, limits widened to hold both ends,
    and (leaders) the start-gesture threshold between them."""
    cal = GripperCalibration(open=joint_open, close=joint_close)
    g = spec.gripper
    low = min(g.lower, joint_open - GRIPPER_LIMIT_MARGIN, joint_close - GRIPPER_LIMIT_MARGIN)
    high = max(g.upper, joint_open + GRIPPER_LIMIT_MARGIN, joint_close + GRIPPER_LIMIT_MARGIN)
    joints = (*spec.joints[:6], replace(g, lower=low, upper=high))
    gesture = None if spec.role != "leader" else cal.unnormalize(GESTURE_FRACTION)
    return replace(spec, joints=joints, gripper_joint=cal, gripper_position=position,
                   gesture_closed_below=gesture)


def _ask_float(prompt: str, current: float) -> float:
    while True:
        text = input(f"{prompt} [{current * 1e3:.2f} mm]: ").strip()
        if not text:
            return current
        try:
            return float(text) / 1e3
        except ValueError:
            print(f"  type a number of millimetres, e.g. {current * 1e3:.2f}")


def calibrate(rig: RigConfig, arms: list[Arm], offsets: bool = True) -> RigConfig:
    """The interactive session (prompts on stdin); returns the calibrated rig."""
    specs = dict(rig.arms)
    for arm in arms:
        arm.torque(False)
    if offsets:
        input("Put every arm in its zero pose (all arm joints at 0 rad), then press Enter ")
        for arm in arms:
            specs[arm.name] = with_offsets(specs[arm.name], raw_angles(arm))
    for arm in arms:
        spec = specs[arm.name]
        gripper_offset = spec.gripper.offset
        input(f"{arm.name}: open the gripper fully, then press Enter ")
        opened = float(raw_angles(arm)[6] + gripper_offset)
        input(f"{arm.name}: close the gripper fully, then press Enter ")
        closed = float(raw_angles(arm)[6] + gripper_offset)
        if abs(opened - closed) < 0.05:
            raise ValueError(f"{arm.name}: the gripper moved only {abs(opened - closed):.3f} rad between "
                             f"open and closed; move it through its whole range and run calibrate again")
        position = GripperCalibration(
            open=_ask_float(f"{arm.name}: finger position when open", spec.gripper_position.open),
            close=_ask_float(f"{arm.name}: finger position when closed", spec.gripper_position.close),
        )
        specs[arm.name] = with_gripper(spec, opened, closed, position)
        print(f"  {arm.name}: joint open {opened:+.4f} rad, close {closed:+.4f} rad")
    return replace(rig, arms=specs)


def run(args: argparse.Namespace) -> int:
    if args.rig is None and args.out is None:
        raise ValueError("calibrate without --rig needs --out: the shipped rig file is not overwritten")
    rig = load_rig(args.rig)
    out = Path(args.out or args.rig)
    names = args.arms or list(rig.arms)
    unknown = [n for n in names if n not in rig.arms]
    if unknown:
        raise ValueError(f"--arms {unknown} are not in the rig; it has {list(rig.arms)}")
    with open_arms([rig.arms[n] for n in names]) as arms:
        calibrated = calibrate(rig, arms, offsets=not args.skip_offsets)
    save_rig(calibrated, out)
    print(f"wrote {out}")
    return 0
