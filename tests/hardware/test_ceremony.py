"""The opening and closing ceremonies' exact register writes (opening_ceremony in the original aloha's record_episodes.py), on
four emulated arms on pseudo-terminals."""

import numpy as np
import pytest

from alohakit.hardware.session import ceremony
from alohakit.hardware.arm import radians_to_ticks
from alohakit.robot import START_ARM_POSE


MASTERS = [1, 2, 4, 6, 7, 8, 9]
ARM = [1, 2, 4, 6, 7, 8]


def _writes(emu, register=None, skip_goals=True):
    """The emulator's write log; a write repeated at once is a bus retry (a reply that
    came too late on the loaded test machine) and counted once."""
    out = []
    for w in emu.writes:
        if (register is None or w[1] == register) and not (skip_goals and w[1] == "Goal_Position"):
            if not out or out[-1] != w or w[1] == "Goal_Position":
                out.append(w)
    return out


def _ticks(arm, angles):
    return list(radians_to_ticks(np.asarray(angles), arm.direction, arm.offset))


def test_opening_register_writes_exactly(guarded_rig):
    with guarded_rig(gravity=False) as (rig, emus, leaders, followers):  # followers stay at 2048
        how = ceremony.opening(leaders, followers, current_limit=200, timeout_s=5)
        assert how == "gesture"  # the emulated operator closed both leader grippers
        for name in ("follower_left", "follower_right"):
            emu = emus[name]
            reboots = [t.motor_id for t in emu.transactions if t.instruction == 0x08]
            assert reboots == [9]  # only the gripper, before anything was written
            assert emu.transactions[[t.instruction for t in emu.transactions].index(0x08)].received_s \
                < min(t.received_s for t in emu.transactions if t.instruction == 0x03)
            # A configured kit: modes and current limit already right, so nothing but the
            # cleared watchdog (one sync write) and torque on (off since power-on).
            expected = (
                [(i, "Bus_Watchdog", 0) for i in MASTERS]
                + [(i, "Torque_Enable", 1) for i in MASTERS]
            )
            assert _writes(emu) == expected
            assert emu.register(9, "Current_Limit") == 200
        for name in ("leader_left", "leader_right"):
            expected = (
                [(i, "Torque_Enable", 1) for i in MASTERS]
                + [(9, "Torque_Enable", 0)]  # grippers released first: the start gesture
                + [(i, "Torque_Enable", 0) for i in ARM]  # then the arms
            )
            assert _writes(emus[name]) == expected
        for g in [*leaders, *followers]:
            emu = emus[g.name]
            goals = _writes(emu, "Goal_Position", skip_goals=False)
            if g.follower:  # the hold before torque on: the present position, no jump
                assert goals[:7] == [(i, "Goal_Position", 2048) for i in MASTERS]
            # Torque on comes after the hold, then the interpolated path (~100 steps).
            assert 90 <= len(goals) // 7 <= 110
            cal = g.arm.spec.gripper_joint
            gripper = (cal.open + cal.close) / 2 if g.arm.spec.role == "leader" else cal.close
            final = [emu.register(i, "Goal_Position") for i in MASTERS]
            assert final == _ticks(g.arm, [*START_ARM_POSE, gripper])
            # Every goal on the way stayed inside the joint limits.
            lo = _ticks(g.arm, [j.lower for j in g.arm.spec.joints])
            hi = _ticks(g.arm, [j.upper for j in g.arm.spec.joints])
            for motor, _, value in goals:
                k = MASTERS.index(motor)
                assert lo[k] <= value <= hi[k]


def test_opening_never_drops_a_follower(guarded_rig):
    """Followers already holding keep their torque through the opening: a joint's torque
    goes off only to write a mode that differs, one joint at a time."""
    with guarded_rig(operator=False) as (rig, emus, leaders, followers):
        for g in followers:
            g.hold(fresh=True)
            g.arm.torque(True)
        before = [g.read().position.copy() for g in followers]
        emus["follower_right"].writes.clear()
        left = emus["follower_left"]
        followers[0].arm.torque(False, ("gripper",))
        followers[0].arm.bus.write(9, "Operating_Mode", 3)  # as a `motors set` would leave it
        followers[0].arm.torque(True, ("gripper",))
        left.writes.clear()
        ceremony.setup(leaders, followers, 200)
        assert [w for w in left.writes if w[1] in ("Torque_Enable", "Operating_Mode")] == [
            (9, "Torque_Enable", 0), (9, "Operating_Mode", 5), (9, "Torque_Enable", 1)]
        assert not [w for w in emus["follower_right"].writes if w[1] == "Torque_Enable"]
        for g, b in zip(followers, before):
            np.testing.assert_allclose(g.read().position[:6], b[:6], atol=0.01)  # nothing fell
        # Between episodes only the grippers reboot (and get their torque back).
        left.writes.clear()
        ceremony.opening([], followers, 200, configure_motors=False)
        assert not [w for w in left.writes if w[1] in ("Operating_Mode", "Current_Limit")]
        assert [w for w in left.writes if w[1] == "Torque_Enable"] == [(9, "Torque_Enable", 1)]


def test_key_start_and_timeout(guarded_rig):
    with guarded_rig(operator=False) as (rig, emus, leaders, followers):
        ceremony.setup(leaders, followers, 200)
        assert ceremony.wait_for_start(leaders, start_requested=lambda: True) == "key"
        with pytest.raises(TimeoutError, match="did not close both leader grippers"):
            ceremony.wait_for_start(leaders, timeout_s=0.1)
        # One gripper closed is not the gesture; both is.
        for g in leaders:
            g.arm.torque(False, ("gripper",))  # released, as in the opening
        spec = leaders[0].arm.spec
        closed = float(radians_to_ticks(spec.gripper_joint.close, 1, 0.0))
        emus["leader_left"].set_position(9, closed)
        with pytest.raises(TimeoutError):
            ceremony.wait_for_start(leaders, timeout_s=0.1)
        emus["leader_right"].set_position(9, closed)
        assert ceremony.wait_for_start(leaders, timeout_s=0.5) == "gesture"


def test_closing_register_writes(guarded_rig):
    with guarded_rig(operator=False) as (rig, emus, leaders, followers):
        ceremony.setup(leaders, followers, 200)
        for emu in emus.values():
            emu.writes.clear()
        ceremony.closing(leaders, followers)
        for g in leaders:
            assert _writes(emus[g.name]) == [(i, "Torque_Enable", 1) for i in MASTERS]
        for g in followers:
            emu = emus[g.name]
            emu.drain()  # the watchdog's sync write gets no reply: let the emulator read it
            assert _writes(emu) == [(i, "Bus_Watchdog", 0) for i in MASTERS]
            goals = _writes(emu, "Goal_Position", skip_goals=False)
            grippers = [v for m, _, v in goals if m == 9]
            cal = g.arm.spec.gripper_joint
            assert _ticks(g.arm, [0] * 6 + [cal.open])[6] in grippers  # opened on the way
        from alohakit.hardware.session.ceremony import REST_ARM_POSE

        for g in [*leaders, *followers]:
            final = [emus[g.name].register(i, "Goal_Position") for i in ARM]
            assert final == _ticks(g.arm, [*REST_ARM_POSE, 0.0])[:6]
