"""An emulated rig: one motor-chain emulator per arm on its own pseudo-terminal, and a
puppeteer that moves the emulated leader arms the way an operator would, so teleop, record and eval --rig run without a robot.

The puppeteer watches the leaders' torque registers to follow the ceremony
(hardware/session/ceremony.py): while the leader grippers are released and the arms still held,
it opens and then closes both grippers (the start or keep gesture); once the arms are released it plays a leader
trajectory into the motors' positions (a scripted motion, or the actions of a recorded
episode); while the leaders hold torque it leaves them to their goals.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from alohakit.hardware.arm import radians_to_ticks
from alohakit.hardware.emulation.chain import MotorChainEmulator
from alohakit.hardware.rig import SYNTHETIC_CAMERA, ArmSpec, RigConfig
from alohakit.hardware.stored_config import expected_registers
from alohakit.robot import DT, START_ARM_POSE

log = logging.getLogger(__name__)

#: A leader trajectory: time since the leaders were released (s) -> (14,) leader action
#: (six joint angles and the normalized gripper per arm, left first).
Trajectory = Callable[[float], np.ndarray]
GESTURE_OPEN_CYCLES = 10
#: Presets of the motors' stored registers: "aloha" (the default) is what the rig expects, as
#: on a configured kit (hardware/stored_config.py's expected_registers, the follower gripper's
#: Current_Limit from the rig's safety settings); "factory" is every motor as delivered (a
#: replaced motor: Secondary_ID 255, Return_Delay_Time 250, Drive_Mode 0, limits 0..4095;
#: only ID and Baud_Rate set so the bus finds it), which teleop --fix or doctor then fix.
PRESETS = ("aloha", "factory")
#: Gravity on a follower with torque off: the shoulder and elbow sag at this rate (about 3
#: degrees per 100 ms) toward the angles where the arm lies on the table (rad).
GRAVITY_RAD_S = 0.5
TABLE_POSE = {"shoulder": 0.6, "elbow": 1.55}


def stored_registers(spec: ArmSpec, preset: str = "aloha",
                     gripper_current_limit: int | None = None) -> dict[int, dict[str, int]]:
    """Motor ID -> {register: value} an arm's motors hold at power-on under ``preset``
    (``gripper_current_limit``: the rig's ``safety.gripper_current_limit``, for "aloha")."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {PRESETS}")
    if preset == "aloha":
        return {i: dict(values) for i, values in expected_registers(spec, gripper_current_limit).items()}
    return {i: {"Secondary_ID": 255} for i in spec.motor_models}


def gravity_for(spec: ArmSpec) -> dict[int, tuple[float, float]]:
    """A follower's shoulder and elbow motors (shadows too) -> (ticks/s, resting tick)."""
    if spec.role != "follower":
        return {}
    out = {}
    for name, rest in TABLE_POSE.items():
        joint = spec.joint(name)
        floor = float(radians_to_ticks(rest, joint.direction, joint.offset))
        rate = GRAVITY_RAD_S / (2 * math.pi / 4096) * joint.direction
        out.update({i: (rate, floor) for i in joint.ids})
    return out


def emulator_for(spec: ArmSpec, preset: str = "aloha", stored: dict[int, dict[str, int]] | None = None,
                 gravity: bool = True, gripper_current_limit: int | None = None, **options) -> MotorChainEmulator:
    """The emulated chain of one arm: every motor of the rig entry with the stored
    registers of ``preset`` (and ``stored`` on top), a follower's shoulder and elbow
    falling under gravity when torque is off."""
    registers = stored_registers(spec, preset, gripper_current_limit)
    for motor_id, values in (stored or {}).items():
        registers.setdefault(motor_id, {}).update(values)
    return MotorChainEmulator(spec.motor_models, baudrate=spec.baudrate, stored=registers,
                              gravity=gravity_for(spec) if gravity else None, **options)


def scripted_trajectory(amplitude: float = 0.25, period_s: float = 4.0) -> Trajectory:
    """A smooth demonstration motion: every arm joint swings about the start pose, the
    grippers open and close (starting closed, as the start gesture leaves them); the two
    arms move in opposite phase."""

    def at(t: float) -> np.ndarray:
        s = math.sin(2 * math.pi * t / period_s)
        arms = []
        for sign in (1.0, -1.0):
            joints = [q + sign * amplitude * s * w for q, w in zip(START_ARM_POSE, (1, .5, .5, 1, 1, 1))]
            arms += [*joints, 0.5 - 0.45 * math.cos(2 * math.pi * t / period_s)]  # starts closed
        return np.array(arms)

    return at


def recorded_trajectory(actions: np.ndarray) -> Trajectory:
    """Play a recorded (T, 14) action array at robot.FPS, holding its last step."""

    def at(t: float) -> np.ndarray:
        return actions[min(int(t / DT), len(actions) - 1)]

    return at


class LeaderPuppeteer:
    """Moves emulated leader motors like an operator (see the module docstring).

    Args:
        leaders: (left, right) leader specs with their emulators.
        trajectory: what to play once the leaders are released.
    """

    def __init__(self, leaders: list[tuple[ArmSpec, MotorChainEmulator]], trajectory: Trajectory):
        self.leaders, self.trajectory = leaders, trajectory
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="leader-puppeteer", daemon=True)

    def start(self) -> LeaderPuppeteer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _state(self) -> str:
        spec, emu = self.leaders[0]
        arm_on = emu.register(spec.joints[0].master_id, "Torque_Enable")
        gripper_on = emu.register(spec.gripper.master_id, "Torque_Enable")
        if arm_on and not gripper_on:
            return "gesture"
        return "play" if not arm_on else "held"

    def _set(self, spec: ArmSpec, emu: MotorChainEmulator, angles: np.ndarray) -> None:
        ticks = radians_to_ticks(angles, np.array([j.direction for j in spec.joints]),
                                 np.array([j.offset for j in spec.joints]))
        for joint, tick in zip(spec.joints, ticks):
            for motor in joint.ids:
                emu.set_position(motor, float(tick))

    def _run(self) -> None:
        t, gesture = 0.0, 0
        while not self._stop.wait(DT):
            state = self._state()
            gesture = gesture + 1 if state == "gesture" else 0
            if state == "held":
                continue
            for k, (spec, emu) in enumerate(self.leaders):
                if state == "gesture":  # open both grippers for 0.2 s, then close them
                    cal = spec.gripper_joint
                    angle = cal.open if gesture <= GESTURE_OPEN_CYCLES else cal.close
                    emu.set_position(spec.gripper.master_id, float(radians_to_ticks(
                        angle, spec.gripper.direction, spec.gripper.offset)))
                    continue
                action = self.trajectory(t)[7 * k : 7 * k + 7]
                angles = action.copy()
                angles[6] = spec.gripper_joint.unnormalize(action[6])
                self._set(spec, emu, angles)
            if state == "play":
                t += DT
            else:
                t = 0.0


@contextlib.contextmanager
def emulated_rig(rig: RigConfig, trajectory: Trajectory | None = None, operator: bool = True,
                 preset: str = "aloha", stored: dict[str, dict[int, dict[str, int]]] | None = None,
                 gravity: bool = True, **options):
    """Start an emulator per arm (and the puppeteer when there are two leaders) and yield
    (rig pointing at the pseudo-terminals with synthetic cameras, {arm name: emulator}).

    Args:
        rig: the rig to emulate.
        trajectory: the leaders' motion; None gives ``scripted_trajectory()``.
        operator: start the puppeteer (False: the leaders move only by ``set_position``).
        preset: the motors' stored registers (PRESETS): "aloha" a configured kit,
            "factory" new motors.
        stored: arm name -> motor ID -> {register: value} on top of the preset.
        gravity: the followers' shoulders and elbows fall with torque off (False: a test
            that needs them to stay where they are before the torque goes on).
        options: passed to each MotorChainEmulator (fault timing, time constant,
            latency_timer_ms, sysfs_root).
    """
    for name in stored or {}:
        if name not in rig.arms:
            raise ValueError(f"stored: no arm {name!r} in rig {rig.name}; arms: {sorted(rig.arms)}")
    with contextlib.ExitStack() as stack:
        emulators = {name: stack.enter_context(
            emulator_for(spec, preset, (stored or {}).get(name), gravity, rig.safety.gripper_current_limit,
                         **options))
                     for name, spec in rig.arms.items()}
        emulated = rig.with_ports({name: emu.port for name, emu in emulators.items()})
        emulated = replace(emulated, name=f"{rig.name}_emulated",
                           cameras={c: SYNTHETIC_CAMERA for c in rig.cameras}, source=None)
        leaders = [(a, emulators[a.name]) for a in emulated.arms.values() if a.role == "leader"]
        if operator and len(leaders) == 2:
            leaders.sort(key=lambda pair: pair[0].side != "left")
            puppeteer = LeaderPuppeteer(leaders, trajectory or scripted_trajectory()).start()
            stack.callback(puppeteer.stop)
        yield emulated, emulators
