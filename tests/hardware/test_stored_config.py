"""The stored-register table (hardware/stored_config.py): Interbotix's values per joint,
checked on emulated arms holding the ALOHA table or the factory defaults, fixed one joint
at a time, and the rig's limits narrowed to the motors' own."""

import math

import pytest

from alohakit.hardware.arm import RAD_PER_TICK
from alohakit.hardware.dynamixel.bus import DynamixelBus
from alohakit.hardware.emulation.rig import emulated_rig
from alohakit.hardware.rig import load_rig
from alohakit.hardware import stored_config as sc


def test_expected_table_is_interbotix():
    rig = load_rig()
    follower = sc.expected_registers(rig.arms["follower_left"], 200)
    leader = sc.expected_registers(rig.arms["leader_left"], 200)
    assert len(follower) == len(leader) == 9  # shadows included
    # vx300s.yaml: the masters of shoulder, elbow and wrist_angle reversed, the shadows not.
    assert [follower[i]["Drive_Mode"] for i in range(1, 10)] == [0, 1, 0, 1, 0, 0, 1, 0, 0]
    # wx250s.yaml: the other way round for shoulder and elbow.
    assert [leader[i]["Drive_Mode"] for i in range(1, 10)] == [0, 0, 1, 0, 1, 0, 1, 0, 0]
    assert [follower[i]["Secondary_ID"] for i in range(1, 10)] == [255, 255, 2, 255, 4, 255, 255, 255, 255]
    assert (follower[2]["Min_Position"], follower[2]["Max_Position"]) == (841, 2867)
    assert (leader[7]["Min_Position"], leader[7]["Max_Position"]) == (910, 3447)
    assert all(r["Baud_Rate"] == 3 and r["Return_Delay_Time"] == 0 and r["Velocity_Limit"] == 131
               for r in [*follower.values(), *leader.values()])
    assert follower[9]["Current_Limit"] == 200 and follower[9]["Operating_Mode"] == 5
    assert all("Current_Limit" not in follower[i] for i in range(1, 9))
    assert all(r["Operating_Mode"] == 3 for r in leader.values())


def test_check_and_fix_one_joint_at_a_time():
    with emulated_rig(load_rig(), operator=False, preset="factory") as (rig, emus):
        spec = rig.arms["follower_left"]
        emu = emus["follower_left"]
        with DynamixelBus(spec.port, timeout_ms=100, retries=3) as bus:
            for motor in spec.master_ids:
                bus.write(motor, "Torque_Enable", 1)
            diffs = sc.check_stored(bus, spec, 200)
            found = {(d.motor_id, d.register): (d.found, d.expected) for d in diffs}
            assert found[(1, "Return_Delay_Time")] == (250, 0)
            assert found[(2, "Drive_Mode")] == (0, 1)
            assert found[(9, "Current_Limit")] == (1193, 200)
            assert found[(9, "Operating_Mode")] == (3, 5)
            assert "Velocity_Limit" in str(sc.StoredConfigError(diffs, "use --fix"))
            emu.writes.clear()
            assert sc.fix_stored(bus, spec, diffs, 200, say=lambda line: None) == []
            assert sc.check_stored(bus, spec, 200) == []
        # Never more than one joint without torque: each torque off is followed by that
        # joint's writes and its torque on before the next joint's torque off.
        torque = [w for w in emu.writes if w[1] == "Torque_Enable"]
        assert torque == [(m, "Torque_Enable", v) for m in spec.master_ids for v in (0, 1)]
        assert all(emu.register(m, "Torque_Enable") == 1 for m in spec.master_ids)


def test_aloha_preset_has_no_differences():
    with emulated_rig(load_rig(), operator=False) as (rig, emus):
        for spec in rig.arms.values():
            with DynamixelBus(spec.port, timeout_ms=100, retries=3) as bus:
                assert sc.check_stored(bus, spec, rig.safety.gripper_current_limit) == []


def test_rig_limits_clamped_to_motor_limits():
    spec = load_rig().arms["follower_left"]
    stored = sc.expected_registers(spec)
    clamped = sc.clamp_to_motor_limits(spec, stored)
    waist = clamped.joint("waist")
    assert spec.joint("waist").upper == 3.14158  # tick 4096: a goal the motor would ignore
    assert waist.upper == pytest.approx((4095 - 2048) * RAD_PER_TICK)
    assert sc.limit_ticks(clamped)["waist"] == (0, 4095)
    low, high = sc.limit_ticks(clamped)["wrist_angle"]
    assert 830 <= low and high <= 3504
    assert clamped.joint("shoulder").lower >= (841 - 2048) * RAD_PER_TICK - 1e-12
    assert clamped.joint("elbow").upper < spec.joint("elbow").upper  # 1.6057 rad is tick 3094.8
    assert math.isclose(clamped.joint("forearm_roll").lower, spec.joint("forearm_roll").lower)  # inside
