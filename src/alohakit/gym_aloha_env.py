"""gym-aloha's own env (``gym_aloha/AlohaTransferCube-v0``, ``gym_aloha/AlohaInsertion-v0``)
behind alohakit's env contract (docs/ARCHITECTURE.md, "Env"), so that ``alohakit eval --env
gym-aloha`` rolls a policy out where LeRobot's published evaluations do: their physics
(dm_control), their reset and object sampling, their ``top`` camera and their success
(reward == 4, which also ends their episode).

What the adapter adds: ``qvel`` and ``env_state`` read from their physics with their task's
own getters (their observation has only ``pixels.top`` and ``agent_pos``), ``info`` with
``max_reward`` and ``is_success`` over the episode so far, and truncation after the run's
episode length (their registration cuts at 300 steps; ``max_episode_steps`` overrides it).
Where their physics diverges, dm_control raises ``PhysicsError`` and the rollout would end
in a crash; the adapter lets MuJoCo reset the state as alohakit's env does and applies the
same rule (``info["unstable_steps"]``, no stage after the first). What it leaves out: their
task renders ``top``, ``angle`` and ``front_close`` at 480x640 on every step and their
observation returns only ``top``; the adapter renders only the
cameras asked for (``top`` or none), which changes no returned pixel and no physics and
makes a step 2.7-3.0x cheaper (measured here). The measured differences from alohakit's env are in the README
("LeRobot datasets and checkpoints").
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from alohakit.robot import MAX_REWARD
from alohakit.sim.env import clear_divergence, diverged
from alohakit.sim.llvm_order import load_triton_before_mesa
from alohakit.sim.render import headless_backend

#: Our task names -> gym-aloha's registered ids.
GYM_ALOHA_IDS = {"transfer_cube": "gym_aloha/AlohaTransferCube-v0", "insertion": "gym_aloha/AlohaInsertion-v0"}
#: Their task hard-codes its renders at this size (``tasks/sim.py``, get_observation).
GYM_ALOHA_SIZE = (480, 640)
#: Their observation's one camera.
GYM_ALOHA_CAMERAS = ("top",)


@dataclass(frozen=True)
class GymAlohaSpec:
    """gym-aloha's env of a rollout: frozen and picklable like ``SimSpec``.

    Attributes:
        task: "transfer_cube" or "insertion".
        cameras: () or ("top",): their observation has only the top camera.
        height, width: 480x640, the size their task renders at.
        episode_len: steps after which the episode is truncated (their default is 300).
    """

    task: str
    cameras: tuple[str, ...] = ("top",)
    height: int = GYM_ALOHA_SIZE[0]
    width: int = GYM_ALOHA_SIZE[1]
    episode_len: int = 400

    def __post_init__(self) -> None:
        object.__setattr__(self, "cameras", tuple(self.cameras))
        if self.task not in GYM_ALOHA_IDS:
            raise ValueError(f"gym-aloha has no task {self.task!r}; valid: {', '.join(GYM_ALOHA_IDS)}")
        extra = [c for c in self.cameras if c not in GYM_ALOHA_CAMERAS]
        if extra:
            raise ValueError(f"gym-aloha's observation has only the top camera; the policy reads {extra}")
        if (self.height, self.width) != GYM_ALOHA_SIZE:
            raise ValueError(f"gym-aloha renders at {GYM_ALOHA_SIZE[0]}x{GYM_ALOHA_SIZE[1]}; "
                             f"got {self.height}x{self.width} (record the training data at that size)")
        if self.episode_len < 1:
            raise ValueError(f"episode length must be at least 1 step, got {self.episode_len}")


class GymAlohaEnv:
    """gym-aloha's env with alohakit's observations and info (use :func:`make_gym_aloha_env`)."""

    def __init__(self, spec: GymAlohaSpec) -> None:
        load_triton_before_mesa()  # dm_control's EGL is Mesa's too: the same crash as our renderer's
        if "MUJOCO_GL" not in os.environ and spec.cameras:
            # dm_control reads MUJOCO_GL once, at its import, and defaults to GLFW, which
            # needs a display: give it the headless backend alohakit's renderer uses here
            # (physics alone, without cameras, needs no GL context at all).
            os.environ["MUJOCO_GL"] = headless_backend()
        import gym_aloha  # noqa: F401  (registers the ids)
        import gymnasium as gym

        self.sim_spec = spec
        self.task_name = spec.task
        self.cameras = spec.cameras
        self.max_reward = MAX_REWARD
        self.dt = 0.02
        self.episode_len = spec.episode_len
        self._env = gym.make(GYM_ALOHA_IDS[spec.task], obs_type="pixels_agent_pos",
                             max_episode_steps=spec.episode_len, disable_env_checker=True)
        self._dm_env = self._env.unwrapped._env  # their dm_control Environment
        task = self._dm_env.task
        task.get_observation = _observation_of(task, spec.cameras)
        self._max_stage = 0
        self._unstable_steps = 0

    @property
    def physics(self):
        """Their dm_control physics (for the comparison benchmark and tests)."""
        return self._dm_env.physics

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Their reset (object pose from ``sample_box_pose(seed)`` or ``sample_insertion_pose``);
        ``options={"object_pose": (S,)}`` starts from that pose instead, in env_state layout."""
        options = options or {}
        unknown = set(options) - {"object_pose"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; valid: 'object_pose'")
        obs, _ = self._env.reset(seed=seed)  # also resets the step limit
        if options.get("object_pose") is not None:
            from gym_aloha.tasks import sim

            sim.BOX_POSE[0] = np.asarray(options["object_pose"], dtype=np.float64)
            obs = self._env.unwrapped._format_raw_obs(self._dm_env.reset().observation)
        self._max_stage = 0  # their reset reports no reward: stage 0 before the first step
        self._unstable_steps = 0
        return self._observation(obs), self._info(0)

    def step(self, action):
        data = self.physics.data.ptr
        clear_divergence(data)
        with self.physics.suppress_physics_errors():
            obs, reward, terminated, truncated, _ = self._env.step(np.asarray(action, dtype=np.float64))
        self._unstable_steps += diverged(data)
        stage = 0 if self._unstable_steps else int(reward)  # the rule of alohakit.sim.env
        self._max_stage = max(self._max_stage, stage)
        return self._observation(obs), stage, bool(terminated), bool(truncated), self._info(stage)

    def close(self) -> None:
        self._env.close()

    def _observation(self, obs: dict) -> dict:
        physics = self.physics
        task = type(self._dm_env.task)
        images = {c: obs["pixels"][c] for c in self.cameras}
        return {"qpos": np.asarray(obs["agent_pos"], dtype=np.float64),
                "qvel": np.asarray(task.get_qvel(physics), dtype=np.float64),
                "images": images, "env_state": np.asarray(task.get_env_state(physics), dtype=np.float64)}

    def _info(self, stage: int) -> dict:
        return {"is_success": self._max_stage == MAX_REWARD, "max_reward": self._max_stage, "reward": stage,
                "unstable_steps": self._unstable_steps}


def _observation_of(task, cameras: tuple[str, ...]):
    """Their ``get_observation`` rendering only ``cameras`` (their formatter reads ``top``: a
    0x0 placeholder stands in when no camera is asked for)."""
    height, width = GYM_ALOHA_SIZE
    cls = type(task)

    def get_observation(physics) -> dict:
        images = {"top": np.zeros((0, 0, 3), np.uint8)}
        images.update({c: physics.render(height=height, width=width, camera_id=c) for c in cameras})
        return {"qpos": cls.get_qpos(physics), "qvel": cls.get_qvel(physics),
                "env_state": cls.get_env_state(physics), "images": images}

    return get_observation


def make_gym_aloha_env(spec: GymAlohaSpec) -> GymAlohaEnv:
    """gym-aloha's env of ``spec`` with alohakit's interface."""
    return GymAlohaEnv(spec)


__all__ = ["GYM_ALOHA_CAMERAS", "GYM_ALOHA_IDS", "GYM_ALOHA_SIZE", "GymAlohaEnv", "GymAlohaSpec",
           "make_gym_aloha_env"]
