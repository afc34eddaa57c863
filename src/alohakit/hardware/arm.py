"""One arm over its motor bus: ticks <-> radians, state reads and goal writes.

Only the master motor of each joint is addressed: a shadow motor has Secondary_ID set to
its master and follows every write to it (Secondary ID, https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/#secondary-shadow-id12;
the shadows are the Interbotix motor configs' shoulder_shadow and elbow_shadow,
interbotix_ros_manipulators .../interbotix_xsarm_control/config/vx300s.yaml and wx250s.yaml). One cycle costs
one sync read (all seven joints' current, velocity and position at once for a follower,
positions only for a leader, whose XL430 motors have no current sensor) and one sync
write of the seven goals.
"""

from __future__ import annotations

import contextlib
import logging
import math
from dataclasses import dataclass

import numpy as np

from alohakit.hardware.dynamixel.bus import DynamixelBus
from alohakit.hardware.dynamixel.errors import MotorCommError, describe_hardware_error
from alohakit.hardware.dynamixel.registers import CONTROL_TABLES, MODEL_NAMES, OperatingMode
from alohakit.hardware.rig import JOINTS, ArmSpec, SafetyConfig

log = logging.getLogger(__name__)


class MotorFaultError(RuntimeError):
    """Motors report a hardware error at open; the message lists them."""

TICKS_PER_TURN = 4096
CENTER_TICK = 2048  # 0 rad: the middle of 0..4095 (https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/#present-position132)
RAD_PER_TICK = 2 * math.pi / TICKS_PER_TURN
RAD_S_PER_VELOCITY_UNIT = 0.229 * 2 * math.pi / 60  # 0.229 rpm per unit
MA_PER_CURRENT_UNIT = 2.69


def ticks_to_radians(ticks, direction, offset):
    """Present_Position ticks -> joint angle (rad): ``direction * (ticks - 2048) * 2 pi /
    4096 + offset``. Arrays broadcast."""
    return direction * (np.asarray(ticks) - CENTER_TICK) * RAD_PER_TICK + offset


def radians_to_ticks(angle, direction, offset):
    """Joint angle (rad) -> Goal_Position ticks, the inverse of ``ticks_to_radians``
    (rounded to the nearest tick)."""
    ticks = np.rint((np.asarray(angle) - offset) / (direction * RAD_PER_TICK)) + CENTER_TICK
    return ticks.astype(np.int64)


@dataclass(frozen=True)
class ArmState:
    """One read of an arm's seven joints, in JOINTS order.

    Attributes:
        position: (7,) joint angles (rad).
        velocity: (7,) joint velocities (rad/s); zeros for a leader (not read).
        current: (7,) motor currents (mA); zeros for a leader (not read).
    """

    position: np.ndarray
    velocity: np.ndarray
    current: np.ndarray


class Arm:
    """An arm's seven joints on an open bus.

    Args:
        spec: the arm's rig entry.
        bus: an open DynamixelBus on ``spec.port``.
    """

    def __init__(self, spec: ArmSpec, bus: DynamixelBus):
        self.spec, self.bus = spec, bus
        self.ids = list(spec.master_ids)  # (7,)
        self.direction = np.array([j.direction for j in spec.joints], dtype=np.float64)  # (7,)
        self.offset = np.array([j.offset for j in spec.joints], dtype=np.float64)  # (7,)

    @property
    def name(self) -> str:
        return self.spec.name

    def read_positions(self) -> np.ndarray:
        """(7,) joint angles (rad), one sync read."""
        ticks = self.bus.sync_read(self.ids, "Present_Position")
        return ticks_to_radians(ticks, self.direction, self.offset)

    def read_state(self) -> ArmState:
        """Position, velocity and current of the seven joints in one sync read (follower
        arms; a leader has no current sensor and is read with ``read_positions``)."""
        raw = self.bus.sync_read_span(self.ids, "Present_Current", "Present_Position")
        return ArmState(
            position=ticks_to_radians(raw["Present_Position"], self.direction, self.offset),
            velocity=self.direction * raw["Present_Velocity"] * RAD_S_PER_VELOCITY_UNIT,
            current=self.direction * raw["Present_Current"] * MA_PER_CURRENT_UNIT,
        )

    def write_goals(self, angles: np.ndarray) -> None:
        """(7,) joint angles (rad) -> Goal_Position of every joint, one sync write."""
        self.bus.sync_write(self.ids, "Goal_Position", radians_to_ticks(angles, self.direction, self.offset))

    def write(self, joints: tuple[str, ...], register: str, value: int) -> None:
        """Write one register of the named joints' master motors (with reply)."""
        for joint in joints:
            self.bus.write(self.spec.joint(joint).master_id, register, int(value))

    def torque(self, on: bool, joints: tuple[str, ...] = JOINTS) -> None:
        self.write(joints, "Torque_Enable", int(on))

    def set_mode(self, mode: OperatingMode, joints: tuple[str, ...]) -> None:
        """Operating_Mode is EEPROM: the caller turns torque off first."""
        self.write(joints, "Operating_Mode", int(mode))

    # One arm's half of the 14-d observation (the original aloha's aloha_scripts/real_env.py,
    # get_qpos; alohakit.robot): six joint angles, then the gripper as a normalized finger position (0 closed, 1 open).

    def gripper_normalized(self, gripper_angle: float) -> float:
        """Gripper joint angle -> normalized finger position. The finger position comes
        from the joint angle by the linear map through the two calibration points."""
        spec = self.spec
        finger = spec.gripper_position.unnormalize(spec.gripper_joint.normalize(gripper_angle))
        return float(spec.gripper_position.normalize(finger))

    def observe(self, state: ArmState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """An arm state -> its (7,) qpos, qvel and effort slices of the 14-d layout; the
        gripper velocity is normalized by the joint span like the sim's."""
        qpos = state.position.copy()
        qpos[6] = self.gripper_normalized(state.position[6])
        qvel = state.velocity.copy()
        qvel[6] = state.velocity[6] / self.spec.gripper_joint.span
        return qpos, qvel, state.current.copy()

    def check_motors(self) -> list[str]:
        """Ping every motor of the arm (shadows too) and compare the models with the rig.
        Another X series model with the same control table (XM430-W350 for XM540-W270, XC430-W150
        for XL430-W250) is logged as a warning naming the rig line to change, and returned.

        Raises:
            ConnectionError: a motor does not answer.
            ValueError: a motor is a model whose control table differs from the rig's.
        """
        expected = self.spec.motor_models
        found, missing = {}, []
        for motor_id in sorted(expected):  # pings: fast when all answer, unlike a broadcast scan
            try:
                found[motor_id] = self.bus.ping(motor_id)
            except MotorCommError:
                missing.append(motor_id)
        if missing:
            raise ConnectionError(
                f"arm {self.name} on {self.spec.port}: motors {missing} do not answer; check "
                f"power and cables, or the IDs under [arms.{self.name}.joints] in the rig file")
        warnings = []
        for motor_id, number in found.items():
            model = MODEL_NAMES.get(number, f"model number {number}")
            if model == expected[motor_id]:
                continue
            joint = next(j for j in self.spec.joints if motor_id in j.ids)
            line = (f"under [arms.{self.name}.joints] change the line '{joint.name} = {{ ids = {list(joint.ids)}, "
                    f"model = \"{joint.model}\", ... }}' to model = \"{model}\"")
            if CONTROL_TABLES.get(model) is not CONTROL_TABLES[expected[motor_id]]:
                raise ValueError(f"arm {self.name} on {self.spec.port}: motor {motor_id} ({joint.name}) is a "
                                 f"{model}, the rig file says {expected[motor_id]}; {line}")
            warnings.append(f"arm {self.name}: motor {motor_id} ({joint.name}) is a {model}, the rig file "
                            f"says {expected[motor_id]} (same control table, going on); {line}")
            log.warning("%s", warnings[-1])
        return warnings


def check_hardware_errors(arm: Arm, reboot: bool = False, say=print) -> None:
    """Read every motor's Hardware_Error_Status, shadows included (a faulted motor has its
    torque off: https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/#hardware-error-status70);
    reboot the faulted ones with ``reboot``, else refuse.

    Raises:
        MotorFaultError: motors report a hardware error (without ``reboot``).
    """
    faulted = {i: b for i in sorted(arm.spec.motor_models) if (b := arm.bus.hardware_error(i))}
    if not faulted:
        return
    joint = {i: j.name for j in arm.spec.joints for i in j.ids}
    listed = "; ".join(f"motor {i} ({joint[i]}) {describe_hardware_error(b)}" for i, b in faulted.items())
    if not reboot:
        raise MotorFaultError(f"arm {arm.name} on {arm.spec.port}: {listed}; their torque is off until they "
                              f"reboot: add --reboot-faulted (support the arm)")
    for motor_id in faulted:
        arm.bus.reboot(motor_id)
    say(f"arm {arm.name}: rebooted {listed}")


@contextlib.contextmanager
def open_arms(specs: list[ArmSpec], check: bool = True, safety: SafetyConfig | None = None,
              fix: bool = False, say=print, reboot_faulted: bool = False, **bus_options):
    """Open one bus per arm (each arm has its own USB port) and yield the Arms.

    Args:
        specs: the arms to open.
        check: ping every motor and compare the models with the rig, then read every
            motor's stored registers and compare them with the rig's table
            (hardware/stored_config.py); the arm's joint limits are narrowed to the motors'
            own position limits.
        safety: the rig's safety settings (the follower gripper's Current_Limit).
        fix: write the stored registers that differ instead of refusing.
        reboot_faulted: reboot motors that report a hardware error instead of refusing
            (``check_hardware_errors``, with ``check``).
        say: where ``fix`` reports what it writes.
        bus_options: passed to DynamixelBus (timeout_ms, retries).

    Raises:
        StoredConfigError: a motor's stored registers differ (without ``fix``).
    """
    from alohakit.hardware.stored_config import prepare_arm  # it builds on this module

    limit = (safety or SafetyConfig()).gripper_current_limit
    with contextlib.ExitStack() as stack:
        arms = []
        for spec in specs:
            bus = stack.enter_context(DynamixelBus(spec.port, baudrate=spec.baudrate, **bus_options))
            arm = Arm(spec, bus)
            if check:
                arm.check_motors()
                check_hardware_errors(arm, reboot_faulted, say)
                arm = Arm(prepare_arm(bus, spec, limit, fix, say), bus)
            arms.append(arm)
        yield arms
