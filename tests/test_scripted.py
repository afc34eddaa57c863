"""Scripted demonstrations: quaternion maths, waypoint interpolation, the mocap rollout and
its joint-space replay (the paper's scripted demonstrations, Section 5; the pipeline of
tonyzhaozh/act ``record_sim_episodes.py``)."""

from __future__ import annotations

import numpy as np
import pytest

from alohakit.robot import FPS, MAX_REWARD, start_qpos
from alohakit.scripted import ScriptedPolicy, scripted_episode
from alohakit.sim import TASK_NAMES, SimSpec, task_info
from alohakit.sim.waypoints import Waypoint, interpolate, quat_from_axis_angle, quat_mul, slerp


def _angle(q0, q1):
    return 2 * np.arccos(min(1.0, abs(float(np.dot(q0, q1)))))


def _rotate(q, v):
    """v rotated by q, through the rotation matrix (independent of quat_mul)."""
    w, x, y, z = q
    r = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    return r @ v


def test_quat_mul_composes_rotations():
    a, b = quat_from_axis_angle([0, 0, 1], 90), quat_from_axis_angle([0, 1, 0], -60)
    v = np.array([0.3, -0.2, 0.9])
    np.testing.assert_allclose(_rotate(quat_mul(a, b), v), _rotate(a, _rotate(b, v)), atol=1e-12)


def test_slerp_constant_angular_speed_on_the_unit_sphere():
    q0, q1 = quat_from_axis_angle([1, 0, 0], 0), quat_from_axis_angle([1, 1, 0], 150)
    total = _angle(q0, q1)
    for frac in np.linspace(0, 1, 11):
        q = slerp(q0, q1, frac)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
        assert _angle(q0, q) == pytest.approx(frac * total, abs=1e-9)
    # -q1 is the same rotation: slerp takes the short way and ends at the same rotation.
    assert _angle(slerp(q0, -q1, 1.0), q1) == pytest.approx(0.0, abs=1e-6)


def test_interpolate_waypoints():
    w = [
        Waypoint(0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 0.0),
        Waypoint(10, (1.0, 2.0, 0.0), tuple(quat_from_axis_angle([0, 0, 1], 90)), 1.0),
    ]
    np.testing.assert_allclose(interpolate(w, 0), [0, 0, 0, 1, 0, 0, 0, 0])
    mid = interpolate(w, 5)
    np.testing.assert_allclose(mid[:3], [0.5, 1.0, 0.0])
    np.testing.assert_allclose(mid[3:7], quat_from_axis_angle([0, 0, 1], 45), atol=1e-12)
    assert mid[7] == pytest.approx(0.5)
    np.testing.assert_allclose(interpolate(w, 25), interpolate(w, 10))  # held after the end


def test_policy_starts_at_the_start_pose_and_reaches_the_object():
    start = np.array([[-0.2, 0.5, 0.3, 1, 0, 0, 0], [0.2, 0.5, 0.3, 1, 0, 0, 0]], dtype=float)
    cube = np.array([0.1, 0.45, 0.05, 1, 0, 0, 0])
    policy = ScriptedPolicy("transfer_cube", cube, start)
    a0 = policy.action(0)
    np.testing.assert_allclose(a0[:7], start[0])
    np.testing.assert_allclose(a0[8:15], start[1])
    np.testing.assert_allclose(policy.action(130)[8:11], cube[:3] + [0, 0, -0.015])  # right down
    with pytest.raises(ValueError, match="unknown sim task 'stack'"):
        ScriptedPolicy("stack", cube, start)


@pytest.mark.parametrize("task", TASK_NAMES)
@pytest.mark.parametrize("seed", [0, 1])
def test_scripted_replay_succeeds(task, seed):
    episode, result = scripted_episode(SimSpec(task, cameras=()), seed)
    assert result["success"] and result["max_reward"] == MAX_REWARD, result
    if task == "transfer_cube":
        # Still held in the air by the left gripper at the end, not dropped after a touch.
        assert result["final_reward"] == MAX_REWARD, result
    else:
        # The peg ends inside the socket, in up to the pin (pin +-0.04 m, peg 0.12 m long).
        peg, socket = episode.env_state[-1, :3], episode.env_state[-1, 7:10]
        assert abs(peg[0] - socket[0]) < 0.105 and np.all(np.abs((peg - socket)[1:]) < 0.008)
    assert set(result) >= {"success", "max_reward", "mocap_success", "mocap_max_reward"}
    assert len(episode) == task_info(task).episode_len and episode.images == {}
    expected = {"task": task, "seed": seed, "max_reward": MAX_REWARD, "success": True, "fps": FPS}
    assert episode.attrs == expected
    assert episode.sim


def test_episode_alignment_and_images():
    spec = SimSpec("transfer_cube", cameras=("top", "angle"), height=24, width=32, episode_len=30)
    episode, result = scripted_episode(spec, 3)
    assert len(episode) == 30
    assert episode.images["top"].shape == (30, 24, 32, 3)
    assert set(episode.cameras) == {"top", "angle"}
    # obs[0] is the reset observation: the start pose and the cube where seed 3 put it.
    np.testing.assert_allclose(episode.qpos[0], start_qpos(), atol=1e-12)
    short, _ = scripted_episode(SimSpec("transfer_cube", cameras=(), episode_len=1), 3)
    np.testing.assert_array_equal(episode.env_state[0], short.env_state[0])
    # Grippers of the actions are the scripted commands: closed at t=0, opening after.
    assert episode.action[0, 6] == 0.0 and 0.0 < episode.action[29, 13] < 1.0


def test_scripted_episode_is_deterministic():
    spec = SimSpec("insertion", cameras=(), episode_len=80)
    a, ra = scripted_episode(spec, 5)
    b, rb = scripted_episode(spec, 5)
    for name in ("qpos", "qvel", "action", "env_state"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert ra == rb
    c, _ = scripted_episode(spec, 6)
    assert not np.array_equal(a.env_state[0], c.env_state[0])
