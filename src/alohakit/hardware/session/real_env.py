"""The real robot behind the sim env's interface (docs/ARCHITECTURE.md "Env"), so ``alohakit eval --rig FILE`` runs a policy through the same rollout code as in
the sim.

The env owns the two followers and the cameras. ``reset`` runs the followers' opening
(first time) or moves them back to the start pose, opens the grippers and arms the
watchdog; ``step`` sends the action through the safety clamps, waits for the next slot
(robot.FPS) of its deadline timer (hardware/loop.py) and returns the observation. Every motor
error, stale camera or Ctrl-C inside ``reset``/``step`` holds the followers and raises
SafeStop saying what happened.
"""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path

import numpy as np

from alohakit.hardware.arm import open_arms
from alohakit.hardware.bus_threads import BusThreads
from alohakit.hardware.cameras import CameraGroup, rig_cameras
from alohakit.hardware.loop import DeadlineLoop, LoopSummary
from alohakit.hardware.rig import RigConfig, load_rig
from alohakit.hardware.safety import GuardedArm, stop_safely
from alohakit.hardware.session import ceremony
from alohakit.robot import ACTION_DIM, DT, MAX_REWARD, REAL_CAMERAS, START_ARM_POSE

log = logging.getLogger(__name__)


class RealEnv:
    """Two follower arms and the rig's cameras as an env.

    Args:
        followers: (left, right) guarded follower arms on open buses.
        cameras: the camera group (started).
        current_limit: follower gripper Current_Limit for the opening.
        episode_len: ``truncated`` after this many steps.
        task: the name reported as ``task_name``.
        on_close: releases the buses and cameras (called by ``close``).
    """

    max_reward = MAX_REWARD
    dt = DT

    def __init__(self, followers: list[GuardedArm], cameras: CameraGroup, current_limit: int,
                 episode_len: int = 400, task: str = "real", on_close=None):
        self.followers, self.camera_group = followers, cameras
        self.current_limit, self.episode_len, self.task_name = current_limit, episode_len, task
        self._on_close = on_close
        self._threads = BusThreads(len(followers))  # both followers' buses at once
        self._opened = False
        self._ticks = None
        self._loop: DeadlineLoop | None = None
        self._t = 0

    @property
    def cameras(self) -> tuple[str, ...]:
        return self.camera_group.names

    @property
    def loop_stats(self) -> LoopSummary | None:
        """Rate statistics of the current episode's steps."""
        return None if self._loop is None else self._loop.stats.summary()

    def _observe(self) -> dict:
        qpos, qvel, effort = zip(*self._threads.map(lambda g: g.arm.observe(g.read()), self.followers))
        images, _ = self.camera_group.read()
        return {"qpos": np.concatenate(qpos), "qvel": np.concatenate(qvel),
                "effort": np.concatenate(effort), "images": images, "env_state": np.zeros(0)}

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Bring the followers to the start pose with open grippers and start the robot.FPS
        timer. ``seed`` and ``options`` are accepted for the interface and unused: the
        real scene is set by hand."""
        with stop_safely(self.followers):
            if not self._opened:
                ceremony.opening([], self.followers, self.current_limit)
                self._opened = True
            else:
                for g in self.followers:
                    g.set_watchdog(False)
                start = np.array([*START_ARM_POSE, np.nan])
                ceremony.move(self.followers, [start] * len(self.followers), ceremony.START_MOVE_S)
            ceremony.end_episode([], self.followers)  # grippers open
            for g in self.followers:
                g.set_watchdog(True)
            self._loop = DeadlineLoop()
            self._ticks = iter(self._loop)
            next(self._ticks)
            self._t = 0
            obs = self._observe()
        return obs, {"is_success": False, "max_reward": 0, "reward": 0}

    def step(self, action: np.ndarray):
        """Send a (14,) action (joint targets, grippers normalized), wait for the next
        slot, observe."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (ACTION_DIM,):
            raise ValueError(f"RealEnv.step needs a ({ACTION_DIM},) action, got shape {action.shape}")
        if self._ticks is None:
            raise RuntimeError("RealEnv.step before reset(); call env.reset() first")
        with stop_safely(self.followers):
            goals = []
            for k, g in enumerate(self.followers):
                goal = action[7 * k : 7 * k + 7].copy()
                goal[6] = g.arm.spec.gripper_joint.unnormalize(goal[6])
                goals.append(goal)
            self._threads.map(lambda gg: gg[0].command(gg[1]), list(zip(self.followers, goals)))
            next(self._ticks)
            obs = self._observe()
        self._t += 1
        info = {"is_success": False, "max_reward": 0, "reward": 0}
        return obs, 0.0, False, self._t >= self.episode_len, info

    def close(self) -> None:
        """Followers to the rest pose, watchdog cleared, buses and cameras released."""
        try:
            if self._opened:
                with stop_safely(self.followers):
                    ceremony.closing([], self.followers)
        finally:
            self._threads.close()
            if self._on_close is not None:
                self._on_close()
                self._on_close = None


def make_real_env(rig_path: str | Path | RigConfig, cameras=REAL_CAMERAS, height: int = 480,
                  width: int = 640, episode_len: int = 400, task: str = "real") -> RealEnv:
    """Open a rig's followers and cameras as an env (docs/ARCHITECTURE.md "Env").

    Args:
        rig_path: rig file (or an already loaded RigConfig).
        cameras: camera names, all listed in the rig's [cameras].
        height, width: image size of the observation.
        episode_len: steps per episode.
        task: reported as ``env.task_name``.

    Raises:
        RigError, ValueError: the rig lacks the followers or a camera.
        ConnectionError: a follower motor does not answer.
    """
    rig = rig_path if isinstance(rig_path, RigConfig) else load_rig(rig_path)
    specs = list(rig.pair("follower"))
    group = rig_cameras(rig.cameras, tuple(cameras), rig.safety.camera_stale_ms / 1e3, height, width,
                        rig.camera_settings)
    stack = contextlib.ExitStack()
    try:
        arms = stack.enter_context(open_arms(specs, safety=rig.safety))
        group.start()
        stack.callback(group.stop)
    except BaseException:
        stack.close()
        raise
    followers = [GuardedArm(a, rig.safety) for a in arms]
    return RealEnv(followers, group, rig.safety.gripper_current_limit, episode_len, task, stack.close)
