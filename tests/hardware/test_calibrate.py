"""alohakit calibrate on emulated arms: offsets that make the zero pose read 0, gripper
ends from the motor, finger positions typed in, written to the rig file."""

import argparse
import math

import numpy as np
import pytest

from alohakit.commands import calibrate
from alohakit.hardware.arm import RAD_PER_TICK, Arm
from alohakit.hardware.dynamixel.bus import DynamixelBus
from alohakit.hardware.emulation.rig import emulated_rig
from alohakit.hardware.rig import load_rig, save_rig

#: The operator's zero pose: roughly tick 2048 (Trossen arms read 0 there), the
#: forearm roll a quarter turn off, the wrist rotate half a turn off (joints that turn all round).
QUARTERS = [0, 0, 0, 1, 0, -2]
ZERO_POSE_TICKS = [2048 + 1024 * q + noise for q, noise in zip(QUARTERS, (30, -25, 40, -10, 20, 35))]
OPEN_TICKS, CLOSED_TICKS = 2700, 1600


def test_calibrate_writes_offsets_and_gripper(tmp_path, monkeypatch):
    with emulated_rig(load_rig(), operator=False) as (rig, emus):
        path = save_rig(rig, tmp_path / "rig.toml")
        emu = emus["leader_left"]

        typo = [True]
        asked = []
        for motor in [1, 2, 4, 6, 7, 8, 9]:
            emu.set_position(motor, 2048)
        with DynamixelBus(rig.arms["leader_left"].port) as bus:  # the arm holds itself up
            for motor in [1, 2, 4, 6, 7, 8, 9]:
                bus.write(motor, "Torque_Enable", 1)

        def operator(prompt=""):
            """Moves the emulated arm as each prompt asks and types the answers."""
            if "take hold" in prompt:
                asked.append(emu.register(1, "Torque_Enable"))  # still on when asked
            elif "zero pose" in prompt:
                for motor, tick in zip([1, 2, 4, 6, 7, 8], ZERO_POSE_TICKS):
                    emu.set_position(motor, tick)
            elif "open the gripper" in prompt:
                emu.set_position(9, OPEN_TICKS)
            elif "close the gripper" in prompt:
                emu.set_position(9, CLOSED_TICKS)
            elif "when closed" in prompt:
                if typo.pop() if typo else False:
                    return "x"  # not a number: asked again
                return "12.5"
            return ""

        monkeypatch.setattr("builtins.input", operator)
        args = argparse.Namespace(rig=str(path), out=str(tmp_path / "calibrated.toml"),
                                  arms=["leader_left"], offsets=True)
        assert calibrate.run(args) == 0
        new = load_rig(tmp_path / "calibrated.toml")
        spec = new.arms["leader_left"]
        for joint, q in zip(spec.joints[:6], QUARTERS):
            assert math.isclose(joint.offset, -q * math.pi / 2)  # whole quarter turns
        assert math.isclose(spec.gripper_joint.open, (OPEN_TICKS - 2048) * RAD_PER_TICK)
        assert math.isclose(spec.gripper_joint.close, (CLOSED_TICKS - 2048) * RAD_PER_TICK)
        assert spec.gripper_position.open == rig.arms["leader_left"].gripper_position.open  # kept
        assert spec.gripper_position.close == pytest.approx(0.0125)
        assert spec.gripper.lower < spec.gripper_joint.close < spec.gesture_closed_below < spec.gripper_joint.open
        assert new.arms["follower_left"] == rig.arms["follower_left"]  # not asked, unchanged
        assert asked == [1]  # torque went off only after the operator held the arm
        assert emu.register(1, "Torque_Enable") == 1  # and came back on
        # With the new offsets the zero pose reads within a few degrees of 0.
        with DynamixelBus(spec.port) as bus:
            np.testing.assert_allclose(Arm(spec, bus).read_positions()[:6], 0.0, atol=45 * RAD_PER_TICK)


def test_calibrate_refuses_to_overwrite_the_shipped_rig():
    with pytest.raises(ValueError, match="needs --out"):
        calibrate.run(argparse.Namespace(rig=None, out=None, arms=None, offsets=False))
