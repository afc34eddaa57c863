"""The sim env contract (docs/ARCHITECTURE.md, "Env"): observations, control in both modes,
time limit, determinism, gymnasium registration."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from alohakit.robot import FOLLOWER_GRIPPER_POSITION, MAX_REWARD, START_ARM_POSE, start_qpos
from alohakit.sim import ENV_IDS, SIM_CAMERAS, TASK_NAMES, FieldError, SimSpec, make_env, task_info


@pytest.fixture(scope="module", params=TASK_NAMES)
def joint_env(request):
    env = make_env(SimSpec(request.param, cameras=()))
    yield env
    env.close()


@pytest.fixture(scope="module", params=TASK_NAMES)
def mocap_env(request):
    env = make_env(SimSpec(request.param, cameras=()), control="mocap")
    yield env
    env.close()


def test_reset_observation_layout(joint_env):
    obs, info = joint_env.reset(seed=0)
    assert set(obs) == {"qpos", "qvel", "images", "env_state"}
    assert obs["qpos"].shape == (14,) and obs["qpos"].dtype == np.float64
    assert obs["qvel"].shape == (14,)
    assert obs["images"] == {}
    n_objects = len(task_info(joint_env.task_name).task_class.objects)
    assert obs["env_state"].shape == (7 * n_objects,)
    # Start pose; the gripper entry is the normalized start finger position.
    np.testing.assert_allclose(obs["qpos"], start_qpos(), atol=1e-12)
    np.testing.assert_array_equal(obs["qvel"], 0.0)
    assert info == {"is_success": False, "max_reward": 0, "reward": 0, "unstable_steps": 0}
    assert joint_env.max_reward == MAX_REWARD and joint_env.dt == 0.02 and joint_env.cameras == ()
    assert obs in joint_env.observation_space


def test_joint_control_tracks_targets(joint_env):
    obs, _ = joint_env.reset(seed=0)
    action = obs["qpos"].copy()
    action[0] += 0.3  # left waist
    action[7 + 2] -= 0.2  # right elbow
    action[6], action[13] = 1.0, 0.0  # left open, right closed
    for _ in range(50):
        obs, reward, terminated, truncated, info = joint_env.step(action)
    assert abs(obs["qpos"][0] - action[0]) < 0.02
    assert abs(obs["qpos"][9] - action[9]) < 0.02
    # Opening stops at the model's ctrlrange (0.057 m, about 0.98 normalized); closing
    # stops where the two fingers meet (their start position, about 0.10).
    assert obs["qpos"][6] == pytest.approx(FOLLOWER_GRIPPER_POSITION.normalize(0.057), abs=0.02)
    assert obs["qpos"][13] == pytest.approx(start_qpos()[13], abs=0.01)
    assert terminated is False and truncated is False


def test_gripper_velocity_is_normalized(joint_env):
    obs, _ = joint_env.reset(seed=0)
    action = obs["qpos"].copy()
    action[6] = 1.0
    before = joint_env.data.qpos[joint_env._robot.gripper_qpos[0]]
    obs, *_ = joint_env.step(action)
    finger_vel = joint_env.data.qvel[joint_env._robot.gripper_dof[0]]
    assert finger_vel > 0 and joint_env.data.qpos[joint_env._robot.gripper_qpos[0]] > before
    assert obs["qvel"][6] == pytest.approx(finger_vel / FOLLOWER_GRIPPER_POSITION.span)


def test_truncation_after_episode_len():
    env = make_env(SimSpec("transfer_cube", cameras=(), episode_len=5))
    obs, _ = env.reset(seed=0)
    flags = [env.step(obs["qpos"])[2:4] for _ in range(5)]
    assert flags == [(False, False)] * 4 + [(False, True)]
    env.close()


def test_no_stage_counts_once_mujoco_has_reset_a_diverged_state(monkeypatch):
    env = make_env(SimSpec("transfer_cube", cameras=()))
    obs, _ = env.reset(seed=0)
    fingers = [env.model.geom(f"vx300s_right/10_{side}_gripper_finger").id for side in ("left", "right")]
    between = env.data.geom_xpos[fingers].mean(axis=0)
    # The cube held in the air by the right gripper: stage 2 before anything diverges.
    obs, info = env.reset(seed=0, options={"object_pose": [*between, 1.0, 0, 0, 0]})
    assert info["max_reward"] == 2 and info["unstable_steps"] == 0
    env.data.qvel[0] = 1e11  # above mjMAXVAL: MuJoCo warns and resets mjData in this step
    _, reward, _, _, info = env.step(obs["qpos"])
    assert info["unstable_steps"] == 1 and reward == 0 and info["max_reward"] == 2
    # the model's default state (plus the step's remaining substeps), not the episode's
    np.testing.assert_allclose(env.data.qpos, env.model.qpos0, atol=0.02)
    # A stage the task would award from the reset state is not the policy's.
    monkeypatch.setattr(env._task, "reward", lambda data: MAX_REWARD)
    _, reward, _, _, info = env.step(obs["qpos"])
    assert reward == 0 and info["max_reward"] == 2 and not info["is_success"] and info["unstable_steps"] == 1
    # A new episode counts again: the same stage is awarded without a divergence.
    env.reset(seed=0)
    _, reward, _, _, info = env.step(obs["qpos"])
    assert reward == MAX_REWARD and info["is_success"] and info["unstable_steps"] == 0
    env.close()


def test_step_before_reset_is_refused():
    env = make_env(SimSpec("transfer_cube", cameras=()))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(start_qpos())
    env.close()


def test_bad_actions_and_arguments(joint_env, mocap_env):
    joint_env.reset(seed=0)
    with pytest.raises(ValueError, match="14 finite"):
        joint_env.step(np.zeros(16))
    with pytest.raises(ValueError, match="14 finite"):
        joint_env.step(np.full(14, np.nan))
    mocap_env.reset(seed=0)
    with pytest.raises(ValueError, match="16 finite"):
        mocap_env.step(np.zeros(14))
    with pytest.raises(ValueError, match="unknown control"):
        make_env(SimSpec("insertion", cameras=()), control="torque")
    with pytest.raises(ValueError, match="takes a SimSpec"):
        make_env("insertion")


@pytest.mark.parametrize("fields, message", [
    ({"task": "stack_cubes"}, "^task names no sim task: 'stack_cubes'; valid: transfer_cube, insertion$"),
    ({"cameras": ("cam_high",)}, "^cameras includes unknown camera\\(s\\) cam_high; valid: left_pillar, "),
    ({"cameras": "top"}, "^cameras must be a sequence of names"),
    ({"cameras": ("top", "top")}, "^cameras must be distinct"),
    ({"height": 0}, "^height must be at least 1 pixel, got 0$"),
    ({"width": 2.5}, "^width must be a whole number of pixels"),
    ({"render": "pretty"}, "^render names no render mode: 'pretty'; valid: "),
    ({"episode_len": 0}, "^episode_len must be at least 1 step, got 0$"),
])
def test_sim_spec_names_the_bad_field(fields, message):
    with pytest.raises(FieldError, match=message) as error:
        SimSpec(**{"task": "insertion", **fields})
    assert error.value.field == next(iter(fields))


def test_sim_spec_defaults_come_from_the_registry_and_survive_pickling():
    import pickle

    for task in TASK_NAMES:
        spec = SimSpec(task)
        assert spec.episode_len == task_info(task).episode_len
        assert pickle.loads(pickle.dumps(spec)) == spec == SimSpec.from_dict(spec.to_dict())


@pytest.mark.parametrize("control", ["joint", "mocap"])
@pytest.mark.parametrize("task", TASK_NAMES)
def test_sim_cameras_are_the_cameras_of_every_model(task, control):
    from alohakit.sim.scene import load_model

    model = load_model(task, control)
    assert tuple(model.camera(i).name for i in range(model.ncam)) == SIM_CAMERAS


def test_same_seed_same_episode_bit_for_bit(joint_env):
    rng = np.random.default_rng(0)
    actions = np.tile(start_qpos(), (40, 1)) + rng.normal(0, 0.05, (40, 14))

    def rollout(seed):
        obs, _ = joint_env.reset(seed=seed)
        trace = [np.concatenate([obs["qpos"], obs["qvel"], obs["env_state"]])]
        for a in actions:
            obs, *_ = joint_env.step(a)
            trace.append(np.concatenate([obs["qpos"], obs["qvel"], obs["env_state"]]))
        return np.stack(trace)

    first, second = rollout(7), rollout(7)
    np.testing.assert_array_equal(first, second)
    assert not np.array_equal(first[:, -7:], rollout(8)[:, -7:])


def test_mocap_start_targets_hold_the_arms_still(mocap_env):
    obs0, _ = mocap_env.reset(seed=0)
    start = mocap_env.mocap_pose()  # (2, 7)
    action = np.concatenate([start[0], [0.0], start[1], [0.0]])
    for _ in range(20):
        obs, *_ = mocap_env.step(action)
    # The targets satisfy the welds at the start pose, so the arms barely move.
    big_joints = [0, 1, 2, 7, 8, 9]  # waist, shoulder, elbow of each arm
    np.testing.assert_allclose(obs["qpos"][big_joints], obs0["qpos"][big_joints], atol=0.02)


def test_mocap_control_moves_the_gripper(mocap_env):
    mocap_env.reset(seed=0)
    start = mocap_env.mocap_pose()
    gripper = mocap_env._robot.gripper_bodies
    before = mocap_env.data.xpos[gripper].copy()  # (2, 3)
    lift = np.array([0.0, 0.0, 0.05])
    action = np.concatenate(
        [start[0, :3] + lift, start[0, 3:], [1.0], start[1, :3] - lift, start[1, 3:], [1.0]]
    )
    for _ in range(40):
        obs, *_ = mocap_env.step(action)
    moved = mocap_env.data.xpos[gripper] - before
    np.testing.assert_allclose(moved[0], lift, atol=0.005)
    np.testing.assert_allclose(moved[1], -lift, atol=0.005)
    assert obs["qpos"][6] > 0.8 and obs["qpos"][13] > 0.8  # grippers opened


def test_start_arm_pose_is_the_shared_constant(mocap_env):
    obs, _ = mocap_env.reset(seed=0)
    np.testing.assert_allclose(obs["qpos"][:6], START_ARM_POSE, atol=1e-12)


def test_registered_ids_cover_the_suite():
    assert sorted(ENV_IDS.values()) == sorted((task, control) for task in TASK_NAMES for control in ("joint", "mocap"))


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_registered_ids(env_id):
    env = gym.make(env_id, cameras=())
    obs, info = env.reset(seed=1)
    action = obs["qpos"] if ENV_IDS[env_id][1] == "joint" else np.concatenate(
        [np.r_[p, 0.0] for p in env.unwrapped.mocap_pose()]
    )
    obs, reward, terminated, truncated, info = env.step(action)
    assert env.unwrapped.task_name == ENV_IDS[env_id][0]
    assert set(info) == {"is_success", "max_reward", "reward", "unstable_steps"}
    env.close()


def test_lazy_images_are_the_eager_ones_rendered_only_when_read(monkeypatch):
    spec = SimSpec("transfer_cube", cameras=("top", "angle"), height=24, width=32)
    eager, lazy = make_env(spec), make_env(spec, lazy_images=True)
    renders = []
    render = type(lazy._renderer).render
    monkeypatch.setattr(type(lazy._renderer), "render", lambda self, data: renders.append(self) or render(self, data))
    try:
        want, _ = eager.reset(seed=3)
        got, _ = lazy.reset(seed=3)
        assert len(renders) == 1  # the eager env's
        assert "top" in got["images"] and len(got["images"]) == 2 and list(got["images"]) == ["top", "angle"]
        assert len(renders) == 1 and got["images"].render_seconds == 0.0  # keys need no render
        np.testing.assert_array_equal(got["images"]["angle"], want["images"]["angle"])
        np.testing.assert_array_equal(got["images"]["top"], want["images"]["top"])
        assert len(renders) == 2 and got["images"].render_seconds > 0  # both cameras, once
        action = start_qpos()
        for _ in range(3):  # steps whose images nobody reads render nothing
            skipped = lazy.step(action)[0]["images"]
            want = eager.step(action)[0]
        assert len(renders) == 5
        got = lazy.step(action)[0]
        np.testing.assert_array_equal(got["images"]["top"], eager.step(action)[0]["images"]["top"])
        with pytest.raises(RuntimeError, match="earlier step"):  # not an image of another state
            skipped["top"]
        with pytest.raises(KeyError):
            got["images"]["left_wrist"]
    finally:
        eager.close()
        lazy.close()
