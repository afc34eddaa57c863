"""Limit and step clamps hold for any command (property-based), against the brute-force
definition of 'inside both ranges'."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from alohakit.hardware.rig import SafetyConfig, load_rig
from alohakit.hardware.safety import TURNING_JOINTS, GoalClamp, clamp_goal, short_way

angles = st.floats(-10.0, 10.0, allow_nan=False)
FOLLOWER = load_rig().arms["follower_left"]


@settings(max_examples=300, deadline=None)
@given(goal=st.lists(angles, min_size=7, max_size=7), present=st.lists(angles, min_size=7, max_size=7))
def test_follower_clamp_holds_for_any_command(goal, present):
    clamp = GoalClamp(FOLLOWER, SafetyConfig(max_step_deg=5.0, gripper_max_step_deg=10.0))
    goal, present = np.array(goal), np.array(present)
    out = clamp(goal, present)
    lower = np.array([j.lower for j in FOLLOWER.joints])
    upper = np.array([j.upper for j in FOLLOWER.joints])
    step = np.radians([5.0] * 6 + [10.0])
    # Inside the limits, always.
    assert np.all(out >= lower) and np.all(out <= upper)
    # Within the step of the present position wherever that is possible at all.
    reachable = (present + step >= lower) & (present - step <= upper)
    assert np.all(np.abs(out - present)[reachable] <= step[reachable] + 1e-12)
    # A goal that already satisfies both is sent unchanged (forearm_roll and wrist_rotate:
    # taken the short way round first); nothing changes silently.
    goal = short_way(goal, present, clamp.turning)
    ok = (goal >= lower) & (goal <= upper) & (np.abs(goal - present) <= step)
    np.testing.assert_array_equal(out[ok], goal[ok])
    assert clamp.counts.total == int((~ok).sum())


@settings(max_examples=200, deadline=None)
@given(g=angles, p=angles, lo=angles, width=st.floats(0.01, 5.0), s=st.floats(0.0, 3.0))
def test_clamp_is_the_nearest_point_of_both_ranges(g, p, lo, width, s):
    hi = lo + width
    out = float(clamp_goal(np.array([g]), np.array([p]), np.array([lo]), np.array([hi]), np.array([s]))[0])
    a, b = max(lo, p - s), min(hi, p + s)
    if a <= b:  # brute force: the point of [a, b] nearest to the goal
        candidates = np.linspace(a, b, 2001)
        nearest = candidates[np.argmin(np.abs(candidates - g))]
        assert math.isclose(out, nearest, abs_tol=(b - a) / 2000 + 1e-9)
    else:  # the limits win
        assert lo <= out <= hi


def test_a_leader_crossing_pi_never_turns_the_follower_the_long_way():
    """The leader's forearm_roll / wrist_rotate reads +pi - e, then -pi + e: the follower's goal
    must not jump by 2 pi, nor step toward it the long way; it stops at its limit by +pi."""
    clamp = GoalClamp(FOLLOWER, SafetyConfig(max_step_deg=5.0))
    present = np.zeros(7)
    k = [FOLLOWER.joints.index(FOLLOWER.joint(n)) for n in TURNING_JOINTS]
    present[k] = 3.10
    goal = present.copy()
    goal[k] = -3.10  # 0.083 rad past pi, the short way
    out = clamp(goal, present)
    upper = np.array([FOLLOWER.joints[i].upper for i in k])
    np.testing.assert_allclose(out[k], upper)  # at the limit next to +pi, not 5 degrees toward -pi
    assert clamp.counts.limit[k].tolist() == [1, 1] and clamp.counts.step[k].tolist() == [0, 0]
    back = clamp(np.where(np.isin(np.arange(7), k), 3.12, 0.0), out)  # the leader comes back
    np.testing.assert_allclose(back[k], 3.12)
    elbow = FOLLOWER.joints.index(FOLLOWER.joint("elbow"))  # a joint that does not turn: no wrap
    far = np.zeros(7)
    far[elbow] = 1.6
    start = np.zeros(7)
    start[elbow] = -1.7
    assert clamp(far, start)[elbow] > -1.7


def test_step_zero_turns_the_step_clamp_off():
    clamp = GoalClamp(FOLLOWER, SafetyConfig(max_step_deg=0.0, gripper_max_step_deg=0.0))
    goal = np.array([1.0, 0.5, 0.5, 1.0, 1.0, 1.0, 1.0])
    np.testing.assert_array_equal(clamp(goal, np.zeros(7)), goal)
    assert clamp.report() == ""
    far = goal.copy()
    far[1] = 3.0
    out = clamp(far, np.zeros(7))
    assert out[1] == FOLLOWER.joint("shoulder").upper
    assert "shoulder 1 at the limit" in clamp.report()


def test_gripper_squeezes_to_its_current_limit(guarded_rig):
    """A follower gripper closed on an object: the goal keeps stepping towards the leader's
    closed gripper (from the last goal, not the blocked position), so the motor's current
    reaches the gripper's Current_Limit, as the original build relies on."""
    from alohakit.hardware.arm import MA_PER_CURRENT_UNIT, radians_to_ticks
    from alohakit.hardware.session import ceremony

    with guarded_rig(operator=False) as (rig, emus, leaders, followers):
        ceremony.setup(leaders, followers, rig.safety.gripper_current_limit)
        g, emu = followers[0], emus["follower_left"]
        spec = g.arm.spec
        blocked = float(radians_to_ticks(0.3, spec.gripper.direction, spec.gripper.offset))  # the object
        target = g.read().position.copy()
        target[6] = spec.gripper_joint.close
        peak = 0.0
        for _ in range(40):
            emu.set_position(9, blocked)  # the object holds the fingers where they are
            g.read()
            g.command(target)
            peak = max(peak, abs(g.read().current[6]))
        limit_ma = rig.safety.gripper_current_limit * MA_PER_CURRENT_UNIT
        assert peak == pytest.approx(limit_ma, rel=0.02)


def test_hold_reuses_the_last_good_state_through_the_clamps_or_writes_nothing(guarded_rig):
    """A safe stop never reads afresh (the read may be what failed, and a reply to an
    abandoned request could become a goal): the last good state, limit-clamped, or nothing."""
    import numpy as np

    from alohakit.hardware.arm import radians_to_ticks

    with guarded_rig(operator=False, gravity=False) as (rig, emus, leaders, followers):
        g = followers[0]
        emu = emus[g.name]
        emu.writes.clear()
        g.hold()  # never read: nothing to hold
        g.arm.bus.ping(1)
        assert not [w for w in emu.writes if w[1] == "Goal_Position"]
        g.read()
        emu.set_position(1, 3000)  # the arm moved since: a fresh read would see it
        g.state = type(g.state)(np.where(np.arange(7) == 6, 9.0, g.state.position), g.state.velocity,
                                g.state.current)  # a gripper value beyond its limit
        g.hold()
        g.arm.bus.ping(1)
        goals = {w[0]: w[2] for w in emu.writes if w[1] == "Goal_Position"}
        assert goals[1] == 2048  # the last good state, not the fresh 3000
        upper = g.arm.spec.gripper.upper
        assert goals[9] == radians_to_ticks(upper, g.arm.direction[6], g.arm.offset[6])  # clamped


def test_a_usb_unplug_is_a_safe_stop(guarded_rig):
    import pytest
    import serial

    from alohakit.hardware.safety import SafeStop, stop_safely

    with guarded_rig(operator=False) as (rig, emus, leaders, followers):
        for g in followers:
            g.read()
        with pytest.raises(SafeStop, match="went away") as info:
            with stop_safely([*leaders, *followers]):
                raise serial.SerialException("device reports readiness to read but returned no data")
        assert "holding position" in str(info.value)
