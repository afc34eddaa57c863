"""Compose the simulated ALOHA models with ``mujoco.MjSpec`` from gym-aloha's MJCF files.

The joint-control model is compiled exactly as shipped, so that it is the standard ViperX
model users compare against. The mocap (end-effector) model, used only to generate the
scripted demonstrations, gets the physics fixes below at load time (REFERENCE section 1,
"Known break on current MuJoCo"); its joint trajectory is then replayed in the unmodified
joint model, and that replay is what gets recorded.
"""

from __future__ import annotations

import mujoco

from alohakit.sim.assets import model_path

# Weld impedance of the mocap-to-gripper welds. gym-aloha ships solimp "0.25 0.25 0.001":
# an impedance of 0.25 makes the weld soft (75% of each constraint violation is left to
# the reference spring), so on MuJoCo 3 the gripper sags and lags behind the mocap target
# by centimetres while it carries the arm's weight and the finger friction; the scripted
# grasps then miss or squeeze the object off-centre. 0.9..0.95 makes the weld track the
# target within millimetres (REFERENCE section 1: 30/30 transfers instead of 7/30).
MOCAP_WELD_SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)


def load_spec(task: str, control: str) -> mujoco.MjSpec:
    """The MjSpec of ``task`` under ``control`` ("joint" | "mocap"), fixes applied."""
    spec = mujoco.MjSpec.from_file(str(model_path(task, control)))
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
        raise RuntimeError(f"expected the 2 mocap welds in the end-effector model, found {len(welds)}")
    for weld in welds:
        weld.solimp = MOCAP_WELD_SOLIMP
