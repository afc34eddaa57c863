"""``alohakit calibrate``: record a rig's gripper constants (and, asked for, its joint
offsets) and write the rig file.

    alohakit calibrate --rig FILE [--out FILE] [--arms leader_left follower_left ...] [--offsets]

One arm at a time: the operator takes hold of the arm and presses Enter; only then does
its torque go off (a follower falls without it). For each gripper: open it fully (Enter),
close it fully (Enter); the two joint angles become the gripper's joint calibration (the
original aloha's aloha_scripts/constants.py, MASTER_GRIPPER_JOINT_OPEN and its kin), and the
finger positions at open and close are typed in (measured with calipers; Enter keeps the
file's value). Leaders keep a start-gesture threshold between the two; the gripper's joint
limits are widened to hold both ends. With ``--offsets`` the operator first puts the arm in
its zero pose (all six arm joints at 0 rad: upper arm straight up, forearm level, wrist
straight, as in the arm's kinematic drawing): a Trossen arm already reads 0 there at tick
2048 (Interbotix's xs_sdk adds no offset), so an offset only corrects a horn mounted a
whole quarter turn off and is rounded to quarter turns. Torque comes back on (holding where
the arm is) before the next arm.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

import math

from alohakit.hardware.arm import Arm, open_arms
from alohakit.hardware.rig import ArmSpec, RigConfig, load_rig, save_rig
from alohakit.robot import GripperCalibration

GRIPPER_LIMIT_MARGIN = 0.1  # rad beyond the calibrated ends
GESTURE_FRACTION = 0.4  # start-gesture threshold: this far from close towards open
QUARTER_TURN = math.pi / 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rig", default=None, help="rig file to calibrate (default: the shipped original build)")
    parser.add_argument("--out", default=None,
                        help="where to write the calibrated rig file (default: --rig itself; required "
                             "without --rig, the shipped file is not overwritten)")
    parser.add_argument("--arms", nargs="+", default=None,
                        help="arm names to calibrate (default: all arms of the rig)")
    parser.add_argument("--offsets", action="store_true",
                        help="also record the joint offsets from a zero pose (rounded to quarter turns; "
                             "default: grippers only)")


def raw_angles(arm: Arm) -> np.ndarray:
    """(7,) joint angles without the offsets (direction applied)."""
    return arm.read_positions() - arm.offset


def with_offsets(spec: ArmSpec, raw: np.ndarray) -> ArmSpec:
    """The arm spec whose six arm joints read 0 at ``raw``, each offset rounded to a whole
    quarter turn (the gripper keeps its offset)."""
    joints = tuple(replace(j, offset=float(round(-raw[k] / QUARTER_TURN) * QUARTER_TURN)) if k < 6 else j
                   for k, j in enumerate(spec.joints))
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


def calibrate(rig: RigConfig, arms: list[Arm], offsets: bool = False) -> RigConfig:
    """The interactive session (prompts on stdin), one arm at a time; returns the
    calibrated rig."""
    specs = dict(rig.arms)
    for arm in arms:
        input(f"{arm.name}: take hold of the arm; its torque goes off when you press Enter ")
        arm.torque(False)
        if offsets:
            input(f"{arm.name}: put it in its zero pose (all arm joints at 0 rad), then press Enter ")
            specs[arm.name] = with_offsets(specs[arm.name], raw_angles(arm))
        specs[arm.name] = _gripper(arm, specs[arm.name])
        input(f"{arm.name}: hold it where it should stay; its torque comes back on when you press Enter ")
        arm.write_goals(arm.read_positions())
        arm.torque(True)
    return replace(rig, arms=specs)


def _gripper(arm: Arm, spec: ArmSpec) -> ArmSpec:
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
    print(f"  {arm.name}: joint open {opened:+.4f} rad, close {closed:+.4f} rad")
    return with_gripper(spec, opened, closed, position)


def run(args: argparse.Namespace) -> int:
    if args.rig is None and args.out is None:
        raise ValueError("calibrate without --rig needs --out: the shipped rig file is not overwritten")
    rig = load_rig(args.rig)
    out = Path(args.out or args.rig)
    names = args.arms or list(rig.arms)
    unknown = [n for n in names if n not in rig.arms]
    if unknown:
        raise ValueError(f"--arms {unknown} are not in the rig; it has {list(rig.arms)}")
    with open_arms([rig.arms[n] for n in names], safety=rig.safety) as arms:
        calibrated = calibrate(rig, arms, offsets=args.offsets)
    save_rig(calibrated, out)
    print(f"wrote {out}")
    return 0
