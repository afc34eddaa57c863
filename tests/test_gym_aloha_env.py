"""gym-aloha's own env behind alohakit's env contract (alohakit.gym_aloha_env): a trivial
policy's rollout runs in both envs, a scripted demonstration's joint actions replayed in
both from the same object pose succeed at the same steps, and ``alohakit eval --env
gym-aloha`` evaluates a run. Their env renders at 480x640 (~150 ms a step here): the
camera tests run 20 steps, the replays none."""

from __future__ import annotations

import json

import numpy as np
import pytest

from alohakit.evaluate import build_env, rollout
from alohakit.gym_aloha_env import GymAlohaSpec, make_gym_aloha_env
from alohakit.robot import START_ARM_POSE
from alohakit.scripted import mocap_rollout
from alohakit.sim import SimSpec, make_env
from test_evaluate import EPISODE_LEN, tiny_run  # noqa: F401  (its fixture: a trained state policy)

HOLD = np.concatenate([START_ARM_POSE, [1.0], START_ARM_POSE, [1.0]])  # start pose, grippers open


class HoldPolicy:
    """The trivial policy: hold the start pose."""

    def reset(self) -> None:
        pass

    def select_action(self, obs) -> np.ndarray:
        assert obs["qpos"].shape == (14,) and obs["qvel"].shape == (14,)
        return HOLD.copy()


@pytest.mark.parametrize("spec", [SimSpec("transfer_cube", cameras=("top",), episode_len=20),
                                  GymAlohaSpec("transfer_cube", cameras=("top",), episode_len=20)],
                         ids=["alohakit", "gym-aloha"])
def test_trivial_policy_rolls_out_in_both_envs(spec):
    env = build_env(spec)
    try:
        obs, info = env.reset(seed=7)
        assert set(obs) == {"qpos", "qvel", "images", "env_state"} and set(info) >= {"is_success", "max_reward"}
        assert obs["images"]["top"].shape == (480, 640, 3) and obs["images"]["top"].dtype == np.uint8
        assert obs["env_state"].shape == (7,) and obs["qpos"].dtype == np.float64
        result = rollout(env, HoldPolicy(), seed=7, episode_len=50)
    finally:
        env.close()
    assert result.steps == 20  # truncated at the spec's episode length, not the rollout's 50
    assert not result.success and result.max_reward == 0


@pytest.mark.parametrize("spec", [SimSpec("transfer_cube", cameras=(), episode_len=20),
                                  GymAlohaSpec("transfer_cube", cameras=(), episode_len=20)],
                         ids=["alohakit", "gym-aloha"])
def test_a_diverged_state_is_counted_in_both_envs_not_raised(spec):
    env = build_env(spec)
    try:
        obs, _ = env.reset(seed=7)
        data = env.physics.data if isinstance(spec, GymAlohaSpec) else env.data
        data.qvel[0] = 1e11  # above mjMAXVAL: dm_control alone would raise PhysicsError here
        _, reward, _, _, info = env.step(obs["qpos"])
        _, _, _, _, later = env.step(obs["qpos"])
    finally:
        env.close()
    assert (info["unstable_steps"], reward, info["max_reward"], later["unstable_steps"]) == (1, 0, 0, 1)


def test_gym_aloha_renders_headless_when_mujoco_gl_is_unset_and_exits_cleanly():
    """dm_control defaults to GLFW, which needs a display; the adapter hands it the renderer's
    headless backend. At exit dm_control's hook terminates the EGL display it shares with
    alohakit's renderer, left open here: no traceback. A subprocess: this process has chosen
    its backends already."""
    import os
    import subprocess
    import sys

    script = ("from alohakit.sim import SimSpec, make_env\n"
              "ours = make_env(SimSpec('transfer_cube', height=24, width=32)); ours.reset(seed=0)\n"
              "from alohakit.gym_aloha_env import GymAlohaSpec, make_gym_aloha_env\n"
              "env = make_gym_aloha_env(GymAlohaSpec('transfer_cube', cameras=('top',), episode_len=5))\n"
              "obs, _ = env.reset(seed=0)\n"
              "assert obs['images']['top'].shape == (480, 640, 3) and obs['images']['top'].any()\n"
              "env.close()\n")
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, env=env)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "Traceback" not in result.stderr and "Exception ignored" not in result.stderr, result.stderr[-2000:]


@pytest.mark.parametrize("task", ["transfer_cube", "insertion"])
def test_scripted_episode_succeeds_in_both_envs_at_the_same_steps(task):
    spec = SimSpec(task, cameras=())
    pose, actions, _ = mocap_rollout(spec, seed=0)
    rewards = {}
    for name, env in (("alohakit", make_env(spec)), ("gym-aloha", make_gym_aloha_env(GymAlohaSpec(task, ())))):
        obs, _ = env.reset(seed=0, options={"object_pose": pose})
        np.testing.assert_array_equal(obs["env_state"], pose)
        rewards[name] = []
        for action in actions:
            obs, reward, terminated, truncated, info = env.step(action)
            rewards[name].append(reward)
            if terminated or truncated:
                break
        env.close()
        assert info["is_success"] and info["max_reward"] == 4, name
    # gym-aloha ends the episode at its first reward 4; up to there the stages are equal.
    theirs = rewards["gym-aloha"]
    assert theirs[-1] == 4 and rewards["alohakit"][: len(theirs)] == theirs


def test_gym_aloha_spec_refuses_what_their_env_cannot_give():
    with pytest.raises(ValueError, match="only the top camera"):
        GymAlohaSpec("transfer_cube", cameras=("angle",))
    with pytest.raises(ValueError, match="480x640"):
        GymAlohaSpec("transfer_cube", height=240, width=320)
    with pytest.raises(ValueError, match="no task"):
        GymAlohaSpec("stack")


# Last: the fixture trains (torch imports triton) after the tests above rendered through
# dm_control, the order that segfaulted before the env loaded triton first.
def test_eval_env_gym_aloha_evaluates_a_run(tiny_run, tmp_path):  # noqa: F811
    from alohakit.cli import main

    argv = ["eval", "--run", str(tiny_run), "--env", "gym-aloha", "--episodes", "2", "--workers", "1", "--videos", "0"]
    assert main(argv) == 0
    results = json.loads((tiny_run / "eval_best_chunked_gym-aloha.json").read_text())
    assert results["settings"]["env"] == "gym-aloha"
    assert [r["steps"] for r in results["rollouts"]] == [EPISODE_LEN, EPISODE_LEN]  # the recorded length
