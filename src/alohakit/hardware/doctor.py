"""``alohakit doctor``'s checks of a rig: one line per check, OK or what to do.

In order: the ports (symlinks resolve to distinct adapters), the USB latency timer
(/sys/bus/usb-serial/devices/<tty>/latency_timer, 1 ms in the original aloha README's udev
rule), access to the ports (the dialout group), ModemManager (it probes new serial ports
and garbles the bus), then per arm a scan at 1 Mbps and at the motors' factory 57600, the
models, the stored-register table (hardware/stored_config.py), hardware errors, the supply
voltage (Input_Voltage, https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/#present-input-voltage144), an
LED blink so the operator sees which physical arm is which, and each camera's delivered
frame rate. The system roots (/dev, /sys, /proc) are arguments so tests can point them at a
fake tree.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from alohakit.hardware.arm import Arm
from alohakit.hardware.camera_settings import CameraSettings
from alohakit.hardware.cameras import make_camera
from alohakit.hardware.dynamixel.bus import DynamixelBus
from alohakit.hardware.dynamixel.errors import MotorError, describe_hardware_error
from alohakit.hardware.dynamixel.port import latency_timer_path
from alohakit.hardware.rig import ArmSpec, RigConfig
from alohakit.hardware.stored_config import check_stored

FACTORY_BAUD = 57_600
MIN_VOLTS, MAX_VOLTS = 11.0, 14.8  # the 12 V supply under load; XM540-W270's upper rating
CAMERA_SECONDS = 1.0


@dataclass(frozen=True)
class Check:
    """One finding: ``ok`` and a sentence (what was seen, or what to do)."""

    name: str
    ok: bool
    detail: str

    def line(self) -> str:
        return f"{'OK ' if self.ok else 'FIX'} {self.name}: {self.detail}"


def check_ports(rig: RigConfig) -> Check:
    real = {a.name: os.path.realpath(a.port) for a in rig.arms.values()}
    missing = [f"{a.name} ({a.port})" for a in rig.arms.values() if not os.path.exists(a.port)]
    if missing:
        return Check("ports", False, f"missing: {', '.join(missing)}; plug the adapters in and add the udev "
                                     f"rules naming them (see the README, 'Real robot')")
    shared = sorted({p for p in real.values() if list(real.values()).count(p) > 1})
    if shared:
        names = [n for n, p in real.items() if p in shared]
        return Check("ports", False, f"{', '.join(names)} resolve to the same device {shared[0]}; give each "
                                     f"adapter its own udev rule (ATTRS{{serial}})")
    return Check("ports", True, ", ".join(f"{a.port} -> {real[a.name]}" for a in rig.arms.values()))


def check_latency(rig: RigConfig, sysfs_root=None) -> Check:
    slow, seen = [], []
    for a in rig.arms.values():
        path = latency_timer_path(a.port, sysfs_root)
        if not path.exists():
            seen.append(f"{a.name} not a USB adapter")
            continue
        ms = int(path.read_text().strip())
        seen.append(f"{a.name} {ms} ms")
        if ms > 1:
            slow.append(f"{a.name} {ms} ms (echo 1 | sudo tee {path})")
    if slow:
        return Check("latency timer", False, f"{'; '.join(slow)}; or add ATTR{{device/latency_timer}}=\"1\" "
                                             f"to its udev rule")
    return Check("latency timer", True, ", ".join(seen))


def check_access(rig: RigConfig) -> Check:
    denied = [a.port for a in rig.arms.values() if os.path.exists(a.port) and not os.access(a.port, os.R_OK | os.W_OK)]
    if denied:
        return Check("port access", False, f"cannot open {', '.join(denied)}: sudo usermod -aG dialout $USER, "
                                           f"then log out and in")
    return Check("port access", True, "read and write on every port")


def check_modemmanager(proc_root: str | Path = "/proc") -> Check:
    for comm in Path(proc_root).glob("[0-9]*/comm"):
        try:
            if comm.read_text().strip() == "ModemManager":
                return Check("ModemManager", False, "running: it probes serial ports and garbles the bus; "
                                                    "sudo systemctl disable --now ModemManager")
        except OSError:
            continue
    return Check("ModemManager", True, "not running")


def _scan(spec: ArmSpec, bus_options: dict) -> tuple[dict[int, int], dict[int, int]]:
    ids = sorted(spec.motor_models)
    found = {}
    for baud in (spec.baudrate, FACTORY_BAUD):
        with DynamixelBus(spec.port, baudrate=baud, **bus_options) as bus:
            found[baud] = {i: bus.ping(i) for i in ids if _answers(bus, i)}
    return found[spec.baudrate], found[FACTORY_BAUD] if FACTORY_BAUD != spec.baudrate else {}


def _answers(bus: DynamixelBus, motor_id: int) -> bool:
    try:
        bus.ping(motor_id)
        return True
    except MotorError:
        return False


def check_scan(spec: ArmSpec, bus_options: dict) -> Check:
    at_rate, at_factory = _scan(spec, bus_options)
    name = f"{spec.name} scan"
    missing = sorted(set(spec.motor_models) - set(at_rate) - set(at_factory))
    if at_factory:
        ids = sorted(at_factory)
        return Check(name, False, f"motors {ids} answer at {FACTORY_BAUD} bps (factory), not {spec.baudrate}: "
                                  f"alohakit motors set --port {spec.port} --baud {FACTORY_BAUD} --id {ids[0]} Baud_Rate 3")
    if missing:
        return Check(name, False, f"motors {missing} answer at neither {spec.baudrate} nor {FACTORY_BAUD} bps: "
                                  f"check the 12 V supply and the cables; alohakit motors scan --port {spec.port}")
    return Check(name, True, f"{len(at_rate)} motors at {spec.baudrate} bps, none at {FACTORY_BAUD}")


def arm_checks(spec: ArmSpec, bus: DynamixelBus, current_limit: int, blink_s: float,
               rig_path: str = "FILE") -> list[Check]:
    """Models, stored registers, hardware errors, voltage and the LED blink of one arm;
    ``rig_path`` is the rig file the fix commands name."""
    arm = Arm(spec, bus)
    out = []
    try:
        warnings = arm.check_motors()
        out.append(Check(f"{spec.name} models", not warnings, "; ".join(warnings) or "as the rig says"))
    except (ValueError, ConnectionError) as e:
        return [Check(f"{spec.name} models", False, str(e))]
    out.append(_stored(spec, bus, current_limit, rig_path))
    errors = {i: bus.hardware_error(i) for i in sorted(spec.motor_models)}
    bad = [f"motor {i} {describe_hardware_error(b)}" for i, b in errors.items() if b]
    out.append(Check(f"{spec.name} hardware errors", not bad,
                     "; ".join(bad) + f"; alohakit motors reboot --port {spec.port} --id N" if bad else "none"))
    volts = bus.sync_read(arm.ids, "Input_Voltage") / 10
    ok = MIN_VOLTS <= volts.min() and volts.max() <= MAX_VOLTS
    out.append(Check(f"{spec.name} supply", ok, f"{volts.min():.1f}..{volts.max():.1f} V"
                     + ("" if ok else f"; use the 12 V supply that came with the arm ({MIN_VOLTS}..{MAX_VOLTS} V)")))
    bus.sync_write(arm.ids, "LED", [1] * len(arm.ids))
    time.sleep(blink_s)
    bus.sync_write(arm.ids, "LED", [0] * len(arm.ids))
    out.append(Check(f"{spec.name} LED", True, f"blinked: it should be the {spec.side} {spec.role}; if another arm "
                                               f"blinked, swap the ports of the two arms in the rig"))
    return out


def _stored(spec: ArmSpec, bus: DynamixelBus, current_limit: int, rig_path: str) -> Check:
    diffs = check_stored(bus, spec, current_limit)
    if not diffs:
        return Check(f"{spec.name} stored registers", True, "as the rig's table")
    counts: dict[str, int] = {}
    for d in diffs:
        counts[d.register] = counts.get(d.register, 0) + 1
    summary = ", ".join(f"{r} x{n}" for r, n in counts.items())
    return Check(f"{spec.name} stored registers", False,
                 f"{len(diffs)} differ ({summary}); alohakit teleop --rig {rig_path} --fix writes them "
                 f"(support the arms)")


def check_camera(name: str, device: str, fps: float, seconds: float = CAMERA_SECONDS,
                 settings: CameraSettings | None = None) -> Check:
    camera = make_camera(name, device, fps=fps, settings=settings)
    try:
        camera.start()  # asks for the rig's camera settings and refuses below half the rate
    except ConnectionError as e:
        return Check(f"camera {name}", False, str(e))
    try:
        time.sleep(seconds / 4)
        first = camera.latest()
        start = time.perf_counter()
        time.sleep(seconds)
        last = camera.latest()
        error = camera.error
    finally:
        camera.stop()
    if last is None or first is None:
        return Check(f"camera {name}", False, f"no frame from {device}: {error or 'check the cable and the path'}")
    rate = (last.index - first.index) / (time.perf_counter() - start)
    ok = rate >= 0.9 * fps
    notes = "".join(f"; {n}" for n in getattr(camera, "notes", []))  # properties the camera refused
    return Check(f"camera {name}", ok, f"{rate:.1f} fps from {device}"
                 + ("" if ok else f", below the {fps:g} asked: a USB 2 port or hub, or auto exposure in dim light")
                 + notes)


def run_checks(rig: RigConfig, say: Callable[[str], None] = print, sysfs_root=None, proc_root="/proc",
               bus_options: dict | None = None, blink_s: float = 0.5, camera_fps: float | None = None) -> list[Check]:
    """Every check, each line passed to ``say`` as soon as it is known."""
    options = bus_options or {}
    checks: list[Check] = []

    def add(check: Check) -> None:
        checks.append(check)
        say(check.line())

    for check in (check_ports(rig), check_latency(rig, sysfs_root), check_access(rig),
                  check_modemmanager(proc_root)):
        add(check)
    for spec in rig.arms.values():
        if not os.path.exists(spec.port):
            continue
        scan = check_scan(spec, {**options, "sysfs_root": sysfs_root, "allow_slow_usb": True})
        add(scan)
        if not scan.ok:
            continue
        with DynamixelBus(spec.port, baudrate=spec.baudrate, sysfs_root=sysfs_root, allow_slow_usb=True,
                          **options) as bus:
            for check in arm_checks(spec, bus, rig.safety.gripper_current_limit, blink_s,
                                    str(rig.source or "FILE")):
                add(check)
    for name, device in rig.cameras.items():
        add(check_camera(name, device, camera_fps or rig.camera_settings.fps, settings=rig.camera_settings))
    return checks
