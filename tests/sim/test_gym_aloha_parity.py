"""Our joint-space env is gym-aloha's model and physics: stepping both with the same actions
gives the same states and rewards bit for bit (gym-aloha's ``gym_aloha/tasks/sim.py`` on
its ``gym_aloha/assets`` files)."""

from __future__ import annotations

import numpy as np
import pytest

from alohakit.scripted import mocap_rollout
from alohakit.sim import TASK_NAMES, SimSpec, make_env, task_info

pytest.importorskip("dm_control")


@pytest.mark.parametrize("task", TASK_NAMES)
def test_joint_env_matches_gym_aloha(task, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "egl")  # dm_control picks its GL at import (no X here)
    from dm_control import mujoco as dm_mujoco
    from dm_control.rl import control
    from gym_aloha.constants import ASSETS_DIR, DT
    from gym_aloha.tasks import sim as aloha_sim

    spec = SimSpec(task, cameras=(), episode_len=260)
    object_pose, joint_traj, _ = mocap_rollout(spec, seed=4)
    physics = dm_mujoco.Physics.from_xml_path(str(ASSETS_DIR / task_info(task).model_files["joint"]))
    # gym-aloha renders three 480x640 cameras per step; the physics is what is compared.
    physics.render = lambda *args, **kwargs: np.zeros((1, 1, 3), np.uint8)
    task_cls = {
        "transfer_cube": aloha_sim.TransferCubeTask,
        "insertion": aloha_sim.InsertionTask,
    }[task]
    reference = control.Environment(physics, task_cls(), float("inf"), control_timestep=DT,
                                    flat_observation=False)
    aloha_sim.BOX_POSE[0] = object_pose  # gym-aloha's global, read by its reset
    ts = reference.reset()
    ours = make_env(spec)
    obs, _ = ours.reset(options={"object_pose": object_pose})
    np.testing.assert_array_equal(obs["qpos"], ts.observation["qpos"])
    rewards = []
    for action in joint_traj:
        ts = reference.step(action)
        obs, reward, *_ = ours.step(action)
        np.testing.assert_array_equal(obs["qpos"], ts.observation["qpos"])
        np.testing.assert_array_equal(obs["qvel"], ts.observation["qvel"])
        np.testing.assert_array_equal(obs["env_state"], ts.observation["env_state"])
        rewards.append((reward, ts.reward))
    assert all(a == b for a, b in rewards)
    assert max(r for r, _ in rewards) >= 2  # the comparison covered grasping contacts
    ours.close()
