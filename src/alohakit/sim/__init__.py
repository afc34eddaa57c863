"""The simulated ALOHA on the official MuJoCo bindings.

``make_env(SimSpec(task, ...), control=...)`` builds the gymnasium env; the ids below are
registered with gymnasium on import (``gym.make(id, cameras=..., height=...)`` takes the
SimSpec fields as keywords).
"""

from __future__ import annotations

import os

from alohakit.sim.llvm_order import load_triton_before_mesa

# With MUJOCO_GL=osmesa, importing mujoco (alohakit.sim.env does) loads Mesa at once, so
# triton goes first here rather than at the first GL context (llvm_order says why).
if os.environ.get("MUJOCO_GL", "").strip().lower() == "osmesa":
    load_triton_before_mesa()

import gymnasium as gym  # noqa: E402 - after the load order above

from alohakit.sim.env import AlohaSimEnv  # noqa: E402
from alohakit.sim.spec import SIM_CAMERAS, FieldError, SimSpec  # noqa: E402
from alohakit.sim.suite import SUITE, TASK_NAMES, task_info  # noqa: E402

__all__ = ["AlohaSimEnv", "make_env", "ENV_IDS", "FieldError", "SIM_CAMERAS", "SimSpec", "SUITE", "TASK_NAMES",
           "task_info"]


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


def _make_registered(task: str, control: str, **spec_fields) -> AlohaSimEnv:
    """gymnasium's entry point: keywords in, one SimSpec to the env."""
    return AlohaSimEnv(SimSpec(task, **spec_fields), control)


for _env_id, (_task, _control) in ENV_IDS.items():
    if _env_id not in gym.registry:
        # No max_episode_steps: the env truncates itself at the spec's episode_len.
        # The passive checker rejects the empty images Dict of cameras=() (physics only),
        # which the contract allows.
        gym.register(_env_id, entry_point=_make_registered, kwargs={"task": _task, "control": _control},
                     disable_env_checker=True)
