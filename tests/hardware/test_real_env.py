"""The real env on two emulated followers and synthetic cameras: the sim env's interface,
actions through the clamps, pacing by the deadline timer, and the shared rollout loop."""

import numpy as np
import pytest

from alohakit.evaluate import rollout
from alohakit.hardware.arm import radians_to_ticks
from alohakit.hardware.emulation.rig import emulated_rig
from alohakit.hardware.session.real_env import make_real_env
from alohakit.hardware.rig import load_rig, save_rig
from alohakit.robot import START_ARM_POSE

CAMS = ("cam_high", "cam_low")


pytestmark = pytest.mark.usefixtures("quick_ceremony")


@pytest.fixture
def env_and_emus(tmp_path):
    with emulated_rig(load_rig(), operator=False, time_constant_s=0.03) as (rig, emus):
        path = save_rig(rig, tmp_path / "emulated.toml")
        env = make_real_env(path, cameras=CAMS, height=60, width=80, episode_len=12)
        try:
            yield env, emus
        finally:
            env.close()


class StartPose:
    """A stand-in policy: hold the start pose, grippers half open."""

    def reset(self):
        self.calls = 0

    def select_action(self, obs):
        self.calls += 1
        return np.array([*START_ARM_POSE, 0.5, *START_ARM_POSE, 0.5])


def test_interface_and_actions_reach_the_followers(env_and_emus):
    env, emus = env_and_emus
    assert env.max_reward == 4 and env.dt == 0.02 and env.cameras == CAMS
    obs, info = env.reset(seed=0)
    assert obs["qpos"].shape == obs["qvel"].shape == obs["effort"].shape == (14,)
    assert obs["env_state"].shape == (0,)
    assert obs["images"]["cam_high"].shape == (60, 80, 3) and obs["images"]["cam_high"].dtype == np.uint8
    assert info == {"is_success": False, "max_reward": 0, "reward": 0}
    # The emulated servos trail their goal (time constant 0.03 s) and start from where gravity
    # left the arm, so the move ends at the start pose give or take that lag (about 0.02 rad,
    # more when the machine is busy).
    np.testing.assert_allclose(obs["qpos"][:6], START_ARM_POSE, atol=0.05)
    assert obs["qpos"][6] > 0.9  # grippers opened at reset (normalized)
    action = np.array([*START_ARM_POSE, 0.95, *START_ARM_POSE, 0.95])  # grippers near open
    action[0] = 0.03
    action[7] = 2.0  # far: the step clamp holds it to 5 degrees from the present waist
    obs, reward, terminated, truncated, info = env.step(action)
    assert reward == 0.0 and not terminated and not truncated
    left, right = emus["follower_left"], emus["follower_right"]
    spec = env.followers[0].arm.spec
    env.followers[0].arm.bus.ping(1)
    env.followers[1].arm.bus.ping(1)
    assert left.register(1, "Goal_Position") == radians_to_ticks(0.03, 1, 0.0)
    gripper = spec.gripper_joint.unnormalize(0.95)
    assert left.register(9, "Goal_Position") == radians_to_ticks(gripper, 1, 0.0)
    assert right.register(1, "Goal_Position") <= radians_to_ticks(np.radians(5.0) + 0.02, 1, 0.0)
    assert left.register(1, "Bus_Watchdog") == 5  # armed while the policy runs


def test_rollout_through_the_shared_loop_is_paced_and_truncates(env_and_emus):
    env, _ = env_and_emus
    policy = StartPose()
    result = rollout(env, policy, seed=0, episode_len=50)
    assert result.steps == 12 and policy.calls == 12  # truncated at episode_len
    stats = env.loop_stats
    assert stats.cycles == 13 and 40 < stats.rate_hz < 55  # reset + 12 steps on the 50 Hz grid
    again = rollout(env, policy, seed=1, episode_len=5)  # a second reset moves back to start
    assert again.steps == 5


def test_bad_use_is_reported(env_and_emus, tmp_path):
    env, _ = env_and_emus
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros(14))
    env.reset()
    with pytest.raises(ValueError, match=r"\(14,\) action"):
        env.step(np.zeros(7))
    with pytest.raises(ValueError, match="top"):
        make_real_env(load_rig().source, cameras=("top",))
    with pytest.raises(ConnectionError, match="/dev/ttyDXL_puppet_left"):
        make_real_env(load_rig().source, cameras=CAMS)
