"""Control tables of the Dynamixel X series motors used in ALOHA, as data.

Addresses and sizes from the ROBOTIS e-manual's control tables (https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/,
https://emanual.robotis.com/docs/en/dxl/x/xm540-w270/, https://emanual.robotis.com/docs/en/dxl/x/xl430-w250/, https://emanual.robotis.com/docs/en/dxl/x/xc430-w150/).
Names follow DynamixelSDK's and LeRobot's spelling (``Max_Position``, ``Input_Voltage``:
the e-manual's ``Max_Position_Limit``, ``Present_Input_Voltage``). XM430-W350 and XM540-W270 share one
table; XL430-W250 and XC430-W150 have no current sensing, so they lack Current_Limit and
Goal_Current, and address 126 is Present_Load (0.1 % units) instead of Present_Current.
Addresses 0..63 are EEPROM: the motor refuses writes there while torque is on.
"""

from __future__ import annotations

import difflib
import enum
from dataclasses import dataclass

EEPROM_END = 64  # addresses below are EEPROM (writable only with torque off)

#: Registers every X series motor here has: name -> (address, size in bytes).
_COMMON: dict[str, tuple[int, int]] = {
    "Model_Number": (0, 2),
    "Firmware_Version": (6, 1),
    "ID": (7, 1),
    "Baud_Rate": (8, 1),
    "Return_Delay_Time": (9, 1),
    "Drive_Mode": (10, 1),
    "Operating_Mode": (11, 1),
    "Secondary_ID": (12, 1),
    "Protocol_Type": (13, 1),
    "Homing_Offset": (20, 4),
    "Moving_Threshold": (24, 4),
    "Temperature_Limit": (31, 1),
    "Max_Voltage_Limit": (32, 2),
    "Min_Voltage_Limit": (34, 2),
    "PWM_Limit": (36, 2),
    "Velocity_Limit": (44, 4),
    "Max_Position": (48, 4),
    "Min_Position": (52, 4),
    "Shutdown": (63, 1),
    "Torque_Enable": (64, 1),
    "LED": (65, 1),
    "Status_Return_Level": (68, 1),
    "Registered_Instruction": (69, 1),
    "Hardware_Error_Status": (70, 1),
    "Velocity_I_Gain": (76, 2),
    "Velocity_P_Gain": (78, 2),
    "Position_D_Gain": (80, 2),
    "Position_I_Gain": (82, 2),
    "Position_P_Gain": (84, 2),
    "Feedforward_2nd_Gain": (88, 2),
    "Feedforward_1st_Gain": (90, 2),
    "Bus_Watchdog": (98, 1),
    "Goal_PWM": (100, 2),
    "Goal_Velocity": (104, 4),
    "Profile_Acceleration": (108, 4),
    "Profile_Velocity": (112, 4),
    "Goal_Position": (116, 4),
    "Realtime_Tick": (120, 2),
    "Moving": (122, 1),
    "Moving_Status": (123, 1),
    "Present_PWM": (124, 2),
    "Present_Velocity": (128, 4),
    "Present_Position": (132, 4),
    "Velocity_Trajectory": (136, 4),
    "Position_Trajectory": (140, 4),
    "Input_Voltage": (144, 2),
    "Present_Temperature": (146, 1),
}
_CURRENT_SENSING = {"Current_Limit": (38, 2), "Goal_Current": (102, 2), "Present_Current": (126, 2)}
_NO_CURRENT_SENSING = {"Present_Load": (126, 2)}


def _table(extra: dict[str, tuple[int, int]]) -> dict[str, tuple[int, int]]:
    return dict(sorted({**_COMMON, **extra}.items(), key=lambda item: item[1][0]))


XM_TABLE = _table(_CURRENT_SENSING)  # XM430-W350, XM540-W270
XL_TABLE = _table(_NO_CURRENT_SENSING)  # XL430-W250, XC430-W150

#: Model number -> model name (each model's e-manual page, "Model Number" at address 0).
MODEL_NAMES: dict[int, str] = {
    1020: "XM430-W350",
    1060: "XL430-W250",
    1070: "XC430-W150",
    1120: "XM540-W270",
}
MODEL_NUMBERS: dict[str, int] = {name: number for number, name in MODEL_NAMES.items()}
CONTROL_TABLES: dict[str, dict[str, tuple[int, int]]] = {
    "XM430-W350": XM_TABLE,
    "XM540-W270": XM_TABLE,
    "XL430-W250": XL_TABLE,
    "XC430-W150": XL_TABLE,
}

#: The signed measurements, which the host only reads.
_MEASURED = ("Present_PWM", "Present_Current", "Present_Load", "Present_Velocity", "Present_Position",
             "Velocity_Trajectory", "Position_Trajectory")
#: Registers holding two's-complement values (e-manual ranges reach below zero).
SIGNED = frozenset(
    {
        "Homing_Offset",
        "Bus_Watchdog",  # the motor sets it to -1 when the watchdog fires
        "Goal_PWM",
        "Goal_Current",
        "Goal_Velocity",
        "Goal_Position",  # negative in extended and current-based position modes
        *_MEASURED,
    }
)
#: Registers the host cannot write (status and measurements).
READ_ONLY = frozenset(
    {
        "Model_Number",
        "Firmware_Version",
        "Registered_Instruction",
        "Hardware_Error_Status",
        "Realtime_Tick",
        "Moving",
        "Moving_Status",
        *_MEASURED,
        "Input_Voltage",
        "Present_Temperature",
    }
)


class OperatingMode(enum.IntEnum):
    """Values of Operating_Mode (address 11)."""

    CURRENT = 0
    VELOCITY = 1
    POSITION = 3
    EXTENDED_POSITION = 4
    CURRENT_BASED_POSITION = 5
    PWM = 16


class HardwareError(enum.IntFlag):
    """Bits of Hardware_Error_Status (address 70). Bits 1, 6 and 7 are unused."""

    INPUT_VOLTAGE = 0x01
    OVERHEATING = 0x04
    ENCODER = 0x08
    ELECTRICAL_SHOCK = 0x10
    OVERLOAD = 0x20


#: Baud_Rate register value -> bits per second.
BAUD_RATES: dict[int, int] = {
    0: 9_600,
    1: 57_600,
    2: 115_200,
    3: 1_000_000,
    4: 2_000_000,
    5: 3_000_000,
    6: 4_000_000,
    7: 4_500_000,
}


@dataclass(frozen=True)
class Register:
    """One register of a control table."""

    name: str
    address: int
    size: int  # bytes, little-endian on the wire

    @property
    def signed(self) -> bool:
        return self.name in SIGNED

    @property
    def eeprom(self) -> bool:
        return self.address < EEPROM_END

    @property
    def writable(self) -> bool:
        return self.name not in READ_ONLY

    def encode(self, value: int) -> bytes:
        """Value -> little-endian bytes. Raises ValueError when out of the register's range."""
        bits = 8 * self.size
        low, high = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if self.signed else (0, (1 << bits) - 1)
        if not low <= int(value) <= high:
            raise ValueError(
                f"{self.name} holds {'signed' if self.signed else 'unsigned'} {bits}-bit values "
                f"({low}..{high}), got {value}"
            )
        return int(value).to_bytes(self.size, "little", signed=self.signed)

    def decode(self, data: bytes) -> int:
        return int.from_bytes(bytes(data), "little", signed=self.signed)


def model_name(model_number: int) -> str:
    """Model number -> name. Raises ValueError for a model alohakit has no table for."""
    try:
        return MODEL_NAMES[model_number]
    except KeyError:
        raise ValueError(
            f"unknown Dynamixel model number {model_number}; alohakit knows "
            + ", ".join(f"{n} ({name})" for n, name in MODEL_NAMES.items())
        ) from None


def control_table(model: int | str) -> dict[str, tuple[int, int]]:
    """Control table ``{name: (address, size)}`` of a model given by number or name."""
    name = model_name(model) if isinstance(model, int) else model
    if name not in CONTROL_TABLES:
        raise ValueError(f"unknown Dynamixel model {name!r}; choose from {sorted(CONTROL_TABLES)}")
    return CONTROL_TABLES[name]


def register(model: int | str, name: str) -> Register:
    """Look up a register by name. Raises ValueError listing the valid names on a typo."""
    table = control_table(model)
    if name not in table:
        label = model_name(model) if isinstance(model, int) else model
        close = difflib.get_close_matches(name, table, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"{label} has no register {name!r}{hint}; valid names: {', '.join(table)}")
    address, size = table[name]
    return Register(name, address, size)


def registers_in_span(model: int | str, start: int, end: int) -> list[Register]:
    """Registers lying wholly inside addresses [start, end), in address order."""
    return [
        Register(name, address, size)
        for name, (address, size) in control_table(model).items()
        if start <= address and address + size <= end
    ]
