"""The registers an ALOHA arm's motors must hold (EEPROM and gains), as data: what is
expected, what a bus reports, the differences, and writing them one joint at a time.

The values are the ones Interbotix's xs_sdk writes at every start from the arm's motor
config (Interbotix/interbotix_ros_manipulators, interbotix_ros_xsarms/
interbotix_xsarm_control/config/vx300s.yaml for the ViperX 300 S followers and wx250s.yaml
for the WidowX 250 S leaders): Baud_Rate 3 (1 Mbps), Return_Delay_Time 0, Velocity_Limit
131, Drive_Mode and the position limits per joint, Secondary_ID = master on the shadow
motors and 255 elsewhere. Operating_Mode is the one the opening ceremony uses
(hardware/session/ceremony.py: follower arm position, follower gripper current-based
position, leader position); the follower gripper's Current_Limit is the rig's
``safety.gripper_current_limit``; the position PID gains are the motors' factory values
(each model's e-manual page, "Position PID Gain", e.g.
https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/#position-pid-gain80), which neither
Interbotix nor the original ALOHA changes. Register meanings: the e-manual control tables
(https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/#control-table-of-eeprom-area).

A motor ignores a goal outside its own Min/Max_Position (https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/#min-position-limit52),
and a sync write gets no reply, so ``clamp_to_motor_limits`` narrows a rig's joint limits
to what the motors accept: the waist's +3.14158 rad is tick 4096, one past 4095.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace

import numpy as np

from alohakit.hardware.arm import radians_to_ticks, ticks_to_radians
from alohakit.hardware.dynamixel.registers import BAUD_RATES, CONTROL_TABLES, OperatingMode
from alohakit.hardware.rig import ArmSpec, SafetyConfig

#: Registers every motor is checked for, in the order they are written (EEPROM first).
CHECKED = ("Baud_Rate", "Return_Delay_Time", "Drive_Mode", "Operating_Mode", "Secondary_ID",
           "Current_Limit", "Velocity_Limit", "Max_Position", "Min_Position",
           "Position_D_Gain", "Position_I_Gain", "Position_P_Gain")
#: Never written by ``fix_stored``: a wrong Baud_Rate or ID means the bus finds no motor.
NOT_FIXED = frozenset({"Baud_Rate"})
NO_SECONDARY_ID = 255
RETURN_DELAY_TIME = 0
VELOCITY_LIMIT = 131
FULL_RANGE = (0, 4095)

#: Per arm role, joint -> (Drive_Mode of the master, Drive_Mode of its shadows,
#: (Min_Position, Max_Position)); joints not listed: Drive_Mode 0, 0..4095.
#: follower: vx300s.yaml; leader: wx250s.yaml (the files named in the module docstring).
INTERBOTIX: dict[str, dict[str, tuple[int, int, tuple[int, int]]]] = {
    "follower": {
        "shoulder": (1, 0, (841, 2867)),
        "elbow": (1, 0, (898, 3094)),
        "wrist_angle": (1, 0, (830, 3504)),
    },
    "leader": {
        "shoulder": (0, 1, (819, 3345)),
        "elbow": (0, 1, (648, 3094)),
        "wrist_angle": (1, 0, (910, 3447)),
    },
}
#: Factory position gains (D, I, P) per model (e-manual, Position PID Gain).
POSITION_GAINS = {
    "XM430-W350": (0, 0, 800),
    "XM540-W270": (0, 0, 800),
    "XL430-W250": (4000, 0, 640),
    "XC430-W150": (4000, 0, 640),
}

Registers = dict[int, dict[str, int]]  # motor ID -> register name -> value


@dataclass(frozen=True)
class Difference:
    """One register of one motor that holds another value than the rig expects."""

    arm: str
    joint: str
    motor_id: int
    register: str
    expected: int
    found: int

    def __str__(self) -> str:
        return (f"{self.arm:<15} {self.joint:<13} {self.motor_id:>5}  {self.register:<18} "
                f"{self.found:>7}  {self.expected:>8}")


TABLE_HEADER = f"{'arm':<15} {'joint':<13} {'motor'}  {'register':<18} {'found':>7}  {'expected':>8}"


class StoredConfigError(ValueError):
    """Motors whose stored registers differ from the rig's table; the message is the table."""

    def __init__(self, differences: list[Difference], hint: str):
        self.differences = differences
        super().__init__(format_differences(differences) + "\n" + hint)


def format_differences(differences: Iterable[Difference]) -> str:
    """The differences as a table, one line per register."""
    return "\n".join([TABLE_HEADER, *map(str, differences)])


def operating_mode(spec: ArmSpec, joint: str) -> OperatingMode:
    """The mode the ceremony runs a joint in: the follower gripper current-based position
    (it presses with at most Current_Limit), everything else position."""
    if spec.role == "follower" and joint == "gripper":
        return OperatingMode.CURRENT_BASED_POSITION
    return OperatingMode.POSITION


def expected_registers(spec: ArmSpec, gripper_current_limit: int | None = None) -> Registers:
    """Every motor of an arm (shadows included) -> the registers of CHECKED it must hold.

    Args:
        spec: the arm's rig entry (IDs, models, role, baud rate).
        gripper_current_limit: the follower gripper's Current_Limit; None takes the
            SafetyConfig default (the rig's ``safety.gripper_current_limit``).
    """
    limit = SafetyConfig().gripper_current_limit if gripper_current_limit is None else gripper_current_limit
    baud = {bps: value for value, bps in BAUD_RATES.items()}[spec.baudrate]
    table = INTERBOTIX.get(spec.role, {})
    out: Registers = {}
    for joint in spec.joints:
        drive, shadow_drive, (low, high) = table.get(joint.name, (0, 0, FULL_RANGE))
        for k, motor_id in enumerate(joint.ids):
            model = spec.motor_models[motor_id]
            d, i, p = POSITION_GAINS[model]
            regs = {
                "Baud_Rate": baud, "Return_Delay_Time": RETURN_DELAY_TIME,
                "Drive_Mode": drive if k == 0 else shadow_drive,
                "Operating_Mode": int(operating_mode(spec, joint.name)),
                "Secondary_ID": NO_SECONDARY_ID if k == 0 else joint.master_id,
                "Velocity_Limit": VELOCITY_LIMIT, "Max_Position": high, "Min_Position": low,
                "Position_D_Gain": d, "Position_I_Gain": i, "Position_P_Gain": p,
            }
            if spec.role == "follower" and joint.name == "gripper" and "Current_Limit" in CONTROL_TABLES[model]:
                regs["Current_Limit"] = limit
            out[motor_id] = {r: regs[r] for r in CHECKED if r in regs}
    return out


def _joint_of(spec: ArmSpec) -> dict[int, str]:
    return {i: j.name for j in spec.joints for i in j.ids}


def read_stored(bus, spec: ArmSpec, registers: Iterable[str] = CHECKED) -> Registers:
    """The registers of every motor of an arm, one sync read per model group and span
    (a few transactions per arm, not one per register)."""
    wanted = list(registers)
    groups: dict[int, list[int]] = {}
    for motor_id, model in spec.motor_models.items():
        groups.setdefault(id(CONTROL_TABLES[model]), []).append(motor_id)
    out: Registers = {i: {} for i in spec.motor_models}
    for ids in groups.values():
        table = CONTROL_TABLES[spec.motor_models[ids[0]]]
        names = sorted((n for n in wanted if n in table), key=lambda n: table[n][0])
        for span in _spans(names, table):
            values = bus.sync_read_span(ids, span[0], span[-1]) if len(span) > 1 else \
                {span[0]: bus.sync_read(ids, span[0])}
            for name in span:
                for motor_id, value in zip(ids, values[name]):
                    out[motor_id][name] = int(value)
    return out


def _spans(names: list[str], table: dict[str, tuple[int, int]], gap: int = 16) -> list[list[str]]:
    """Registers in address order, grouped where the next starts within ``gap`` bytes."""
    spans: list[list[str]] = []
    for name in names:
        if spans and table[name][0] - sum(table[spans[-1][-1]]) <= gap:
            spans[-1].append(name)
        else:
            spans.append([name])
    return spans


def compare(spec: ArmSpec, expected: Registers, found: Registers) -> list[Difference]:
    """The registers where ``found`` differs from ``expected`` (motor, then CHECKED order)."""
    joint = _joint_of(spec)
    return [Difference(spec.name, joint[m], m, r, v, found[m][r])
            for m in sorted(expected) for r, v in expected[m].items() if found[m].get(r) != v]


def check_stored(bus, spec: ArmSpec, gripper_current_limit: int | None = None) -> list[Difference]:
    """Read an arm's stored registers and compare them with ``expected_registers``."""
    expected = expected_registers(spec, gripper_current_limit)
    return compare(spec, expected, read_stored(bus, spec))


def fix_stored(bus, spec: ArmSpec, differences: list[Difference], gripper_current_limit: int | None = None,
               say: Callable[[str], None] = print) -> list[Difference]:
    """Write the differing registers, one joint at a time: that joint's torque off, its
    master's registers, then each shadow's own (a shadow hears what is written to its
    master, so a register written to the master is written to the shadow again), then
    torque on again where it was on, holding the present position. The other joints keep
    torque, so the arm stays up; the operator supports it all the same.

    Returns:
        The differences left (Baud_Rate is never written: a motor at another rate would
        vanish from the bus).
    """
    expected = expected_registers(spec, gripper_current_limit)
    left = [d for d in differences if d.register in NOT_FIXED]
    by_joint: dict[str, set[str]] = {}
    for d in differences:
        if d.register not in NOT_FIXED:
            by_joint.setdefault(d.joint, set()).add(d.register)
    for joint_name, names in by_joint.items():
        joint = spec.joint(joint_name)
        say(f"{spec.name} {joint_name}: writing {', '.join(sorted(names))}")
        write_joint(bus, joint.ids, {m: {r: v for r, v in expected[m].items() if r in names}
                                     for m in joint.ids})
    return left


def write_joint(bus, ids: tuple[int, ...], values: Registers) -> None:
    """Write registers of one joint's motors (master ``ids[0]`` first) with that joint's
    torque off, restoring torque (at the present position) if it was on."""
    master = ids[0]
    was_on = bool(bus.read(master, "Torque_Enable"))
    if was_on:
        bus.write(master, "Torque_Enable", 0)
    for motor_id in ids:
        for name in CHECKED:  # EEPROM registers in table order
            if name in values.get(motor_id, {}):
                bus.write(motor_id, name, values[motor_id][name])
    if was_on:
        bus.write(master, "Goal_Position", bus.read(master, "Present_Position"))
        bus.write(master, "Torque_Enable", 1)


def prepare_arm(bus, spec: ArmSpec, gripper_current_limit: int | None = None, fix: bool = False,
                say: Callable[[str], None] = print) -> ArmSpec:
    """Check an arm's stored registers at open (``fix``: write what differs first) and
    return its spec with the joint limits clamped to the motors' own.

    Raises:
        StoredConfigError: registers still differ, with the table and what to do.
    """
    expected = expected_registers(spec, gripper_current_limit)
    stored = read_stored(bus, spec)
    differences = compare(spec, expected, stored)
    if differences and fix:
        say(f"{spec.name}: writing {len(differences)} stored register(s); support the arm")
        fix_stored(bus, spec, differences, gripper_current_limit, say)
        stored = read_stored(bus, spec)
        differences = compare(spec, expected, stored)
    if differences:
        first = differences[0]
        hint = (f"{spec.name} on {spec.port}: {len(differences)} stored register(s) differ from the rig's table. "
                f"Run again with --fix to write them (torque off one joint at a time; support the arm), "
                f"or write one with `alohakit motors set --port {spec.port} --id {first.motor_id} "
                f"{first.register} {first.expected}` (torque off first)")
        if any(d.register in NOT_FIXED for d in differences):
            hint += "; Baud_Rate is never written by --fix: set it with `alohakit motors set` at the motor's rate"
        raise StoredConfigError(differences, hint)
    return clamp_to_motor_limits(spec, stored)


def clamp_to_motor_limits(spec: ArmSpec, stored: Registers) -> ArmSpec:
    """The arm spec with each joint's [lower, upper] narrowed to the angles of its master's
    Min/Max_Position, so no goal the clamps let through is one the motor ignores."""
    joints = []
    for j in spec.joints:
        regs = stored.get(j.master_id, {})
        if "Min_Position" not in regs or "Max_Position" not in regs:
            joints.append(j)
            continue
        ends = ticks_to_radians(np.array([regs["Min_Position"], regs["Max_Position"]]), j.direction, j.offset)
        low, high = float(ends.min()), float(ends.max())
        lower, upper = max(j.lower, low), min(j.upper, high)
        if lower >= upper:  # the motor allows none of the rig's range: keep the rig's, check reports it
            joints.append(j)
            continue
        joints.append(replace(j, lower=lower, upper=upper))
    return replace(spec, joints=tuple(joints))


def limit_ticks(spec: ArmSpec) -> dict[str, tuple[int, int]]:
    """Joint -> the rig's limits as master ticks (low, high) (for reports)."""
    out = {}
    for j in spec.joints:
        t = radians_to_ticks(np.array([j.lower, j.upper]), j.direction, j.offset)
        out[j.name] = (int(t.min()), int(t.max()))
    return out
