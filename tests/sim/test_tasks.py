"""Reward stages (from contact sets and from constructed physical states) and object
randomization of the sim tasks (the stages and ranges of tonyzhaozh/act ``sim_env.py`` and
``utils.py``)."""

from __future__ import annotations

import itertools

import mujoco
import numpy as np
import pytest

from alohakit.sim import TASK_NAMES, SimSpec, make_env, task_info
from alohakit.sim.tasks import CUBE_RANGE, PEG_RANGE, SOCKET_RANGE


@pytest.fixture(scope="module", params=TASK_NAMES)
def env(request):
    env = make_env(SimSpec(request.param, cameras=()))
    yield env
    env.close()


def _geom(env, name):
    return env.model.geom(name).id


def _pair(a, b):
    return (min(a, b), max(a, b))


def _stage_at(env, pose):
    """Reward of the start pose of the arms with the objects at ``pose`` (no stepping)."""
    env.reset(seed=0, options={"object_pose": pose})
    mujoco.mj_forward(env.model, env.data)
    return env._task.reward(env.data)


def _between_fingers(env, arm):
    """Point midway between the two finger geoms of ``arm`` at the start pose (an object
    there touches both fingers, as in a grasp)."""
    env.reset(seed=0)
    xpos = env.data.geom_xpos
    fingers = [_geom(env, f"vx300s_{arm}/10_{side}_gripper_finger") for side in ("left", "right")]
    return (xpos[fingers[0]] + xpos[fingers[1]]) / 2


def test_transfer_cube_stage_truth_table():
    env = make_env(SimSpec("transfer_cube", cameras=()))
    cube, table = _geom(env, "red_box"), _geom(env, "table")
    left = _geom(env, "vx300s_left/10_left_gripper_finger")
    right = _geom(env, "vx300s_right/10_right_gripper_finger")
    for touch_right, touch_left, on_table in itertools.product([False, True], repeat=3):
        pairs = set()
        if touch_right:
            pairs.add(_pair(cube, right))
        if touch_left:
            pairs.add(_pair(left, cube))
        if on_table:
            pairs.add(_pair(table, cube))
        expected = 0
        if touch_right:
            expected = 2 if not on_table else 1
        if touch_left:
            expected = 4 if not on_table else 3
        assert env._task.stage(pairs) == expected, (touch_right, touch_left, on_table)
    env.close()


def test_insertion_stage_truth_table():
    env = make_env(SimSpec("insertion", cameras=()))
    g = {n: _geom(env, n) for n in ("red_peg", "pin", "socket-2", "table")}
    left = _geom(env, "vx300s_left/10_left_gripper_finger")
    right = _geom(env, "vx300s_right/10_right_gripper_finger")
    combos = itertools.product([False, True], repeat=6)
    for tl, tr, peg_table, socket_table, peg_socket, pin in combos:
        pairs = set()
        for cond, a, b in [
            (tl, left, g["socket-2"]),
            (tr, g["red_peg"], right),
            (peg_table, g["red_peg"], g["table"]),
            (socket_table, g["socket-2"], g["table"]), (peg_socket, g["red_peg"], g["socket-2"]),
            (pin, g["red_peg"], g["pin"]),
        ]:
            if cond:
                pairs.add(_pair(a, b))
        lifted = not peg_table and not socket_table
        expected = 0
        if tl and tr:
            expected = 2 if lifted else 1
        if peg_socket and lifted:
            expected = 3
        if pin:
            expected = 4
        assert env._task.stage(pairs) == expected
    env.close()


def test_transfer_cube_stages_from_constructed_states():
    env = make_env(SimSpec("transfer_cube", cameras=()))
    quat = [1.0, 0, 0, 0]
    # Resting on the table, away from both grippers.
    assert _stage_at(env, [0.1, 0.5, 0.02, *quat]) == 0
    # Held in the air between the right gripper's fingers: touched and lifted.
    assert _stage_at(env, [*_between_fingers(env, "right"), *quat]) == 2
    # Between the left gripper's fingers in the air: transferred.
    left = _between_fingers(env, "left")
    assert _stage_at(env, [*left, *quat]) == 4
    env.close()


def test_insertion_stages_from_constructed_states():
    env = make_env(SimSpec("insertion", cameras=()))
    quat = [1.0, 0, 0, 0]
    peg_on_table, socket_on_table = [0.15, 0.5, 0.01, *quat], [-0.15, 0.5, 0.022, *quat]
    assert _stage_at(env, [*peg_on_table, *socket_on_table]) == 0
    # Socket's bottom wall (0.02 below its centre) between the left fingers, peg between
    # the right fingers, both in the air: grasped.
    left, right = _between_fingers(env, "left"), _between_fingers(env, "right")
    assert _stage_at(env, [*right, *quat, *(left + [0, 0, 0.02]), *quat]) == 2
    # In mid-air, the peg against a side wall of the socket but short of the pin (the pin
    # spans +-0.04 m along x, the peg is 0.12 m long): contact.
    socket = np.array([0.0, 0.5, 0.3])
    assert _stage_at(env, [*(socket + [0.11, 0.009, 0]), *quat, *socket, *quat]) == 3
    # Peg pushed onto the pin: inserted, whatever else.
    assert _stage_at(env, [*(socket + [0.05, 0, 0]), *quat, *socket, *quat]) == 4
    env.close()


def test_object_ranges_are_the_public_ones():
    # tonyzhaozh/act utils.py: sample_box_pose and sample_insertion_pose.
    assert [(o.low, o.high) for o in task_info("transfer_cube").task_class.objects] == [CUBE_RANGE]
    assert [(o.low, o.high) for o in task_info("insertion").task_class.objects] == [PEG_RANGE, SOCKET_RANGE]
    assert CUBE_RANGE == ((0.0, 0.4, 0.05), (0.2, 0.6, 0.05))


@pytest.mark.parametrize("task", TASK_NAMES)
def test_object_randomization_ranges(task):
    ranges = [(obj.low, obj.high) for obj in task_info(task).task_class.objects]
    env = make_env(SimSpec(task, cameras=()))
    poses = np.stack([env.reset(seed=s)[0]["env_state"] for s in range(300)])  # (300, 7k)
    for k, (low, high) in enumerate(ranges):
        xyz, quat = poses[:, 7 * k : 7 * k + 3], poses[:, 7 * k + 3 : 7 * k + 7]
        assert np.all(xyz >= np.array(low) - 1e-12) and np.all(xyz <= np.array(high) + 1e-12)
        np.testing.assert_array_equal(quat, np.tile([1.0, 0, 0, 0], (len(poses), 1)))
        span = np.array(high) - np.array(low)
        for axis in range(3):
            if span[axis] > 0:  # uniform draws cover the range (300 draws: >= 90% of it)
                covered = xyz[:, axis].max() - xyz[:, axis].min()
                assert covered > 0.9 * span[axis]
            else:
                np.testing.assert_array_equal(xyz[:, axis], low[axis])
    env.close()


def test_object_pose_option_and_errors(env):
    pose = env.reset(seed=3)[0]["env_state"]
    obs, _ = env.reset(seed=99, options={"object_pose": pose})
    np.testing.assert_array_equal(obs["env_state"], pose)
    with pytest.raises(ValueError, match="object_pose"):
        env.reset(options={"object_pose": pose[:-1]})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"box_pose": pose})
