"""The simulated ALOHA as a gymnasium env: joint-position control (the recorded and
evaluated env) and mocap end-effector control (for the scripted demonstrations).

Contract: docs/ARCHITECTURE.md, "Env". Physics: 50 Hz control, 10 substeps of MuJoCo's
default 0.002 s (DT = 0.02 in tonyzhaozh/act ``constants.py`` and gym-aloha's
``gym_aloha/constants.py``).
"""

from __future__ import annotations

from collections.abc import Mapping

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from alohakit.robot import (
    ARM_JOINTS,
    ARMS,
    DT,
    FOLLOWER_GRIPPER_POSITION,
    MAX_REWARD,
    START_ARM_POSE,
    START_FINGER_POSITION,
    STATE_DIM,
)
from alohakit.sim.render import CameraRenderer, LazyImages
from alohakit.sim.scene import load_model
from alohakit.sim.spec import SimSpec
from alohakit.sim.suite import CONTROLS, task_info

MOCAP_ACTION_DIM = 16  # per arm xyz (3), quat wxyz (4), gripper normalized (1); left first

#: MuJoCo's warnings for a diverged state (NaN, Inf or above mjMAXVAL in qpos, qvel or qacc);
#: on each, mj_step resets mjData to the model's default state unless auto-reset is
#: disabled (MuJoCo docs, "mjtWarning" and "mjtDisableBit: mjDSBL_AUTORESET").
DIVERGENCE_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                       mujoco.mjtWarning.mjWARN_BADQACC)


def clear_divergence(data: mujoco.MjData) -> None:
    """Zero the divergence warnings' counters, so that `diverged` reports the next step alone."""
    for warning in DIVERGENCE_WARNINGS:
        data.warning[warning].number = 0


def diverged(data: mujoco.MjData) -> bool:
    """Whether MuJoCo flagged (and, auto-resetting, reset) a diverged state since `clear_divergence`."""
    return any(data.warning[warning].number for warning in DIVERGENCE_WARNINGS)


class _Robot:
    """Named access to the two arms' joints, finger actuators and mocap bodies."""

    def __init__(self, model: mujoco.MjModel) -> None:
        def qadr(name):
            return int(model.joint(name).qposadr[0])

        def dadr(name):
            return int(model.joint(name).dofadr[0])

        arm_joints = [f"vx300s_{arm}/{j}" for arm in ARMS for j in ARM_JOINTS]  # 12
        sides = ("left_finger", "right_finger")
        fingers = [f"vx300s_{arm}/{f}" for arm in ARMS for f in sides]  # 4
        self.arm_qpos = np.array([qadr(n) for n in arm_joints])
        self.arm_dof = np.array([dadr(n) for n in arm_joints])
        self.finger_qpos = np.array([qadr(n) for n in fingers])
        # The observed gripper is each arm's "left_finger", the first finger joint that
        # tonyzhaozh/act ``sim_env.py`` (get_qpos) reads.
        self.gripper_qpos = self.finger_qpos[[0, 2]]
        self.gripper_dof = np.array([dadr(fingers[0]), dadr(fingers[2])])
        joint_to_actuator = {
            int(model.actuator_trnid[i, 0]): i
            for i in range(model.nu)
            if model.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
        }
        self.finger_act = np.array([joint_to_actuator[model.joint(n).id] for n in fingers])
        self.arm_act = np.array([joint_to_actuator.get(model.joint(n).id, -1) for n in arm_joints])
        self.gripper_bodies = [model.body(f"vx300s_{arm}/gripper_link").id for arm in ARMS]

    def set_start_pose(self, data: mujoco.MjData) -> None:
        data.qpos[self.arm_qpos] = np.tile(START_ARM_POSE, 2)
        data.qpos[self.finger_qpos] = np.tile([START_FINGER_POSITION, -START_FINGER_POSITION], 2)

    def qpos(self, data: mujoco.MjData) -> np.ndarray:
        """(14,) arm joints and normalized gripper, left arm first."""
        arm = data.qpos[self.arm_qpos].reshape(2, 6)
        grip = FOLLOWER_GRIPPER_POSITION.normalize(data.qpos[self.gripper_qpos]).reshape(2, 1)
        return np.concatenate([arm, grip], axis=1).reshape(STATE_DIM)

    def qvel(self, data: mujoco.MjData) -> np.ndarray:
        """(14,) arm joint velocities and gripper velocity / (OPEN - CLOSE)."""
        arm = data.qvel[self.arm_dof].reshape(2, 6)
        grip = (data.qvel[self.gripper_dof] / FOLLOWER_GRIPPER_POSITION.span).reshape(2, 1)
        return np.concatenate([arm, grip], axis=1).reshape(STATE_DIM)

    def set_gripper_ctrl(self, data: mujoco.MjData, normalized: np.ndarray) -> None:
        """Both fingers of each arm to the normalized gripper command, as (+g, -g)."""
        g = FOLLOWER_GRIPPER_POSITION.unnormalize(np.asarray(normalized, dtype=np.float64))  # (2,)
        data.ctrl[self.finger_act] = np.stack([g, -g], axis=1).reshape(4)


class AlohaSimEnv(gym.Env):
    """The simulated bimanual ALOHA on one task (use :func:`alohakit.sim.make_env`).

    Args:
        spec: the task, cameras, image size, render mode and episode length.
        control: "joint" (14-d absolute joint targets, normalized grippers) or "mocap"
            (16-d end-effector poses and grippers).
        lazy_images: obs["images"] a `LazyImages`, rendered when first read before the next
            step or reset (evaluation: a chunked policy reads them every k-th step), instead
            of a dict rendered at every step.
    """

    metadata = {"render_modes": [], "render_fps": round(1 / DT)}

    def __init__(self, spec: SimSpec, control: str = "joint", lazy_images: bool = False) -> None:
        super().__init__()
        if not isinstance(spec, SimSpec):
            raise ValueError(f"make_env takes a SimSpec, e.g. SimSpec('transfer_cube'), got {spec!r}")
        if control not in CONTROLS:
            raise ValueError(f"unknown control {control!r}; valid controls: {', '.join(CONTROLS)}")
        self.sim_spec = spec  # (gym.Env.spec is gymnasium's registration record)
        self.task_name = task = spec.task
        self.control = control
        self.cameras = spec.cameras
        self.dt = DT
        self.max_reward = MAX_REWARD
        self.episode_len = spec.episode_len
        height, width = spec.height, spec.width
        self.model = load_model(task, control)
        self.data = mujoco.MjData(self.model)
        self._n_substeps = round(DT / self.model.opt.timestep)  # 10 with the default 0.002 s
        self._task = task_info(task).task_class(self.model)
        self._robot = _Robot(self.model)
        self._renderer = None
        self._lazy_images = lazy_images
        self._state_id = 0  # counts the states observations are taken of (each reset and step)
        if self.cameras:
            self._renderer = CameraRenderer(self.model, self.cameras, height, width, spec.render)
        if control == "mocap":
            self._mocap_ids = [int(self.model.body(f"mocap_{arm}").mocapid[0]) for arm in ARMS]
            self._weld_ids = self._find_welds()
        self._steps = 0
        self._max_stage = 0
        self._unstable_steps = 0
        self._was_reset = False
        self.observation_space = spaces.Dict(
            {
                "qpos": spaces.Box(-np.inf, np.inf, (STATE_DIM,), np.float64),
                "qvel": spaces.Box(-np.inf, np.inf, (STATE_DIM,), np.float64),
                "images": spaces.Dict(
                    {c: spaces.Box(0, 255, (height, width, 3), np.uint8) for c in self.cameras}
                ),
                "env_state": spaces.Box(-np.inf, np.inf, (self._task.state_dim,), np.float64),
            }
        )
        self.action_space = self._make_action_space()

    # ----------------------------------------------------------------------------- spaces
    def _make_action_space(self) -> spaces.Box:
        if self.control == "joint":
            ranges = self.model.actuator_ctrlrange[self._robot.arm_act].reshape(2, 6, 2)
            grip = np.tile([0.0, 1.0], (2, 1, 1))  # normalized: 0 closed, 1 open
            bounds = np.concatenate([ranges, grip], axis=1).reshape(STATE_DIM, 2)
        else:
            per_arm = [(-1.0, 1.0)] * 3 + [(-1.0, 1.0)] * 4 + [(0.0, 1.0)]
            bounds = np.array(per_arm * 2)
        return spaces.Box(bounds[:, 0], bounds[:, 1], dtype=np.float64)

    def _find_welds(self) -> list[int]:
        """Equality ids of the left and right mocap welds."""
        welds = []
        for arm in ARMS:
            mocap_body = self.model.body(f"mocap_{arm}").id
            for i in range(self.model.neq):
                is_weld = self.model.eq_type[i] == mujoco.mjtEq.mjEQ_WELD
                if is_weld and self.model.eq_obj1id[i] == mocap_body:
                    welds.append(i)
                    break
            else:
                raise RuntimeError(f"mocap model has no weld on mocap_{arm}")
        return welds

    # ------------------------------------------------------------------------------ loop
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"object_pose"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; valid: 'object_pose'")
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self._robot.set_start_pose(d)
        pose = options.get("object_pose")
        if pose is None:
            pose = self._task.sample_object_pose(self.np_random)
        self._task.set_object_pose(d, pose)
        if self.control == "joint":
            d.ctrl[self._robot.arm_act] = d.qpos[self._robot.arm_qpos]
            d.ctrl[self._robot.finger_act] = d.qpos[self._robot.finger_qpos]
        else:
            mujoco.mj_kinematics(m, d)
            pos, quat = self._mocap_targets_at_rest()
            d.mocap_pos[self._mocap_ids], d.mocap_quat[self._mocap_ids] = pos, quat
            # Grippers start closed in the mocap env (as in the public scripted pipeline).
            self._robot.set_gripper_ctrl(d, np.zeros(2))
        mujoco.mj_forward(m, d)
        self._steps = 0
        self._unstable_steps = 0
        self._was_reset = True
        stage = self._task.reward(d)
        self._max_stage = stage
        return self._observation(), self._info(stage)

    def step(self, action):
        if not self._was_reset:
            raise RuntimeError(f"{self.task_name} env: call reset() before the first step()")
        action = np.asarray(action, dtype=np.float64)
        expected = STATE_DIM if self.control == "joint" else MOCAP_ACTION_DIM
        if action.shape != (expected,) or not np.all(np.isfinite(action)):
            raise ValueError(
                f"{self.control} env action must be {expected} finite numbers, "
                f"got shape {action.shape}"
            )
        if self.control == "joint":
            a = action.reshape(2, 7)
            self.data.ctrl[self._robot.arm_act] = a[:, :6].reshape(12)
            self._robot.set_gripper_ctrl(self.data, a[:, 6])
        else:
            self._apply_mocap(action.reshape(2, 8))
        m, d = self.model, self.data
        clear_divergence(d)
        # mj_step2 + mj_step(n - 1) + mj_step1 is n full steps, and leaves positions,
        # contacts and sensors computed for the final state (what the reward reads) without
        # computing them twice.
        mujoco.mj_step2(m, d)
        mujoco.mj_step(m, d, self._n_substeps - 1)
        mujoco.mj_step1(m, d)
        self._steps += 1
        self._unstable_steps += diverged(d)
        # Once MuJoCo has reset a diverged state, the objects and arms are where the model
        # file puts them, not where the episode brought them: no stage reached from there
        # is the policy's, so the rest of the episode earns nothing.
        stage = 0 if self._unstable_steps else self._task.reward(d)
        self._max_stage = max(self._max_stage, stage)
        truncated = self._steps >= self.episode_len
        return self._observation(), stage, False, truncated, self._info(stage)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ---------------------------------------------------------------------------- helpers
    def _observation(self) -> dict:
        d = self.data
        return {
            "qpos": self._robot.qpos(d),
            "qvel": self._robot.qvel(d),
            "images": self._images(),
            "env_state": self._task.env_state(d),
        }

    def _images(self) -> Mapping[str, np.ndarray]:
        self._state_id += 1
        if self._renderer is None:
            return {}
        if not self._lazy_images:
            return self._renderer.render(self.data)
        state = self._state_id
        return LazyImages(self._renderer, self.data, lambda: self._state_id == state and self._renderer is not None)

    def _info(self, stage: int) -> dict:
        return {
            "is_success": self._max_stage == MAX_REWARD,
            "max_reward": self._max_stage,
            "reward": stage,
            "unstable_steps": self._unstable_steps,
        }

    def _apply_mocap(self, a: np.ndarray) -> None:
        """a: (2, 8) per arm xyz, quat wxyz, gripper normalized."""
        quat = a[:, 3:7]
        norm = np.linalg.norm(quat, axis=1, keepdims=True)
        if np.any(norm < 1e-9):
            raise ValueError("mocap action quaternion is zero; give wxyz, e.g. 1 0 0 0")
        self.data.mocap_pos[self._mocap_ids] = a[:, :3]
        self.data.mocap_quat[self._mocap_ids] = quat / norm
        self._robot.set_gripper_ctrl(self.data, a[:, 7])

    def _mocap_targets_at_rest(self) -> tuple[np.ndarray, np.ndarray]:
        """(2, 3) positions and (2, 4) quats that satisfy each weld at the current pose
        (body positions computed), so that the first step does not jerk the arms."""
        m, d = self.model, self.data
        pos, quat = np.zeros((2, 3)), np.zeros((2, 4))
        for k, (eq, body) in enumerate(zip(self._weld_ids, self._robot.gripper_bodies)):
            # eq_data[3:6] / [6:10]: pose of the gripper in the mocap frame.
            rel_pos, rel_quat = m.eq_data[eq, 3:6], m.eq_data[eq, 6:10]
            inv = np.zeros(4)
            mujoco.mju_negQuat(inv, rel_quat)
            mujoco.mju_mulQuat(quat[k], d.xquat[body], inv)
            offset = np.zeros(3)
            mujoco.mju_rotVecQuat(offset, rel_pos, quat[k])
            pos[k] = d.xpos[body] - offset
        return pos, quat

    def mocap_pose(self) -> np.ndarray:
        """(2, 7) current mocap targets, per arm xyz + quat wxyz, left first (mocap env)."""
        if self.control != "mocap":
            raise ValueError("mocap_pose() exists only in the mocap env (control='mocap')")
        ids = self._mocap_ids
        return np.concatenate([self.data.mocap_pos[ids], self.data.mocap_quat[ids]], axis=1)
