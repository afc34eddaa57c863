"""``alohakit motors``: find motors on a bus, read and write their registers by name.

    alohakit motors scan   --port PORT [--baud 1000000] [--ids 0-252] [--rig-out FILE [--arm NAME]]
    alohakit motors get    --port PORT --id N REGISTER
    alohakit motors set    --port PORT --id N REGISTER VALUE
    alohakit motors reboot --port PORT --id N

``scan`` is the first thing to run when a motor "cannot be found": it lists every ID that
answers a PING with its model and any hardware error. ``--rig-out FILE`` writes what it
found as one arm of a rig file (added to FILE if it exists): the shipped rig's entry for
that arm with this port, baud rate and the models found, to edit from there.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from alohakit.hardware.dynamixel.bus import DynamixelBus
from alohakit.hardware.dynamixel.errors import describe_hardware_error
from alohakit.hardware.dynamixel.protocol import MAX_ID
from alohakit.hardware.dynamixel.registers import BAUD_RATES, MODEL_NAMES, register
from alohakit.hardware.rig import ROLES, SIDES, RigConfig, load_rig, save_rig


def parse_ids(text: str) -> list[int]:
    """'0-252', '1-9', '1,2,5-7' -> sorted IDs (argparse type)."""
    ids: set[int] = set()
    try:
        for part in text.split(","):
            low, _, high = part.partition("-")
            ids.update(range(int(low), int(high or low) + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(f"IDs look like 0-252 or 1,2,5-7; got {text!r}") from None
    if not ids or min(ids) < 0 or max(ids) > MAX_ID:
        raise argparse.ArgumentTypeError(f"IDs must lie in 0..{MAX_ID}; got {text!r}")
    return sorted(ids)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(dest="action", metavar="<action>", required=True)

    def with_bus(name: str, help_text: str, motor: bool) -> argparse.ArgumentParser:
        p = actions.add_parser(name, help=help_text, description=help_text)
        p.add_argument("--port", required=True, help="serial device of the bus, e.g. /dev/ttyUSB0")
        p.add_argument("--baud", type=int, default=1_000_000,
                       help="baud rate (default 1000000, ALOHA's; new motors ship at 57600)")
        p.add_argument("--timeout-ms", type=float, default=10.0,
                       help="reply timeout beyond the wire time, per attempt (default 10)")
        if motor:
            p.add_argument("--id", type=int, required=True, help="motor ID (0-252)")
        return p

    scan = with_bus("scan", "list the IDs and models that answer a PING", motor=False)
    scan.add_argument("--ids", type=parse_ids, default=list(range(MAX_ID + 1)),
                      help="IDs to look for, e.g. 1-9 or 1,2,5-7 (default 0-252)")
    scan.add_argument("--rig-out", default=None, metavar="FILE",
                      help="write the motors found as an arm of this rig file (added if it exists)")
    scan.add_argument("--arm", default=None, metavar="NAME",
                      help="the arm's name with --rig-out: leader_left, follower_right, ... "
                           "(default: follower_left if an XM540-W270 answers, else leader_left)")
    get = with_bus("get", "read a register by name", motor=True)
    get.add_argument("register", help="register name, e.g. Present_Position")
    set_ = with_bus("set", "write a register by name", motor=True)
    set_.add_argument("register", help="register name, e.g. Torque_Enable")
    set_.add_argument("value", type=int, help="raw register value (integer)")
    with_bus("reboot", "reboot a motor (clears an overload or other hardware error)", motor=True)


def run(args: argparse.Namespace) -> int:
    _check_options(args)
    with DynamixelBus(args.port, baudrate=args.baud, timeout_ms=args.timeout_ms) as bus:
        return _ACTIONS[args.action](bus, args)


def _check_options(args: argparse.Namespace) -> None:
    """Bad options raise ValueError naming the option, before the port is opened."""
    if args.baud not in BAUD_RATES.values():
        raise ValueError(f"--baud {args.baud} is not a Dynamixel rate; choose from {sorted(BAUD_RATES.values())}")
    if args.timeout_ms <= 0:
        raise ValueError(f"--timeout-ms must be > 0, got {args.timeout_ms:g}")
    motor_id = getattr(args, "id", None)
    if motor_id is not None and not 0 <= motor_id <= MAX_ID:
        raise ValueError(f"--id must lie in 0..{MAX_ID}, got {motor_id}")


def _scan(bus: DynamixelBus, args) -> int:
    found = bus.scan(args.ids)
    if not found:
        other = 57_600 if args.baud != 57_600 else 1_000_000  # factory rate / ALOHA's rate
        raise ConnectionError(
            f"no motor answered on {args.port} at {args.baud} bps. Check the 12 V supply and the "
            f"cable, then try --baud {other} and all IDs (--ids 0-252)."
        )
    print(f"{len(found)} motor(s) on {args.port} at {args.baud} bps:")
    for motor_id, model in sorted(found.items()):
        line = f"  ID {motor_id:3d}  {MODEL_NAMES.get(model, 'unknown model')} ({model})"
        if model in MODEL_NAMES:
            bits = bus.hardware_error(motor_id)
            if bits:
                line += f"  HARDWARE ERROR: {describe_hardware_error(bits)}; run `alohakit motors reboot`"
        print(line)
    if args.rig_out:
        arm = rig_skeleton(found, args.port, args.baud, args.arm, args.rig_out)
        print(f"wrote {arm} to {args.rig_out}; check its joint limits, directions and gripper calibration")
    return 0


def rig_skeleton(found: dict[int, int], port: str, baud: int, name: str | None, path: str) -> str:
    """Add the scanned arm to the rig file ``path`` (created from the shipped rig's entry for
    the arm); returns the arm's name. ValueError if the IDs are not those of an ALOHA arm."""
    models = {i: MODEL_NAMES.get(m, str(m)) for i, m in found.items()}
    name = name or ("follower_left" if "XM540-W270" in models.values() else "leader_left")
    role, _, side = name.partition("_")
    if role not in ROLES or side not in SIDES:
        raise ValueError(f"--arm {name!r} must be ROLE_SIDE with ROLE in {ROLES} and SIDE in {SIDES}")
    shipped = load_rig()
    template = shipped.arm(role, side)
    if set(models) != set(template.motor_models):
        raise ValueError(f"found IDs {sorted(models)} on {port}; an ALOHA arm has {sorted(template.motor_models)}. "
                         f"Set the IDs first (alohakit motors set ... ID N, one motor on the bus at a time)")
    joints = tuple(replace(j, model=models[j.master_id]) for j in template.joints)
    arm = replace(template, name=name, port=port, baudrate=baud, joints=joints)
    rig = load_rig(path) if Path(path).exists() else RigConfig("scanned", {}, {}, shipped.safety)
    save_rig(replace(rig, arms={**rig.arms, name: arm}, source=None), path)
    return name


def _get(bus: DynamixelBus, args) -> int:
    if args.register == "Hardware_Error_Status":  # a read would raise on the very alert asked about
        bits = bus.hardware_error(args.id)
        print(f"Hardware_Error_Status = {int(bits)}" + (f" ({describe_hardware_error(bits)})" if bits else ""))
        return 0
    print(f"{args.register} = {bus.read(args.id, args.register)}")
    return 0


def _set(bus: DynamixelBus, args) -> int:
    reg = register(bus.ping(args.id), args.register)  # ValueError listing names on a typo
    if reg.eeprom and bus.read(args.id, "Torque_Enable"):
        raise RuntimeError(
            f"{reg.name} is in EEPROM, which motor {args.id} only accepts with torque off. "
            f"Torque off first: alohakit motors set --port {args.port} --id {args.id} Torque_Enable 0"
        )
    bus.write(args.id, reg.name, args.value)
    print(f"{reg.name} <- {args.value}")
    return 0


def _reboot(bus: DynamixelBus, args) -> int:
    bus.reboot(args.id)
    print(f"motor {args.id} rebooted")
    return 0


_ACTIONS = {"scan": _scan, "get": _get, "set": _set, "reboot": _reboot}
