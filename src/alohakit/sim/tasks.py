"""The two simulated tasks: object randomization, env_state and the four reward stages
(the ranges of tonyzhaozh/act ``utils.py``, sample_box_pose and sample_insertion_pose; the
stages of its ``sim_env.py``, get_reward, which gym-aloha's ``gym_aloha/tasks/sim.py`` copies).

A task is bound to a compiled model (it resolves its bodies and geoms by name once) and
reads or writes only the objects' free joints; the robot is the env's business.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

#: Object position ranges (low xyz, high xyz), uniform; orientation is always identity.
CUBE_RANGE = ((0.0, 0.4, 0.05), (0.2, 0.6, 0.05))
PEG_RANGE = ((0.1, 0.4, 0.05), (0.2, 0.6, 0.05))
SOCKET_RANGE = ((-0.2, 0.4, 0.05), (-0.1, 0.6, 0.05))
IDENTITY_QUAT = (1.0, 0.0, 0.0, 0.0)

# Finger geoms the reward looks at: one finger per gripper, as in ``sim_env.py``'s get_reward.
_LEFT_FINGER = "vx300s_left/10_left_gripper_finger"
_RIGHT_FINGER = "vx300s_right/10_right_gripper_finger"
_SOCKET_WALLS = ("socket-1", "socket-2", "socket-3", "socket-4")


@dataclass(frozen=True)
class ObjectSpec:
    """One free-floating object: its free joint and its sampling range."""

    joint: str
    low: tuple[float, float, float]
    high: tuple[float, float, float]


class Task:
    """Base of the sim tasks; subclasses set ``name``, ``objects`` and ``stage``."""

    name: str
    objects: tuple[ObjectSpec, ...]

    def __init__(self, model: mujoco.MjModel) -> None:
        self._model = model
        self._qpos_addr = []
        for obj in self.objects:
            joint = model.joint(obj.joint)
            if joint.type[0] != mujoco.mjtJoint.mjJNT_FREE:
                raise ValueError(f"{self.name}: joint {obj.joint!r} is not a free joint")
            self._qpos_addr.append(int(joint.qposadr[0]))
        self._table = model.geom("table").id

    @property
    def state_dim(self) -> int:
        return 7 * len(self.objects)

    def sample_object_pose(self, rng: np.random.Generator) -> np.ndarray:
        """(S,) object poses drawn uniformly from the ranges: per object xyz, quat wxyz."""
        poses = [rng.uniform(obj.low, obj.high) for obj in self.objects]  # xyz per object
        return np.concatenate([np.concatenate([xyz, IDENTITY_QUAT]) for xyz in poses])

    def set_object_pose(self, data: mujoco.MjData, pose: np.ndarray) -> None:
        """Writes (S,) poses (env_state layout) into ``data.qpos``; zeroes their velocity."""
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (self.state_dim,) or not np.all(np.isfinite(pose)):
            raise ValueError(
                f"{self.name}: object_pose must be {self.state_dim} finite numbers "
                f"(per object xyz + quat wxyz, as in env_state), got shape {pose.shape}"
            )
        for i, addr in enumerate(self._qpos_addr):
            xyz, quat = pose[7 * i : 7 * i + 3], pose[7 * i + 3 : 7 * i + 7]
            norm = np.linalg.norm(quat)
            if norm < 1e-9:
                raise ValueError(
                    f"{self.name}: object {i} quaternion is zero; use wxyz, e.g. 1 0 0 0"
                )
            data.qpos[addr : addr + 3] = xyz
            data.qpos[addr + 3 : addr + 7] = quat / norm
        for obj in self.objects:
            dofadr = int(self._model.joint(obj.joint).dofadr[0])
            data.qvel[dofadr : dofadr + 6] = 0.0

    def env_state(self, data: mujoco.MjData) -> np.ndarray:
        """(S,) current object poses."""
        return np.concatenate([data.qpos[a : a + 7] for a in self._qpos_addr])

    def reward(self, data: mujoco.MjData) -> int:
        """Reward stage 0..4 of the current contacts (``data`` must be forwarded)."""
        geoms = data.contact.geom[: data.ncon]  # (ncon, 2)
        pairs = {(min(a, b), max(a, b)) for a, b in geoms.tolist()}
        return self.stage(pairs)

    def _ids(self, *names: str) -> tuple[int, ...]:
        return tuple(self._model.geom(n).id for n in names)

    @staticmethod
    def _touch(pairs: set, group_a: tuple[int, ...], group_b: tuple[int, ...]) -> bool:
        return any((min(a, b), max(a, b)) in pairs for a in group_a for b in group_b)

    def stage(self, pairs: set) -> int:  # pragma: no cover - abstract
        raise NotImplementedError


class TransferCube(Task):
    """Right arm picks the cube, hands it to the left arm in mid-air."""

    name = "transfer_cube"
    objects = (ObjectSpec("red_box_joint", *CUBE_RANGE),)

    def __init__(self, model: mujoco.MjModel) -> None:
        super().__init__(model)
        self._cube = self._ids("red_box")
        self._left, self._right = self._ids(_LEFT_FINGER), self._ids(_RIGHT_FINGER)

    def stage(self, pairs: set) -> int:
        right = self._touch(pairs, self._cube, self._right)
        left = self._touch(pairs, self._cube, self._left)
        on_table = self._touch(pairs, self._cube, (self._table,))
        # Later stages override earlier ones, in get_reward's order.
        reward = 0
        if right:
            reward = 1
        if right and not on_table:
            reward = 2
        if left:
            reward = 3
        if left and not on_table:
            reward = 4
        return reward


class Insertion(Task):
    """Left arm grasps the socket, right arm the peg; the peg goes into the socket."""

    name = "insertion"
    objects = (
        ObjectSpec("red_peg_joint", *PEG_RANGE),
        ObjectSpec("blue_socket_joint", *SOCKET_RANGE),
    )

    def __init__(self, model: mujoco.MjModel) -> None:
        super().__init__(model)
        self._peg, self._pin = self._ids("red_peg"), self._ids("pin")
        self._socket = self._ids(*_SOCKET_WALLS)
        self._left, self._right = self._ids(_LEFT_FINGER), self._ids(_RIGHT_FINGER)

    def stage(self, pairs: set) -> int:
        table = (self._table,)
        left = self._touch(pairs, self._socket, self._left)
        right = self._touch(pairs, self._peg, self._right)
        on_table = self._touch(pairs, self._peg, table) or self._touch(pairs, self._socket, table)
        lifted = not on_table
        reward = 0
        if left and right:
            reward = 1
        if left and right and lifted:
            reward = 2
        if self._touch(pairs, self._peg, self._socket) and lifted:
            reward = 3
        if self._touch(pairs, self._peg, self._pin):
            reward = 4
        return reward

