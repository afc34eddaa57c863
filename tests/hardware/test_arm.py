"""Arm layer: ticks <-> radians with direction and offset, one sync read per state, one
sync write per goal, model checks, all against the emulator on a pseudo-terminal."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from alohakit.hardware.arm import (
    MA_PER_CURRENT_UNIT, RAD_PER_TICK, Arm, open_arms, radians_to_ticks, ticks_to_radians,
)
from alohakit.hardware.dynamixel.bus import DynamixelBus
from alohakit.hardware.emulation.rig import emulator_for
from alohakit.hardware.rig import load_rig


@given(ticks=st.integers(0, 4095), direction=st.sampled_from([1, -1]), offset=st.floats(-1, 1))
def test_ticks_round_trip(ticks, direction, offset):
    angle = ticks_to_radians(ticks, direction, offset)
    assert radians_to_ticks(angle, direction, offset) == ticks
    assert math.isclose(angle, direction * (ticks - 2048) * 2 * math.pi / 4096 + offset, abs_tol=1e-12)


def test_known_values():
    assert ticks_to_radians(2048, 1, 0.0) == 0.0
    assert math.isclose(ticks_to_radians(3072, 1, 0.0), math.pi / 2)
    assert math.isclose(ticks_to_radians(3072, -1, 0.1), -math.pi / 2 + 0.1)
    assert radians_to_ticks(-math.pi / 2, 1, 0.0) == 1024


def _spec_with(direction, offset):
    from dataclasses import replace

    spec = load_rig().arms["follower_left"]
    joints = tuple(replace(j, direction=direction, offset=offset) if j.name == "elbow" else j for j in spec.joints)
    return replace(spec, joints=joints)


def test_state_and_goals_on_the_emulator():
    spec = _spec_with(-1, 0.25)
    with emulator_for(spec) as emu, DynamixelBus(emu.port) as bus:
        arm = Arm(spec.__class__(**{**spec.__dict__, "port": emu.port}), bus)
        arm.check_motors()
        emu.set_position(4, 2048 + 512)
        emu.set_position(9, 2048 - 100)
        before = len(emu.transactions)
        state = arm.read_state()
        assert len(emu.transactions) == before + 1  # one sync read for the whole arm
        assert math.isclose(state.position[2], -512 * RAD_PER_TICK + 0.25)
        assert math.isclose(state.position[6], -100 * RAD_PER_TICK)
        assert state.position[0] == 0.0
        qpos, _, _ = arm.observe(state)
        cal = spec.gripper_joint
        assert math.isclose(qpos[6], (state.position[6] - cal.close) / (cal.open - cal.close))
        goal = np.array([0.1, -0.5, 0.3, 0.0, 0.2, -0.1, 0.5])
        arm.torque(True)
        def sync_writes():
            return sum(t.instruction == 0x83 for t in emu.transactions)

        before = sync_writes()
        arm.write_goals(goal)
        bus.ping(1)  # answered after the sync write (which has no reply) was handled
        assert sync_writes() == before + 1  # one sync write for the whole arm
        ticks = [emu.register(i, "Goal_Position") for i in spec.master_ids]
        np.testing.assert_array_equal(ticks, radians_to_ticks(goal, arm.direction, arm.offset))
        # The shadow follows its master's goal through Secondary_ID.
        assert emu.register(5, "Goal_Position") == emu.register(4, "Goal_Position")
        # Present_Current in mA with the joint's sign.
        state = arm.read_state()
        raw = bus.read(4, "Present_Current")
        assert raw != 0  # the elbow is moving towards its goal
        # Direction -1 flips the sign; units of 2.69 mA (the magnitude decays between reads).
        assert np.sign(state.current[2]) == -np.sign(raw)
        units = state.current[2] / MA_PER_CURRENT_UNIT
        assert units == pytest.approx(round(units), abs=1e-9)


def test_wrong_model_and_missing_motor_are_named():
    spec = load_rig().arms["follower_left"]
    models = dict(spec.motor_models)
    models[7] = "XM430-W350"  # the rig says XM540-W270: the same control table, a warning
    models[6] = "XL430-W250"  # another table: refused
    from alohakit.hardware.emulation.chain import MotorChainEmulator

    with MotorChainEmulator(models) as emu, DynamixelBus(emu.port) as bus:
        with pytest.raises(ValueError, match=r"motor 6 \(forearm_roll\) is a XL430-W250, the rig file says "
                                             r"XM540-W270; under \[arms.follower_left.joints\] change the line"):
            Arm(spec, bus).check_motors()
    models[6] = "XM540-W270"
    with MotorChainEmulator(models) as emu, DynamixelBus(emu.port) as bus:
        (warning,) = Arm(spec, bus).check_motors()
        assert "motor 7 (wrist_angle) is a XM430-W350, the rig file says XM540-W270" in warning
        assert "'wrist_angle = { ids = [7], model = \"XM540-W270\", ... }' to model = \"XM430-W350\"" in warning
    models.pop(8)
    with MotorChainEmulator(models) as emu:
        from dataclasses import replace

        with pytest.raises(ConnectionError, match=r"motors \[8\] do not answer"):
            with open_arms([replace(spec, port=emu.port)]):
                pass
