"""Rig files: one TOML file per physical ALOHA build (what the original aloha keeps in
aloha_scripts/constants.py and the Interbotix motor configs vx300s.yaml / wx250s.yaml).

A rig names its arms (role leader or follower, side left or right), the serial port and
baud rate of each arm's motor chain, every joint's motor IDs (the master first, then its
shadow motors, which follow the master through Secondary_ID and are never commanded),
motor model, direction, joint limits and offset, each gripper's calibration (open and
close as a joint angle and as a finger position), the cameras (entries and capture settings:
hardware/camera_settings.py), the safety settings and optionally the adapters' and cameras' USB serials. ``load_rig`` validates everything, naming
the file and field in each error; ``save_rig`` writes the same layout back (``alohakit calibrate``).

Angles are radians, positions metres; a joint's angle is ``direction * (ticks - 2048) * 2 pi / 4096 + offset``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import tomli_w

from alohakit.hardware.camera_settings import SYNTHETIC_CAMERA as SYNTHETIC_CAMERA  # noqa: F401 (re-exported)
from alohakit.hardware.camera_settings import CameraSettings, parse_cameras, settings_to_dict
from alohakit.hardware.dynamixel.registers import BAUD_RATES, CONTROL_TABLES
from alohakit.robot import ARM_JOINTS, ARMS, GripperCalibration

ROLES = ("leader", "follower")
SIDES = ARMS  # ("left", "right")
#: The seven joints of one arm, in the 14-d layout's order (robot.py).
JOINTS = (*ARM_JOINTS, "gripper")
#: Motor models the rig may name: those with a control table (hardware/dynamixel/registers.py).
MOTOR_MODELS = tuple(CONTROL_TABLES)
BAUDRATES = tuple(BAUD_RATES.values())
#: Bus_Watchdog counts in units of 20 ms, 1..127 (https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/#bus-watchdog98).
WATCHDOG_UNIT_MS = 20


class RigError(ValueError):
    """A rig file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class JointSpec:
    """One joint of one arm.

    Attributes:
        name: joint name (one of JOINTS).
        ids: motor IDs, the master first, then the shadow motors (Secondary_ID = master).
        model: motor model of the master (MOTOR_MODELS).
        direction: +1 or -1, the sign between motor ticks and the joint angle.
        lower: lowest joint angle any command may reach (rad).
        upper: highest joint angle any command may reach (rad).
        offset: joint angle at 2048 ticks (rad), recorded by ``alohakit calibrate``.
    """

    name: str
    ids: tuple[int, ...]
    model: str
    direction: int = 1
    lower: float = -math.pi
    upper: float = math.pi
    offset: float = 0.0

    @property
    def master_id(self) -> int:
        return self.ids[0]


@dataclass(frozen=True)
class ArmSpec:
    """One arm: its motor chain and calibration.

    Attributes:
        name: the arm's key in the rig file, e.g. ``follower_left``.
        role: ``leader`` or ``follower``.
        side: ``left`` or ``right``.
        port: serial device of the arm's motor chain.
        baudrate: bus baud rate (ALOHA runs at 1 Mbps).
        joints: the seven joints in JOINTS order.
        gripper_joint: gripper motor angle (rad) at open and close.
        gripper_position: finger position (m) at open and close.
        gesture_closed_below: leaders only: the operator signals "start" by closing the
            gripper below this joint angle (rad), -0.3 on the original build.
        serial: the USB adapter's serial (ATTRS{serial}) for ``alohakit setup``'s udev rule, or None.
    """

    name: str
    role: str
    side: str
    port: str
    baudrate: int
    joints: tuple[JointSpec, ...]
    gripper_joint: GripperCalibration
    gripper_position: GripperCalibration
    gesture_closed_below: float | None = None
    serial: str | None = None

    @property
    def master_ids(self) -> tuple[int, ...]:
        """(7,) the commanded motor IDs in JOINTS order."""
        return tuple(j.master_id for j in self.joints)

    @property
    def gripper(self) -> JointSpec:
        return self.joints[-1]

    def joint(self, name: str) -> JointSpec:
        return self.joints[JOINTS.index(name)]

    @property
    def motor_models(self) -> dict[int, str]:
        """Every motor ID of the arm (shadows included) -> model."""
        return {i: j.model for j in self.joints for i in j.ids}


@dataclass(frozen=True)
class SafetyConfig:
    """Limits applied to every command sent to a follower (hardware/safety.py).

    Attributes:
        max_step_deg: each arm joint goal is kept within this of the present position
            (LeRobot's ALOHA default ``max_relative_target`` is 5 degrees, lerobot's
            AlohaRobotConfig); 0 turns it off.
        gripper_max_step_deg: the same for the gripper joint, which moves faster.
        gripper_current_limit: follower gripper Current_Limit (units of 2.69 mA); about
            200 avoids the overload shutdowns that only a reboot clears.
        watchdog_ms: Bus_Watchdog time (multiple of 20 ms): followers stop by themselves
            when the host sends nothing for this long; 0 leaves the watchdog off.
        camera_stale_ms: a camera whose newest frame is older than this is stale.
        min_rate_hz: recording offers to redo an episode whose mean rate fell below this
            (the original discards below 42 Hz).
    """

    max_step_deg: float = 5.0
    gripper_max_step_deg: float = 10.0
    gripper_current_limit: int = 200
    watchdog_ms: int = 100
    camera_stale_ms: float = 500.0
    min_rate_hz: float = 42.0

    @property
    def watchdog_units(self) -> int:
        return self.watchdog_ms // WATCHDOG_UNIT_MS


@dataclass(frozen=True)
class RigConfig:
    """A whole rig. ``arms`` maps each arm's key to its spec; ``cameras`` camera names to
    entries (a device path, ``serial:XXXX`` or ``synthetic``); ``camera_serials`` (optional)
    camera names to their USB serials, for ``alohakit setup``; ``camera_settings`` what every
    camera is asked for; ``source`` is the file it was read from."""

    name: str
    arms: dict[str, ArmSpec]
    cameras: dict[str, str] = field(default_factory=dict)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    source: Path | None = None
    camera_serials: dict[str, str] = field(default_factory=dict)
    camera_settings: CameraSettings = field(default_factory=CameraSettings)

    def arm(self, role: str, side: str) -> ArmSpec:
        """The arm with this role and side; RigError if the rig has none."""
        for spec in self.arms.values():
            if spec.role == role and spec.side == side:
                return spec
        raise RigError(f"rig {self.source or self.name}: no {role} arm on the {side} side; "
                       f"add one under [arms] (role = {role!r}, side = {side!r})")

    def pair(self, role: str) -> tuple[ArmSpec, ArmSpec]:
        """The (left, right) arms of one role."""
        return self.arm(role, "left"), self.arm(role, "right")

    def with_ports(self, ports: dict[str, str]) -> RigConfig:
        """A copy with the ports of the named arms replaced (``alohakit emulate``)."""
        arms = {k: replace(a, port=ports.get(k, a.port)) for k, a in self.arms.items()}
        return replace(self, arms=arms)


# ---------------------------------------------------------------------------- reading


class _Fields:
    """Typed access to one TOML table that names the file and dotted key in errors."""

    def __init__(self, table: Any, where: str, source: str):
        if not isinstance(table, dict):
            raise RigError(f"{source}: [{where}] must be a table, got {type(table).__name__}")
        self.table, self.where, self.source = table, where, source
        self.used: set[str] = set()

    def error(self, key: str, message: str) -> RigError:
        return RigError(f"{self.source}: {self.where}.{key} {message}")

    def get(self, key: str, kind: type | tuple[type, ...], default: Any = ...) -> Any:
        self.used.add(key)
        if key not in self.table:
            if default is ...:
                raise self.error(key, "is missing")
            return default
        value = self.table[key]
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
            raise self.error(key, f"must be {getattr(kind, '__name__', kind)}, got {value!r}")
        return value

    def sub(self, key: str) -> _Fields:
        self.used.add(key)
        if key not in self.table:
            raise self.error(key, "is missing")
        return _Fields(self.table[key], f"{self.where}.{key}", self.source)

    def finish(self) -> None:
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            raise self.error(unknown[0], "is not a known setting (check the spelling)")


def _joint(f: _Fields, name: str) -> JointSpec:
    ids = f.get("ids", list)
    if not ids or not all(isinstance(i, int) and 0 <= i <= 252 for i in ids):
        raise f.error("ids", f"must be a non-empty list of motor IDs 0..252, got {ids!r}")
    model = f.get("model", str)
    if model not in MOTOR_MODELS:
        raise f.error("model", f"must be one of {MOTOR_MODELS}, got {model!r}")
    direction = f.get("direction", int, 1)
    if direction not in (1, -1):
        raise f.error("direction", f"must be 1 or -1, got {direction}")
    lower, upper = f.get("min", float), f.get("max", float)
    if not lower < upper:
        raise f.error("min", f"must be below max, got min {lower} and max {upper}")
    offset = f.get("offset", float, 0.0)
    f.finish()
    return JointSpec(name, tuple(ids), model, direction, lower, upper, offset)


def _calibration(f: _Fields, kind: str) -> GripperCalibration:
    opened, closed = f.get(f"{kind}_open", float), f.get(f"{kind}_close", float)
    if opened == closed:
        raise f.error(f"{kind}_open", f"must differ from {kind}_close, both are {opened}")
    return GripperCalibration(open=opened, close=closed)


def _arm(f: _Fields, name: str) -> ArmSpec:
    role = f.get("role", str)
    if role not in ROLES:
        raise f.error("role", f"must be one of {ROLES}, got {role!r}")
    side = f.get("side", str)
    if side not in SIDES:
        raise f.error("side", f"must be one of {SIDES}, got {side!r}")
    port = f.get("port", str)
    serial = f.get("serial", str, None)
    baudrate = f.get("baudrate", int, 1_000_000)
    if baudrate not in BAUDRATES:
        raise f.error("baudrate", f"must be one of {BAUDRATES}, got {baudrate}")
    jf = f.sub("joints")
    joints = tuple(_joint(jf.sub(j), j) for j in JOINTS)
    jf.finish()
    gf = f.sub("gripper")
    joint_cal, position_cal = _calibration(gf, "joint"), _calibration(gf, "position")
    gesture = gf.get("gesture_closed_below", float, None)
    gf.finish()
    f.finish()
    g = joints[-1]
    for end in (joint_cal.open, joint_cal.close):
        if not g.lower <= end <= g.upper:
            raise gf.error("joint_open", f"and joint_close must lie within the gripper's limits "
                           f"[{g.lower}, {g.upper}], got {joint_cal}")
    if role == "leader" and gesture is None:
        raise gf.error("gesture_closed_below", "is missing (leaders need it for the start gesture)")
    if gesture is not None and not min(joint_cal.open, joint_cal.close) < gesture < max(
        joint_cal.open, joint_cal.close
    ):
        raise gf.error("gesture_closed_below", f"must lie between joint_close and joint_open, "
                       f"got {gesture}")
    if role == "follower":
        for j in joints:  # effort is recorded from Present_Current (https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/#present-current126)
            if "Present_Current" not in CONTROL_TABLES[j.model]:
                raise jf.error(f"{j.name}.model", f"{j.model} has no current sensor; a follower "
                               f"needs current-sensing motors (XM430-W350, XM540-W270)")
    ids = [i for j in joints for i in j.ids]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise jf.error("ids", f"repeat motor IDs {dup} within one arm; every motor needs its own ID")
    return ArmSpec(name, role, side, port, baudrate, joints, joint_cal, position_cal, gesture, serial)


def _safety(f: _Fields) -> SafetyConfig:
    d = SafetyConfig()
    s = SafetyConfig(
        max_step_deg=f.get("max_step_deg", float, d.max_step_deg),
        gripper_max_step_deg=f.get("gripper_max_step_deg", float, d.gripper_max_step_deg),
        gripper_current_limit=f.get("gripper_current_limit", int, d.gripper_current_limit),
        watchdog_ms=f.get("watchdog_ms", int, d.watchdog_ms),
        camera_stale_ms=f.get("camera_stale_ms", float, d.camera_stale_ms),
        min_rate_hz=f.get("min_rate_hz", float, d.min_rate_hz),
    )
    f.finish()
    if s.max_step_deg < 0 or s.gripper_max_step_deg < 0:
        raise f.error("max_step_deg", "and gripper_max_step_deg must be >= 0 (0 turns it off)")
    if not 0 < s.gripper_current_limit <= 2047:
        raise f.error("gripper_current_limit", f"must be 1..2047, got {s.gripper_current_limit}")
    if s.watchdog_ms % WATCHDOG_UNIT_MS or not 0 <= s.watchdog_units <= 127:
        raise f.error("watchdog_ms", f"must be a multiple of 20 in 0..2540, got {s.watchdog_ms}")
    if s.camera_stale_ms <= 0 or s.min_rate_hz <= 0:
        raise f.error("camera_stale_ms", "and min_rate_hz must be positive")
    return s


def parse_rig(data: dict[str, Any], source: str = "<rig>") -> RigConfig:
    """Validate a parsed rig table (the TOML document as a dict).

    Raises:
        RigError: naming ``source`` and the dotted key of the first bad field.
    """
    top = _Fields(data, "rig", source)
    name = top.get("name", str)
    af = top.sub("arms")
    arms = {key: _arm(af.sub(key), key) for key in af.table}
    if not arms:
        raise top.error("arms", "is empty; a rig needs at least one arm")
    seen: dict[tuple[str, str], str] = {}
    for key, arm in arms.items():
        other = seen.setdefault((arm.role, arm.side), key)
        if other != key:
            raise af.error(key, f"is a second {arm.role} on the {arm.side} side (also {other})")
    cameras, serials, camera_settings = parse_cameras(top)
    safety = _safety(_Fields(top.get("safety", dict, {}), "rig.safety", source))
    top.finish()
    return RigConfig(name, arms, cameras, safety, camera_serials=serials, camera_settings=camera_settings)


def load_rig(path: str | Path | None = None) -> RigConfig:
    """Read and validate a rig file; ``None`` gives the shipped original ALOHA build, the
    name of a shipped rig (``aloha_original``, ``aloha2``) that rig.

    Raises:
        RigError: the file is missing, is not TOML, or has a bad field.
    """
    path = default_rig_path() if path is None else Path(path)
    if not path.exists() and path.parent == Path() and path.suffix == "":
        path = default_rig_path().with_name(f"{path}.toml")
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise RigError(f"rig file {path} does not exist; pass --rig with an existing file "
                       f"or start from {default_rig_path()}") from None
    except tomllib.TOMLDecodeError as e:
        raise RigError(f"rig file {path} is not valid TOML: {e}") from None
    return replace(parse_rig(data, str(path)), source=path)


def default_rig_path() -> Path:
    """The shipped rig file of the original ALOHA build."""
    return Path(str(resources.files("alohakit") / "rigs" / "aloha_original.toml"))


def rig_to_dict(rig: RigConfig) -> dict[str, Any]:
    """The TOML document of a rig (the inverse of ``parse_rig``)."""
    arms = {}
    for key, a in rig.arms.items():
        gripper = {
            "joint_open": a.gripper_joint.open, "joint_close": a.gripper_joint.close,
            "position_open": a.gripper_position.open, "position_close": a.gripper_position.close,
        }
        if a.gesture_closed_below is not None:
            gripper["gesture_closed_below"] = a.gesture_closed_below
        arms[key] = {
            "role": a.role, "side": a.side, "port": a.port, **({"serial": a.serial} if a.serial else {}),
            "baudrate": a.baudrate, "gripper": gripper,
            "joints": {
                j.name: {"ids": list(j.ids), "model": j.model, "direction": j.direction,
                         "min": j.lower, "max": j.upper, "offset": j.offset}
                for j in a.joints
            },
        }
    s = rig.safety
    safety = {k: getattr(s, k) for k in SafetyConfig.__dataclass_fields__}
    serials = {"camera_serials": dict(rig.camera_serials)} if rig.camera_serials else {}
    if rig.camera_settings != CameraSettings():
        serials["camera_settings"] = settings_to_dict(rig.camera_settings)
    return {"name": rig.name, "safety": safety, "cameras": dict(rig.cameras), **serials, "arms": arms}


def save_rig(rig: RigConfig, path: str | Path) -> Path:
    """Write a rig file atomically (temporary file renamed into place)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(tomli_w.dumps(rig_to_dict(rig)))
    tmp.replace(path)
    return path
