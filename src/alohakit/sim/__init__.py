"""The simulated ALOHA on the official MuJoCo bindings (REFERENCE section 1).

``make_env(task, control=...)`` builds the gymnasium env; the ids below are registered with
gymnasium on import.
"""

from __future__ import annotations

import gymnasium as gym

from alohakit.sim.env import AlohaSimEnv

__all__ = ["AlohaSimEnv", "make_env", "ENV_IDS"]


def make_env(
    task: str,
    control: str = "joint",
    cameras: tuple[str, ...] = ("top",),
    height: int = 480,
    width: int = 640,
    render: str = "fast",
    episode_len: int = 400,
) -> AlohaSimEnv:
    """The simulated ALOHA env (contract in docs/ARCHITECTURE.md, "Env").

    Args:
        task: "transfer_cube" or "insertion".
        control: "joint" (14-d action) or "mocap" (16-d end-effector action).
        cameras: cameras to render each step, any of top, angle, front_close, left_wrist,
            right_wrist (also left_pillar, right_pillar); () renders nothing.
        height, width: image size in pixels.
        render: "fast" (no shadows, reflections or multisampling) or "stock".
        episode_len: steps until ``truncated``.
    """
    return AlohaSimEnv(task, control, cameras, height, width, render, episode_len)


#: gymnasium id -> (task, control).
ENV_IDS = {
    "alohakit/TransferCube-v0": ("transfer_cube", "joint"),
    "alohakit/Insertion-v0": ("insertion", "joint"),
    "alohakit/TransferCubeEE-v0": ("transfer_cube", "mocap"),
    "alohakit/InsertionEE-v0": ("insertion", "mocap"),
}

for _env_id, (_task, _control) in ENV_IDS.items():
    if _env_id not in gym.registry:
        # No max_episode_steps: the env truncates itself at episode_len (400 by default).
        # The passive checker rejects the empty images Dict of cameras=() (physics only),
        # which the contract allows.
        gym.register(_env_id, entry_point=make_env, kwargs={"task": _task, "control": _control},
                     disable_env_checker=True)
