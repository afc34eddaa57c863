"""The shipped rigs match the Trossen ALOHA kit, and opening an arm checks the motors'
stored registers against the rig's table (refusing with the table, or --fix writing it)
and narrows the joint limits to the motors' own."""

import pytest

from alohakit.hardware.arm import RAD_PER_TICK, open_arms
from alohakit.hardware.emulation.rig import emulated_rig
from alohakit.hardware.rig import load_rig
from alohakit.hardware.stored_config import StoredConfigError, check_stored

#: LeRobot's AlohaRobotConfig (a real kit): leader and follower models per joint.
KIT = {
    "leader": ["XM430-W350"] * 5 + ["XL430-W250", "XC430-W150"],
    "follower": ["XM540-W270"] * 5 + ["XM430-W350"] * 2,
}


@pytest.mark.parametrize("name", ["aloha_original", "aloha2"])
def test_shipped_rigs_name_the_kit_motors(name):
    rig = load_rig(name)
    for arm in rig.arms.values():
        assert [j.model for j in arm.joints] == KIT[arm.role]


def test_aloha2_ports_and_gripper_constants():
    rig = load_rig("aloha2")
    assert {a.name: a.port for a in rig.arms.values()} == {
        f"{role}_{side}": f"/dev/ttyDXL_{role}_{side}" for role in ("leader", "follower") for side in ("left", "right")}
    leader, follower = rig.arm("leader", "left"), rig.arm("follower", "left")
    assert (leader.gripper_joint.open, leader.gripper_joint.close) == (0.8298, -0.0552)
    assert (follower.gripper_joint.open, follower.gripper_joint.close) == (1.6214, 0.6197)
    assert (follower.gripper_position.open, follower.gripper_position.close) == (0.0579, 0.0440)
    assert leader.gesture_closed_below == 0.0


def test_open_refuses_factory_motors_with_the_table():
    with emulated_rig(load_rig(), operator=False, preset="factory") as (rig, emus):
        with pytest.raises(StoredConfigError) as caught:
            with open_arms([rig.arms["follower_left"]], safety=rig.safety, timeout_ms=100, retries=3):
                pass
        text = str(caught.value)
        assert "found  expected" in text and "--fix" in text
        assert "follower_left   shoulder          2  Drive_Mode               0         1" in text
        assert "Current_Limit" in text and "Return_Delay_Time" in text


def test_open_with_fix_writes_and_clamps_the_limits():
    with emulated_rig(load_rig(), operator=False, preset="factory") as (rig, emus):
        spec = rig.arms["follower_left"]
        said = []
        with open_arms([spec], safety=rig.safety, fix=True, say=said.append, timeout_ms=100, retries=3) as (arm,):
            assert check_stored(arm.bus, spec, rig.safety.gripper_current_limit) == []
            # The waist's +3.14158 rad is tick 4096, which the motor would ignore.
            assert spec.joint("waist").upper > (4095 - 2048) * RAD_PER_TICK
            assert arm.spec.joint("waist").upper == pytest.approx((4095 - 2048) * RAD_PER_TICK)
        assert any("support the arm" in line for line in said)
        assert emus["follower_left"].register(9, "Current_Limit") == rig.safety.gripper_current_limit


def test_open_reads_every_motors_hardware_error_and_refuses_or_reboots():
    from alohakit.hardware.arm import MotorFaultError

    with emulated_rig(load_rig(), operator=False) as (rig, emus):
        emus["follower_left"].trigger_overload(3)  # a shadow: never commanded, still read
        spec = rig.arms["follower_left"]
        with pytest.raises(MotorFaultError, match=r"motor 3 \(shoulder\) overload.*--reboot-faulted"):
            with open_arms([spec], timeout_ms=50):
                pass
        said = []
        with open_arms([spec], timeout_ms=50, reboot_faulted=True, say=said.append):
            assert emus["follower_left"].register(3, "Hardware_Error_Status") == 0
        assert said == [said[0]] and "rebooted motor 3 (shoulder) overload" in said[0]
