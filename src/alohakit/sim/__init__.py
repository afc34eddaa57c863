"""The simulated ALOHA on the official MuJoCo bindings (REFERENCE section 1).

``make_env(task, control=...)`` builds the gymnasium env; the ids below are registered with
gymnasium on import.
"""

from __future__ import annotations

import gymnasium as gym

from alohakit.sim.env import AlohaSimEnv

__all__ = ["AlohaSimEnv", "make_env", "ENV_IDS"]


#: The env factory of the contract (docs/ARCHITECTURE.md, "Env"): the constructor itself,
#: so its signature and docstring are the single source.
make_env = AlohaSimEnv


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
