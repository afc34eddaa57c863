"""Sim teleoperation: real (or emulated) leader arms drive the simulated followers, with
a live view of a sim camera, recording sim episodes with human actions (how the paper
collected its human sim data: Zhao et al. 2023, "Learning Fine-Grained Bimanual
Manipulation with Low-Cost Hardware", section V, where the simulated tasks are described).

The loop is the real teleop's: the deadline timer at robot.FPS, the leader action (six
joints one to one, the gripper as the normalized leader angle, which the sim takes as its
normalized gripper command), the opening for the leaders alone, and the operator session
of real recording (session/episodes.py). Each episode records the sim
observation before every action, so replaying its actions from the same seed retraces it.

Live view (the machine may be headless): ``window`` opens MuJoCo's passive viewer on the
sim (needs a display); ``file`` rewrites a JPEG of the newest camera frame a few times a
second from a background thread (open it in an image viewer that reloads); ``none``.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np

from alohakit.data.episode import EpisodeBuilder
from alohakit.hardware.loop import DeadlineLoop
from alohakit.hardware.safety import GuardedArm
from alohakit.hardware.session.episodes import RecordResult, RecordSettings, Take, run_session
from alohakit.hardware.session.teleop import leader_action

log = logging.getLogger(__name__)

VIEWS = ("window", "file", "none")


class FileView:
    """Writes the newest frame to ``path`` (JPEG, replaced atomically) every ``period_s``
    from a background thread, so the control loop only hands over a reference."""

    def __init__(self, path: str | Path, period_s: float = 0.2):
        self.path, self.period_s = Path(path), period_s
        self._frame: np.ndarray | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="sim-view")
        self._thread.start()

    def show(self, images: dict[str, np.ndarray], env) -> None:
        self._frame = next(iter(images.values()), None)

    def _run(self) -> None:
        import cv2

        while not self._stop.wait(self.period_s):
            frame = self._frame
            if frame is None:
                continue
            tmp = self.path.with_name(f".{self.path.name}.tmp.jpg")
            cv2.imwrite(str(tmp), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
            os.replace(tmp, self.path)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


class WindowView:
    """MuJoCo's passive viewer on the env's model and data (needs a display)."""

    def __init__(self, env):
        import mujoco.viewer

        if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
            raise RuntimeError("the window view needs a display (DISPLAY is not set); "
                               "use --view file on a headless machine")
        self._viewer = mujoco.viewer.launch_passive(env.model, env.data)

    def show(self, images: dict[str, np.ndarray], env) -> None:
        self._viewer.sync()

    def close(self) -> None:
        self._viewer.close()


class NoView:
    def show(self, images, env) -> None:
        pass

    def close(self) -> None:
        pass


def make_view(kind: str, env, path: str | Path = "sim_view.jpg"):
    """The live view by name (VIEWS)."""
    if kind == "window":
        return WindowView(env)
    if kind == "file":
        return FileView(path)
    if kind == "none":
        return NoView()
    raise ValueError(f"view must be one of {VIEWS}, got {kind!r}")


def record_sim_episode(leaders: list[GuardedArm], env, steps: int, seed: int, view=None,
                       keys=None) -> Take:
    """Reset the sim with ``seed`` and let the leaders drive it for ``steps`` cycles (or
    until the key 's'). Returns the episode (sim, env_state, images of env.cameras)."""
    obs, info = env.reset(seed=seed)
    builder = EpisodeBuilder(sim=True)
    max_reward = int(info["max_reward"])
    loop = DeadlineLoop(cycles=steps)
    for _ in loop:
        a = np.concatenate([leader_action(g.arm.spec, g.read().position) for g in leaders])  # (14,)
        builder.add(obs["qpos"], obs["qvel"], a, images=obs["images"], env_state=obs["env_state"])
        obs, _, _, _, info = env.step(a)
        max_reward = max(max_reward, int(info["max_reward"]))
        if view is not None:
            view.show(obs["images"], env)
        if keys is not None and keys.poll() == "s":
            loop.stop()
    summary = loop.stats.summary()
    episode = builder.build({"task": env.task_name, "seed": int(seed), "max_reward": max_reward,
                             "success": bool(max_reward >= env.max_reward), "human": True,
                             "mean_rate_hz": round(summary.rate_hz, 3)})
    return Take(episode, summary, (f"task reward {max_reward}/{env.max_reward}",))


def sim_teleop_session(leaders: list[GuardedArm], env, settings: RecordSettings, first_seed: int = 0,
                       view=None, keys=None, record: bool = True,
                       say: Callable[[str], None] = log.info) -> RecordResult:
    """Human sim demonstrations in the operator session of session/episodes.py: per
    episode the leaders' opening (start pose, start gesture), one sim episode, the
    verdict; kept episodes are written. Without ``record`` it only teleoperates, episode
    after episode, until Ctrl-C.

    Episode i uses seed ``first_seed + i`` over all attempts, so every file's ``seed``
    attribute reproduces its object pose.

    Raises:
        SafeStop: Ctrl-C or a leader motor error; files already written are complete.
    """
    attempts = 0  # every attempt takes the next seed, a redo included

    def record_one(index: int) -> Take:
        nonlocal attempts
        attempts += 1
        return record_sim_episode(leaders, env, settings.steps, first_seed + attempts - 1, view, keys)

    def prompt(index: int, kept: int) -> str:
        return f"sim episode {index} (seed {first_seed + attempts}): close both leader grippers (or Enter) to start"

    return run_session(settings, leaders, [], 0, record_one, prompt, keys, record, say)
