"""Teleoperation on four emulated arms: the leader-to-follower mapping with the gripper,
clamps, a dropped reply retried, a silent motor and an overload leading to a logged safe
stop, the watchdog."""

import logging
import time

import numpy as np
import pytest

from alohakit.hardware.session import ceremony
from alohakit.hardware.arm import radians_to_ticks
from alohakit.hardware.safety import SafeStop, stop_safely
from alohakit.hardware.session.teleop import Teleop, run_teleop


MASTERS = [1, 2, 4, 6, 7, 8, 9]


def _start(leaders, followers):
    """The opening without moves: modes, torque, then leaders released."""
    ceremony.setup(leaders, followers, 200)
    for g in leaders:
        g.arm.torque(False)
    for g in followers:
        g.set_watchdog(True)


def _place(emu, arm, angles):
    for motor, tick in zip(MASTERS, radians_to_ticks(np.asarray(angles), arm.direction, arm.offset)):
        emu.set_position(motor, float(tick))


def test_leader_joints_and_gripper_reach_the_follower(guarded_rig):
    with guarded_rig(operator=False, gravity=False) as (rig, emus, leaders, followers):
        _start(leaders, followers)
        lead = np.array([0.05, -0.03, 0.04, 0.02, -0.05, 0.06, -0.38])  # gripper -> +0.026 rad
        for g, name in zip(leaders, ("leader_left", "leader_right")):
            _place(emus[name], g.arm, lead)
        tele = Teleop(leaders, followers)
        sample = tele.step()
        for k, (leader, follower) in enumerate(zip(leaders, followers)):
            lcal, fcal = leader.arm.spec.gripper_joint, follower.arm.spec.gripper_joint
            got = sample.sent[7 * k : 7 * k + 7]
            np.testing.assert_allclose(got[:6], lead[:6], atol=1e-3)  # one to one (within a tick)
            normalized = (lead[6] - lcal.close) / (lcal.open - lcal.close)
            assert sample.action[7 * k + 6] == pytest.approx(normalized, abs=2e-3)
            assert got[6] == pytest.approx(normalized * (fcal.open - fcal.close) + fcal.close, abs=5e-3)
            emu = emus[follower.name]
            leaders[0].arm.bus.ping(1)
            follower.arm.bus.ping(1)  # the sync write has been handled
            assert [emu.register(i, "Goal_Position") for i in MASTERS] == list(
                radians_to_ticks(got, follower.arm.direction, follower.arm.offset))
        # The observation is the follower's state before the command: still at 0 rad.
        np.testing.assert_allclose(sample.qpos[:6], 0.0, atol=2e-3)


def test_a_far_leader_is_followed_by_steps(guarded_rig):
    with guarded_rig(operator=False) as (rig, emus, leaders, followers):
        _start(leaders, followers)
        far = np.array([1.0, 0, 0, 0, 0, 0, 0.0])
        _place(emus["leader_left"], leaders[0].arm, far)
        tele = Teleop(leaders, followers)
        sample = tele.step()
        assert sample.sent[0] == pytest.approx(np.radians(5.0), abs=2e-3)  # 5 degree step clamp
        assert "follower_left: waist 0 at the limit, 1 by step" in tele.clamp_report()


def test_dropped_reply_is_retried_and_the_loop_continues(guarded_rig):
    with guarded_rig(operator=False) as (rig, emus, leaders, followers):
        _start(leaders, followers)
        tele = Teleop(leaders, followers)
        emu = emus["follower_left"]
        before = sum(t.instruction == 0x82 for t in emu.transactions)
        emu.inject("drop_reply", motor_id=4, count=1)
        summary = run_teleop(tele, cycles=30)
        assert summary.cycles == 30
        reads = sum(t.instruction == 0x82 for t in emu.transactions) - before
        assert reads == 31  # one sync read per cycle, plus the retry


def test_a_silent_motor_stops_the_loop_safely(caplog, guarded_rig):
    with guarded_rig(operator=False, timeout_ms=20, retries=1) as (rig, emus, leaders, followers):
        _start(leaders, followers)
        tele = Teleop(leaders, followers)

        def silence(n, sample):
            if n == 10:
                emus["follower_right"].inject("silent", motor_id=4)

        caplog.set_level(logging.INFO)
        with pytest.raises(SafeStop) as e:
            with stop_safely([*leaders, *followers]):
                run_teleop(tele, cycles=40, on_sample=silence)
        message = str(e.value)
        assert "follower_right elbow (motor 4)" in message and "no reply" in message
        # hold writes the last good state (a sync write, no reply): the right arm's other
        # motors obey it; the silent one is stopped by its watchdog
        assert "holding position: follower_left, follower_right" in message
        assert any("safe stop" in r.message for r in caplog.records)
        assert not any(r.levelno >= logging.WARNING and "safe stop" in r.message for r in caplog.records)
        # The left follower holds where it is.
        left = emus["follower_left"]
        followers[0].arm.bus.ping(1)
        present = [left.register(i, "Present_Position") for i in MASTERS]
        goal = [left.register(i, "Goal_Position") for i in MASTERS]
        assert np.max(np.abs(np.subtract(present, goal))) <= 3


def test_an_overload_shutdown_is_detected_and_reported(guarded_rig):
    with guarded_rig(operator=False) as (rig, emus, leaders, followers):
        _start(leaders, followers)
        tele = Teleop(leaders, followers)

        def overload(n, sample):
            if n == 5:
                emus["follower_left"].trigger_overload(9)

        with pytest.raises(SafeStop) as e:
            with stop_safely([*leaders, *followers]):
                run_teleop(tele, cycles=40, on_sample=overload)
        message = str(e.value)
        assert "follower_left gripper (motor 9)" in message and "overload" in message
        assert "reboot" in message
        # The opening's gripper reboot clears it.
        ceremony.reboot_grippers(followers[:1])
        assert emus["follower_left"].register(9, "Hardware_Error_Status") == 0


def test_watchdog_stops_a_quiet_host_and_is_rearmed(guarded_rig):
    with guarded_rig(operator=False) as (rig, emus, leaders, followers):
        _start(leaders, followers)
        g = followers[0]
        emu = emus["follower_left"]
        g.read()
        g.command(np.zeros(7))
        time.sleep(0.25)  # the host goes quiet for longer than the 100 ms watchdog
        assert emu.register(1, "Bus_Watchdog") == -1  # the motors stopped themselves
        goal = np.array([0.05, 0, 0, 0, 0, 0, 0])
        g.read()
        g.command(goal)
        g.arm.bus.ping(1)
        assert g.rearmed == 1
        assert emu.register(1, "Bus_Watchdog") == 5
        assert emu.register(1, "Goal_Position") == radians_to_ticks(0.05, 1, 0.0)


def test_a_leader_crossing_pi_gives_a_continuous_action_and_a_short_follower_move(guarded_rig):
    # forearm_roll (3) and wrist_rotate (5) turn a full circle: just past +pi the leader reads
    # about -pi. The recorded action must not jump by 2 pi, nor the follower turn the long way.
    with guarded_rig(operator=False, gravity=False) as (rig, emus, leaders, followers):
        near = np.array([0, 0, 0, 3.10, 0, 3.10, 0.0])
        _place(emus["leader_left"], leaders[0].arm, near)
        _place(emus["follower_left"], followers[0].arm, near)  # before the opening, which holds it there
        _start(leaders, followers)
        tele = Teleop(leaders, followers)
        first = tele.step()
        assert first.action[3] == pytest.approx(3.10, abs=2e-3)
        past = np.array([0, 0, 0, -3.10, 0, -3.10, 0.0])  # 0.08 rad past +pi, read the other side
        _place(emus["leader_left"], leaders[0].arm, past)
        second = tele.step()
        unwrapped = 2 * np.pi - 3.10
        for j in (3, 5):
            assert second.action[j] == pytest.approx(unwrapped, abs=2e-3)  # continuous, not -3.10
            # the follower goes the short way and stops at its +pi limit, not back round to -3.10
            assert second.sent[j] == pytest.approx(followers[0].clamp.upper[j], abs=1e-6)
        _place(emus["leader_left"], leaders[0].arm, near)  # and back: no jump the other way either
        third = tele.step()
        assert third.action[3] == pytest.approx(3.10, abs=2e-3) and third.action[5] == pytest.approx(3.10, abs=2e-3)
