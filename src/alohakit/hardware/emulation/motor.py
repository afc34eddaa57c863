"""One emulated Dynamixel X series motor: its control table bytes and its physics.

The behaviour is documented in the package docstring (``hardware/emulation/__init__.py``), which serves a chain of these on
a pseudo-terminal; this module holds no I/O. Factory values and limits are the e-manual's
(addresses and units: the control tables, e.g. https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/).
"""

from __future__ import annotations

import logging
import math

from alohakit.hardware.dynamixel.protocol import ALERT_BIT, StatusError
from alohakit.hardware.dynamixel.registers import (
    BAUD_RATES,
    EEPROM_END,
    MODEL_NUMBERS,
    HardwareError,
    OperatingMode,
    Register,
    control_table,
    register,
)

log = logging.getLogger(__name__)

_TABLE_BYTES = 148  # the X series tables end with Present_Temperature at 146 (+ reserved)
_TICKS_PER_TURN = 4096
_VELOCITY_UNIT_RPM = 0.229
_CURRENT_UNITS_PER_TICK = 0.5  # emulated stiffness: 100 ticks of error ~ 50 x 2.69 mA
_LOAD_LIMIT = 1000  # Present_Load is in 0.1 % units
_POSITION_MODES = (
    OperatingMode.POSITION,
    OperatingMode.EXTENDED_POSITION,
    OperatingMode.CURRENT_BASED_POSITION,
)
_GOALS = ("Goal_PWM", "Goal_Current", "Goal_Velocity", "Goal_Position")
#: RAM registers the motor computes itself; a stored value for them is not applied at boot.
_MEASURED_HERE = frozenset({"Present_Position", "Present_Velocity", "Present_Current", "Present_Load",
                            "Moving", "Realtime_Tick", "Goal_Position", "Torque_Enable"})

#: Factory values (e-manual) that differ from 0; Baud_Rate and ID come from the emulator.
_DEFAULTS = {
    "Firmware_Version": 48,
    "Return_Delay_Time": 250,  # 500 us; ALOHA sets 0
    "Operating_Mode": int(OperatingMode.POSITION),
    "Secondary_ID": 255,  # 255: none
    "Protocol_Type": 2,
    "Moving_Threshold": 10,
    "Temperature_Limit": 80,
    "Max_Voltage_Limit": 160,
    "Min_Voltage_Limit": 95,
    "PWM_Limit": 885,
    "Velocity_Limit": 200,
    "Max_Position": 4095,
    "Shutdown": 52,  # overload, electrical shock, overheating
    "Status_Return_Level": 2,
    "Velocity_I_Gain": 1920,
    "Velocity_P_Gain": 100,
    "Position_P_Gain": 800,
    "Goal_PWM": 885,
    "Input_Voltage": 120,  # 12.0 V
    "Present_Temperature": 35,
}
_CURRENT_LIMITS = {"XM430-W350": 1193, "XM540-W270": 2047}
_MODES = {  # operating modes each model accepts
    "XM430-W350": frozenset(OperatingMode),
    "XM540-W270": frozenset(OperatingMode),
    "XL430-W250": frozenset(OperatingMode) - {OperatingMode.CURRENT, OperatingMode.CURRENT_BASED_POSITION},
    "XC430-W150": frozenset(OperatingMode) - {OperatingMode.CURRENT, OperatingMode.CURRENT_BASED_POSITION},
}


class EmulatedMotor:
    """One motor: its control table bytes and its physical state."""

    def __init__(self, motor_id: int, model: str, baud_value: int, time_constant_s: float, now: float,
                 stored: dict[str, int] | None = None):
        self.model = model
        self.table = control_table(model)
        self._registers = {name: Register(name, a, size) for name, (a, size) in self.table.items()}
        self.time_constant_s = time_constant_s
        self.memory = bytearray(_TABLE_BYTES)
        self.position = float(_TICKS_PER_TURN // 2)  # ticks; 2048 = 0 rad
        self.velocity = 0.0  # ticks/s
        self.updated_s = now
        self.last_comm_s = now
        self.booting_until_s = 0.0
        #: torque off: (ticks/s, resting tick) Present_Position drifts at until it rests (gravity)
        self.gravity: tuple[float, float] | None = None
        self.set("Model_Number", MODEL_NUMBERS[model])
        self.set("ID", motor_id)
        self.set("Baud_Rate", baud_value)
        for name, value in _DEFAULTS.items():
            self.set(name, value)
        if self.has("Current_Limit"):
            self.set("Current_Limit", _CURRENT_LIMITS[model])
        self._stored = dict(stored or {})
        for name, value in self._stored.items():  # the values this motor kept (EEPROM) or was given
            self.set(name, value)
        self.reset_ram()

    def reg(self, name: str) -> Register:
        if name not in self._registers:
            register(self.model, name)  # raises ValueError naming the valid registers
        return self._registers[name]

    def get(self, name: str) -> int:
        r = self.reg(name)
        return r.decode(self.memory[r.address : r.address + r.size])

    def set(self, name: str, value: int) -> None:
        r = self.reg(name)
        self.memory[r.address : r.address + r.size] = r.encode(value)

    def has(self, name: str) -> bool:
        return name in self.table

    @property
    def motor_id(self) -> int:
        return self.get("ID")

    def reset_ram(self) -> None:
        """RAM to power-on values (a reboot); EEPROM and the physical position stay."""
        self.memory[EEPROM_END:] = bytes(_TABLE_BYTES - EEPROM_END)
        for name, value in _DEFAULTS.items():
            if self.reg(name).address >= EEPROM_END:
                self.set(name, value)
        if self.has("Goal_Current"):
            self.set("Goal_Current", self.get("Current_Limit"))
        for name, value in self._stored.items():
            if self.reg(name).address >= EEPROM_END and name not in _MEASURED_HERE:
                self.set(name, value)
        self.set("Goal_Position", round(self.to_register(self.position)))
        self.velocity = 0.0
        self._publish()

    # --- physics -------------------------------------------------------------------------

    def to_register(self, shaft: float) -> float:
        """Shaft position (ticks) -> Present_Position: Drive_Mode bit 0 reverses the direction
        (a mirror about the centre tick here) and Homing_Offset is added
        (https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/#drive-mode10, #homing-offset20)."""
        reverse = self.get("Drive_Mode") & 1
        return (_TICKS_PER_TURN - shaft if reverse else shaft) + self.get("Homing_Offset")

    def to_shaft(self, value: float) -> float:
        """Present_Position or Goal_Position -> shaft position (the inverse of to_register)."""
        value -= self.get("Homing_Offset")
        return _TICKS_PER_TURN - value if self.get("Drive_Mode") & 1 else value

    def update(self, now: float) -> None:
        """Advance the motor to ``now``; fire the bus watchdog at its deadline if it expired."""
        watchdog = self.get("Bus_Watchdog")
        if watchdog > 0:
            deadline = self.last_comm_s + watchdog * 0.020
            if now > deadline:
                self._advance(max(deadline, self.updated_s))
                self.set("Goal_Position", round(self.to_register(self.position)))
                self.set("Bus_Watchdog", -1)
                log.info("emulated motor %d: bus watchdog fired, motor stopped", self.motor_id)
        self._advance(now)

    def _advance(self, now: float) -> None:
        dt = max(0.0, now - self.updated_s)
        self.updated_s = now
        mode = self.get("Operating_Mode")
        if not self.get("Torque_Enable") and self.gravity is not None:
            rate, floor = self.gravity  # Present_Position sags toward the table until it rests
            now_at = self.to_register(self.position)
            moved = min(now_at + rate * dt, floor) if rate > 0 else max(now_at + rate * dt, floor)
            self.velocity = (self.to_shaft(moved) - self.position) / dt if dt > 0 else 0.0
            self.position = self.to_shaft(moved)
        elif not self.get("Torque_Enable") or mode not in (*_POSITION_MODES, OperatingMode.VELOCITY):
            self.velocity = 0.0
        elif mode == OperatingMode.VELOCITY:
            sign = -1 if self.get("Drive_Mode") & 1 else 1
            self.velocity = sign * self.get("Goal_Velocity") * _VELOCITY_UNIT_RPM * _TICKS_PER_TURN / 60
            self.position += self.velocity * dt
        else:
            goal = self.to_shaft(self.get("Goal_Position"))
            # Exact first-order lag: x(t) = goal + (x0 - goal) exp(-t / tau).
            self.position = goal + (self.position - goal) * math.exp(-dt / self.time_constant_s)
            self.velocity = (goal - self.position) / self.time_constant_s
        self._publish()

    def _publish(self) -> None:
        """Write the Present_* registers from the physical state."""
        sign = -1 if self.get("Drive_Mode") & 1 else 1
        self.set("Present_Position", round(self.to_register(self.position)))
        velocity_units = sign * round(self.velocity * 60 / _TICKS_PER_TURN / _VELOCITY_UNIT_RPM)
        self.set("Present_Velocity", velocity_units)
        self.set("Moving", int(abs(velocity_units) > self.get("Moving_Threshold")))
        effort = 0.0
        if self.get("Torque_Enable") and self.get("Operating_Mode") in _POSITION_MODES:
            effort = (self.get("Goal_Position") - self.get("Present_Position")) * _CURRENT_UNITS_PER_TICK
        if self.has("Present_Current"):
            limit = self.get("Current_Limit")
            if self.get("Operating_Mode") == OperatingMode.CURRENT_BASED_POSITION:
                limit = min(limit, abs(self.get("Goal_Current")))
            self.set("Present_Current", round(max(-limit, min(limit, effort))))
        else:
            self.set("Present_Load", round(max(-_LOAD_LIMIT, min(_LOAD_LIMIT, effort))))
        self.set("Realtime_Tick", int(self.updated_s * 1000) % 32768)

    # --- instructions --------------------------------------------------------------------

    @property
    def error_byte(self) -> int:
        return ALERT_BIT if self.get("Hardware_Error_Status") else 0

    def read(self, address: int, length: int) -> tuple[int, bytes]:
        if length == 0 or address + length > _TABLE_BYTES:
            return StatusError.DATA_RANGE, b""
        return 0, bytes(self.memory[address : address + length])

    def split(self, address: int, data: bytes) -> list[tuple[Register, int]] | None:
        """The registers a write covers with their values; None if not whole registers."""
        regs = sorted(
            (Register(n, a, s) for n, (a, s) in self.table.items() if address <= a < address + len(data)),
            key=lambda r: r.address,
        )
        cursor = address
        for r in regs:
            if r.address != cursor:
                return None
            cursor += r.size
        if not regs or cursor != address + len(data):
            return None
        return [(r, r.decode(data[r.address - address : r.address - address + r.size])) for r in regs]

    def write(self, regs: list[tuple[Register, int]]) -> int:
        """Apply a write (all or nothing); returns 0 or a StatusError number."""
        for r, value in regs:
            error = self._check(r, value)
            if error:
                return error
        for r, value in regs:
            self._apply(r, value)
        return 0

    def _check(self, r: Register, value: int) -> int:
        if not r.writable or (r.eeprom and self.get("Torque_Enable")):
            return StatusError.ACCESS
        if r.name == "Operating_Mode" and value not in _MODES[self.model]:
            return StatusError.DATA_RANGE
        if r.name == "Baud_Rate" and value not in BAUD_RATES:
            return StatusError.DATA_RANGE
        if r.name in _GOALS and self.get("Bus_Watchdog") == -1:
            return StatusError.DATA_RANGE
        if (
            r.name == "Goal_Position"
            and self.get("Operating_Mode") == OperatingMode.POSITION
            and not self.get("Min_Position") <= value <= self.get("Max_Position")
        ):
            return StatusError.DATA_LIMIT
        return 0

    def _apply(self, r: Register, value: int) -> None:
        if r.name == "Torque_Enable":
            if self.get("Hardware_Error_Status"):
                return  # torque stays off until a reboot
            # Torque on keeps the last Goal_Position the motor was given (the hardware does
            # not reset it to the present position): a host that does not set the goal first
            # sees the arm jump to it.
        self.set(r.name, value)
        self._publish()

    def place(self, ticks: float) -> None:
        """Move the motor by hand to ``ticks`` as Present_Position would read them."""
        self.position = float(self.to_shaft(ticks))
        self.velocity = 0.0
        self._publish()

    def overload(self) -> None:
        self.set("Hardware_Error_Status", self.get("Hardware_Error_Status") | HardwareError.OVERLOAD)
        self.set("Torque_Enable", 0)
        self._publish()



def check_chain(motors: dict[int, str], baudrate: int, secondary: dict[int, int], time_constant_s: float,
                stored: dict[int, dict[str, int]]) -> int:
    """ValueError naming what is wrong with an emulated chain's options; returns the
    Baud_Rate register value of ``baudrate``."""
    bauds = {bps: value for value, bps in BAUD_RATES.items()}
    if baudrate not in bauds:
        raise ValueError(f"baudrate {baudrate} is not a Dynamixel rate; choose from {sorted(bauds)}")
    if not motors:
        raise ValueError("an emulated chain needs at least one motor")
    for motor_id, model in motors.items():
        if not 0 <= motor_id <= 252:
            raise ValueError(f"motor ID must be 0..252, got {motor_id}")
        control_table(model)  # ValueError naming the known models
    for shadow, master in secondary.items():
        if shadow not in motors:
            raise ValueError(f"secondary: shadow ID {shadow} is not among the motors {sorted(motors)}")
        if not 0 <= master <= 252 or master == shadow:
            raise ValueError(f"secondary: master ID for {shadow} must be another ID 0..252, got {master}")
    if time_constant_s <= 0:
        raise ValueError(f"time_constant_s must be > 0, got {time_constant_s}")
    for motor_id, values in stored.items():
        if motor_id not in motors:
            raise ValueError(f"stored: motor ID {motor_id} is not among the motors {sorted(motors)}")
        for name in values:
            register(motors[motor_id], name)  # ValueError naming the valid registers
    return bauds[baudrate]
