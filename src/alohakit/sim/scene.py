"""Compose the simulated ALOHA models with ``mujoco.MjSpec`` from gym-aloha's MJCF files.

The joint-control model is compiled exactly as shipped, so that it is the standard ViperX
model users compare against. The mocap (end-effector) model, used only to generate the
scripted demonstrations, gets the physics fix below at load time (without it the public
scripted policy fails on current MuJoCo); its joint trajectory is then replayed in the
unmodified joint model, and that replay is what gets recorded.
"""

from __future__ import annotations

import mujoco

from alohakit.sim.assets import model_path
from alohakit.sim.suite import CONTROLS, task_info

# Weld impedance of the two mocap-to-gripper welds (the one physics fix). MuJoCo solves all
# constraints together and regularizes one of impedance d by (1 - d) / d times its effective
# inverse mass (MuJoCo docs, Computation, "Soft constraints"), so where constraints conflict
# the softer one gives way. gym-aloha ships the welds at d = 0.25 (solimp "0.25 0.25 0.001"
# in gym_aloha/assets/bimanual_viperx_end_effector_*.xml), about 30x softer than the
# frictionloss rows of the arm joints (default d = 0.9..0.95), and every arm joint has a
# large frictionloss (30-60 N m). Dragged through those rows, the weld loses: the gripper
# trails its target in position and angle, comes down on the cube with one finger and
# knocks it away. At d = 0.99 the weld dominates the friction rows and the scripted
# episodes succeed after the joint-space replay (the README has the success rates;
# benchmarks/bench_scripted_success.py measures them). Only the mocap model gets this; the
# joint-space model, whose replay is recorded, stays as shipped.
MOCAP_WELD_SOLIMP = (0.99, 0.99, 0.001, 0.5, 2.0)


def load_spec(task: str, control: str) -> mujoco.MjSpec:
    """The MjSpec of ``task`` under ``control`` ("joint" | "mocap"), the mocap fix applied."""
    if control not in CONTROLS:
        raise ValueError(f"unknown control {control!r}; valid controls: {', '.join(CONTROLS)}")
    spec = mujoco.MjSpec.from_file(str(model_path(task_info(task).model_files[control])))
    if control == "mocap":
        _fix_mocap_physics(spec)
    return spec


def load_model(task: str, control: str) -> mujoco.MjModel:
    """The compiled model of ``task`` under ``control``."""
    return load_spec(task, control).compile()


def _fix_mocap_physics(spec: mujoco.MjSpec) -> None:
    """Edits that make the scripted mocap rollouts succeed on MuJoCo 3 (see the constants)."""
    welds = [eq for eq in spec.equalities if eq.type == mujoco.mjtEq.mjEQ_WELD]
    if len(welds) != 2:
        raise RuntimeError(
            f"expected the 2 mocap welds in the end-effector model, found {len(welds)}"
        )
    for weld in welds:
        weld.solimp = MOCAP_WELD_SOLIMP
