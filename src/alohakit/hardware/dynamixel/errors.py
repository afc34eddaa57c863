"""The one place where Dynamixel status codes become exceptions.

Three kinds, all carrying ``port``, ``motor_id``, ``register`` and what came back:

* :class:`MotorCommError` (a ``ConnectionError``): no reply, a timeout, a CRC mismatch, a
  malformed packet, after the bus's bounded retries.
* :class:`MotorHardwareError` (a ``RuntimeError``): the alert bit was set; carries the
  decoded Hardware_Error_Status bits. The motor has torque off; only a reboot clears it.
* :class:`MotorRefusedError` (a ``RuntimeError``): the motor answered but refused the
  instruction (status error number: access, data range, data limit, ...).
"""

from __future__ import annotations

from dynamixel_sdk import robotis_def

from alohakit.hardware.dynamixel.protocol import ALERT_BIT, StatusError
from alohakit.hardware.dynamixel.registers import HardwareError

#: Result code (alongside the SDK's) for a status packet saying the motor got our packet
#: with a bad CRC: the instruction was garbled on the wire, so the bus retries it.
RESULT_MOTOR_CRC = -3100

#: dynamixel-sdk communication result -> what it means for the user.
_COMM_RESULTS = {
    RESULT_MOTOR_CRC: "the motor received the instruction with a bad CRC (noise on the bus)",
    robotis_def.COMM_PORT_BUSY: "the port is busy with another transaction",
    robotis_def.COMM_TX_FAIL: "the instruction could not be written to the port",
    robotis_def.COMM_RX_FAIL: "no status packet could be read",
    robotis_def.COMM_TX_ERROR: "the instruction packet was invalid",
    robotis_def.COMM_RX_TIMEOUT: "no reply before the timeout",
    robotis_def.COMM_RX_CORRUPT: "a corrupt reply (CRC mismatch or truncated packet)",
}

_STATUS_TEXT = {
    StatusError.RESULT_FAIL: "failed to process the instruction",
    StatusError.INSTRUCTION: "undefined instruction, or ACTION without REG_WRITE",
    StatusError.CRC: "the instruction arrived with a bad CRC",
    StatusError.DATA_RANGE: "the value is out of the register's range",
    StatusError.DATA_LENGTH: "the data is shorter than the register",
    StatusError.DATA_LIMIT: "the value exceeds the register's limit",
    StatusError.ACCESS: "the register cannot be written (read-only, or EEPROM with torque on)",
}

_HARDWARE_TEXT = {
    HardwareError.INPUT_VOLTAGE: "input voltage out of range (check the power supply)",
    HardwareError.OVERHEATING: "overheating (let it cool; reduce load)",
    HardwareError.ENCODER: "motor encoder malfunction",
    HardwareError.ELECTRICAL_SHOCK: "electrical shock / circuit fault",
    HardwareError.OVERLOAD: "overload (persistent load above the limit; lower Current_Limit)",
}


class MotorError(Exception):
    """Base of the motor bus errors: where it happened and what came back."""

    def __init__(self, message: str, *, port: str, motor_id: int | None, register: str | None):
        self.port = port
        self.motor_id = motor_id
        self.register = register
        where = f"port {port}, motor ID {motor_id}" + (f", register {register}" if register else "")
        super().__init__(f"{where}: {message}")


class MotorCommError(MotorError, ConnectionError):
    """Communication failed after the bus's retries. ``result`` is the SDK result code."""

    def __init__(self, message: str, *, port, motor_id, register, result: int | None = None):
        self.result = result
        super().__init__(message, port=port, motor_id=motor_id, register=register)


class MotorHardwareError(MotorError, RuntimeError):
    """The motor reports a hardware error; ``bits`` is the decoded Hardware_Error_Status."""

    def __init__(self, message: str, *, port, motor_id, register, bits: HardwareError):
        self.bits = bits
        super().__init__(message, port=port, motor_id=motor_id, register=register)


class MotorRefusedError(MotorError, RuntimeError):
    """The motor answered with an error number; ``status_error`` says which."""

    def __init__(self, message: str, *, port, motor_id, register, status_error: StatusError):
        self.status_error = status_error
        super().__init__(message, port=port, motor_id=motor_id, register=register)


def comm_error(result: int, attempts: int, *, port: str, motor_id, register) -> MotorCommError:
    """The exception for a failed transaction (SDK result code) after ``attempts`` tries."""
    what = _COMM_RESULTS.get(result, f"SDK result {result}")
    hint = (
        "check that the motor is powered and cabled, that its ID and baud rate match "
        "(`alohakit motors scan --port ...`), and that no other program holds the port"
    )
    return MotorCommError(
        f"{what} after {attempts} attempt(s); {hint}",
        port=port,
        motor_id=motor_id,
        register=register,
        result=result,
    )


def describe_hardware_error(bits: int) -> str:
    """Hardware_Error_Status value -> the named bits, e.g. 'overload (...)'."""
    names = [text for flag, text in _HARDWARE_TEXT.items() if bits & flag]
    return "; ".join(names) if names else f"no known bit set (status {bits:#04x})"


def hardware_error(bits: int, *, port: str, motor_id: int, register) -> MotorHardwareError:
    """The exception for a motor whose status had the alert bit, given register 70."""
    return MotorHardwareError(
        f"hardware error {describe_hardware_error(bits)}; torque is off until the motor is "
        f"rebooted (`alohakit motors reboot --port {port} --id {motor_id}`)",
        port=port,
        motor_id=motor_id,
        register=register,
        bits=HardwareError(bits & sum(HardwareError)),
    )


def refused_error(error: int, *, port: str, motor_id: int, register, eeprom: bool) -> MotorRefusedError:
    """The exception for a status error number (error byte without the alert bit)."""
    number = error & ~ALERT_BIT
    status = StatusError(number) if number in {int(s) for s in StatusError} else StatusError.RESULT_FAIL
    text = _STATUS_TEXT[status] if status == number else f"unknown status error number {number}"
    if status is StatusError.ACCESS and eeprom:
        text = (
            f"refused (access error): {register} is in EEPROM and can only be written with "
            f"torque off; write Torque_Enable 0 to motor {motor_id} first"
        )
    return MotorRefusedError(text, port=port, motor_id=motor_id, register=register, status_error=status)
