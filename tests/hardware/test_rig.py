"""Rig files: the shipped original build, validation errors naming file and field, and
the save/load round trip."""

import math

import pytest

from alohakit.hardware.rig import (
    JOINTS, RigError, default_rig_path, load_rig, parse_rig, rig_to_dict, save_rig,
)
from alohakit.robot import (
    FOLLOWER_GRIPPER_JOINT, FOLLOWER_GRIPPER_POSITION, LEADER_GRIPPER_JOINT,
    LEADER_GRIPPER_POSITION, START_ARM_POSE,
)


def test_shipped_rig_is_the_original_build():
    rig = load_rig()
    assert rig.source == default_rig_path()
    assert sorted(rig.arms) == ["follower_left", "follower_right", "leader_left", "leader_right"]
    for role, joint_cal, pos_cal in (("leader", LEADER_GRIPPER_JOINT, LEADER_GRIPPER_POSITION),
                                     ("follower", FOLLOWER_GRIPPER_JOINT, FOLLOWER_GRIPPER_POSITION)):
        for arm in rig.pair(role):
            assert arm.gripper_joint == joint_cal and arm.gripper_position == pos_cal
            assert arm.baudrate == 1_000_000
            # Nine motors for seven joints: shoulder and elbow have shadows 3 and 5.
            assert sorted(arm.motor_models) == list(range(1, 10))
            assert arm.master_ids == (1, 2, 4, 6, 7, 8, 9)
            assert arm.joint("shoulder").ids == (2, 3) and arm.joint("elbow").ids == (4, 5)
            for joint, q in zip(arm.joints, START_ARM_POSE):
                assert joint.lower < q < joint.upper
    assert rig.arm("leader", "left").gesture_closed_below == -0.3
    assert rig.safety.gripper_current_limit == 200 and rig.safety.watchdog_units == 5
    assert set(rig.cameras) == {"cam_high", "cam_low", "cam_left_wrist", "cam_right_wrist"}


def test_save_load_round_trip(tmp_path):
    rig = load_rig()
    arm = rig.arms["follower_left"]
    data = rig_to_dict(rig)
    data["arms"]["follower_left"]["joints"]["elbow"]["offset"] = 0.125
    data["arms"]["follower_left"]["joints"]["elbow"]["direction"] = -1
    changed = parse_rig(data)
    path = save_rig(changed, tmp_path / "mine.toml")
    back = load_rig(path)
    assert back.arms["follower_left"].joint("elbow").offset == 0.125
    assert back.arms["follower_left"].joint("elbow").direction == -1
    assert back.arms["follower_left"].joints[0] == arm.joints[0]
    assert rig_to_dict(back) == rig_to_dict(changed)


def _edit(mutate):
    data = rig_to_dict(load_rig())
    mutate(data)
    return data


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d["arms"]["leader_left"].update(role="boss"), "arms.leader_left.role"),
    (lambda d: d["arms"]["leader_left"].update(side="middle"), "arms.leader_left.side"),
    (lambda d: d["arms"]["leader_left"].update(baudrate=12345), "arms.leader_left.baudrate"),
    (lambda d: d["arms"]["leader_left"].pop("port"), "arms.leader_left.port"),
    (lambda d: d["arms"]["leader_left"]["joints"]["waist"].update(direction=0), "joints.waist.direction"),
    (lambda d: d["arms"]["leader_left"]["joints"]["waist"].update(model="AX-12"), "joints.waist.model"),
    (lambda d: d["arms"]["leader_left"]["joints"]["waist"].update(min=2.0, max=1.0), "joints.waist.min"),
    (lambda d: d["arms"]["leader_left"]["joints"]["waist"].update(ids=[]), "joints.waist.ids"),
    (lambda d: d["arms"]["leader_left"]["joints"]["elbow"].update(ids=[2]), "joints.ids"),
    (lambda d: d["arms"]["leader_left"]["joints"].pop("gripper"), "joints.gripper"),
    (lambda d: d["arms"]["leader_left"]["joints"]["waist"].update(colour="red"), "joints.waist.colour"),
    (lambda d: d["arms"]["leader_left"]["gripper"].update(joint_open=-0.6842), "gripper.joint_open"),
    (lambda d: d["arms"]["leader_left"]["gripper"].update(joint_open=3.0), "gripper.joint_open"),
    (lambda d: d["arms"]["leader_left"]["gripper"].pop("gesture_closed_below"), "gesture_closed_below"),
    (lambda d: d["arms"]["leader_left"]["gripper"].update(gesture_closed_below=0.9), "gesture_closed_below"),
    (lambda d: d["arms"]["follower_left"].update(side="right"), "second follower on the right"),
    (lambda d: d["arms"]["follower_left"]["joints"]["gripper"].update(model="XL430-W250"), "gripper.model"),
    (lambda d: d["safety"].update(watchdog_ms=30), "safety.watchdog_ms"),
    (lambda d: d["safety"].update(gripper_current_limit=0), "safety.gripper_current_limit"),
    (lambda d: d["safety"].update(max_step_deg="five"), "safety.max_step_deg"),
    (lambda d: d["cameras"].update(cam_high=""), "cameras.cam_high"),
])
def test_bad_fields_are_named(mutate, field):
    with pytest.raises(RigError, match="my.toml") as e:
        parse_rig(_edit(mutate), "my.toml")
    assert field in str(e.value)


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(RigError, match="does not exist"):
        load_rig(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [")
    with pytest.raises(RigError, match="bad.toml.*not valid TOML"):
        load_rig(bad)


def test_missing_arm_is_reported():
    data = _edit(lambda d: d["arms"].pop("leader_right"))
    rig = parse_rig(data, "two.toml")
    with pytest.raises(RigError, match="no leader arm on the right side"):
        rig.pair("leader")
    assert rig.arm("follower", "right").joint("gripper").name == JOINTS[-1]
    assert math.isclose(rig.arm("follower", "right").gripper_joint.open, 1.4910)
