"""The motor chain emulator on a real pseudo-terminal, spoken to with raw pyserial and
alohakit's own packet encoder (independent of dynamixel-sdk, which test_bus.py uses)."""

from __future__ import annotations

import math
import time

import pytest
import serial

from alohakit.hardware.emulation.chain import MotorChainEmulator
from alohakit.hardware.dynamixel.protocol import (
    ALERT_BIT,
    BROADCAST_ID,
    Instruction,
    PacketError,
    PacketReader,
    StatusError,
    encode_instruction,
    sync_read_params,
)
from alohakit.hardware.dynamixel.registers import HardwareError, OperatingMode, register


def _le(value: int, size: int, signed: bool = False) -> bytes:
    return value.to_bytes(size, "little", signed=signed)


class Host:
    """A bare host: writes packets, collects replies until enough arrived or a deadline."""

    def __init__(self, port: str, baudrate: int = 1_000_000):
        self.ser = serial.Serial(port, baudrate=baudrate, timeout=0.01)

    def send(self, motor_id: int, instruction: int, params: bytes = b"", replies: int = 1, wait_s: float = 0.5):
        self.ser.reset_input_buffer()
        self.ser.write(encode_instruction(motor_id, instruction, params))
        reader, out = PacketReader(), []
        deadline = time.monotonic() + wait_s
        while len(out) < replies and time.monotonic() < deadline:
            out += [packet for _, packet in reader.feed(self.ser.read(256))]
        return out

    def raw(self, data: bytes, n_bytes: int, wait_s: float = 0.5) -> bytes:
        """Write raw bytes; read until ``n_bytes`` came back or the deadline."""
        self.ser.reset_input_buffer()
        self.ser.write(data)
        out = b""
        deadline = time.monotonic() + wait_s
        while len(out) < n_bytes and time.monotonic() < deadline:
            out += self.ser.read(n_bytes - len(out))
        return out

    def read(self, motor_id: int, name: str, model: str = "XM430-W350"):
        reg = register(model, name)
        (status,) = self.send(motor_id, Instruction.READ, _le(reg.address, 2) + _le(reg.size, 2))
        return status.error, reg.decode(status.params) if status.params else None

    def write(self, motor_id: int, name: str, value: int, model: str = "XM430-W350") -> int:
        reg = register(model, name)
        (status,) = self.send(motor_id, Instruction.WRITE, _le(reg.address, 2) + reg.encode(value))
        return status.error

    def close(self):
        self.ser.close()


@pytest.fixture
def chain():
    motors = {1: "XM430-W350", 2: "XM430-W350", 3: "XM430-W350", 7: "XL430-W250"}
    with MotorChainEmulator(motors, secondary={3: 2}, boot_s=0.3) as emu:
        host = Host(emu.port)
        yield emu, host
        host.close()


def test_read_reply_is_the_e_manual_vector(chain):
    emu, host = chain
    emu.set_position(1, 166)
    reply = host.raw(bytes.fromhex("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15"), 15)
    assert reply == bytes.fromhex("FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0")


MODELS = [("XM430-W350", 1020), ("XL430-W250", 1060), ("XM540-W270", 1120), ("XC430-W150", 1070)]


@pytest.mark.parametrize("model, number", MODELS)
def test_ping_answers_model_number(model, number):
    with MotorChainEmulator({5: model}) as emu:
        host = Host(emu.port)
        (status,) = host.send(5, Instruction.PING)
        host.close()
    assert (status.motor_id, status.error, int.from_bytes(status.params[:2], "little")) == (5, 0, number)


def test_broadcast_ping_and_sync_read_answer_in_order(chain):
    emu, host = chain
    statuses = host.send(BROADCAST_ID, Instruction.PING, replies=4)
    assert [s.motor_id for s in statuses] == [1, 2, 3, 7]
    for motor_id, ticks in [(1, 100), (2, -2000), (7, 4000)]:
        emu.set_position(motor_id, ticks)
    statuses = host.send(BROADCAST_ID, Instruction.SYNC_READ, sync_read_params(132, 4, [7, 1, 2]), replies=3)
    assert [(s.motor_id, int.from_bytes(s.params, "little", signed=True)) for s in statuses] == [
        (7, 4000), (1, 100), (2, -2000)
    ]
    assert emu.transactions[-1].replies == 3


def test_first_order_response_to_a_goal():
    tau = 0.2
    with MotorChainEmulator({1: "XM430-W350"}, time_constant_s=tau) as emu:
        host = Host(emu.port)
        assert host.write(1, "Torque_Enable", 1) == 0
        assert host.read(1, "Goal_Position") == (0, 2048)  # torque on: goal = present, no jump
        t0 = time.monotonic()
        assert host.write(1, "Goal_Position", 3048) == 0
        t1 = time.monotonic()
        time.sleep(0.1)
        before = time.monotonic()
        (status,) = host.send(1, Instruction.READ, _le(128, 2) + _le(8, 2))  # velocity and position, one update
        after = time.monotonic()
        host.close()
    velocity = int.from_bytes(status.params[:4], "little", signed=True)
    position = int.from_bytes(status.params[4:], "little", signed=True)

    def expected(t):  # the goal was applied somewhere in [t0, t1]
        return 3048 - 1000 * math.exp(-t / tau)

    assert expected(before - t1) - 1 <= position <= expected(after - t0) + 1
    # velocity: the lag's derivative (3048 - x) / tau ticks/s, in 0.229 rpm units
    assert velocity == pytest.approx((3048 - position) / tau * 60 / 4096 / 0.229, abs=2)


def test_current_follows_the_error_and_its_limit():
    with MotorChainEmulator({1: "XM430-W350"}, time_constant_s=1000.0) as emu:
        host = Host(emu.port)
        assert host.write(1, "Operating_Mode", OperatingMode.CURRENT_BASED_POSITION) == 0
        assert host.write(1, "Goal_Current", 40) == 0
        assert host.write(1, "Torque_Enable", 1) == 0
        assert host.write(1, "Goal_Position", 48) == 0  # 2000 ticks below: pushes hard negative
        assert host.read(1, "Present_Current") == (0, -40)  # clipped to Goal_Current
        assert host.write(1, "Torque_Enable", 0) == 0
        assert host.read(1, "Present_Current") == (0, 0)
        host.close()


def test_velocity_mode_integrates_goal_velocity(chain):
    emu, host = chain
    assert host.write(1, "Operating_Mode", OperatingMode.VELOCITY) == 0
    assert host.write(1, "Torque_Enable", 1) == 0
    assert host.write(1, "Goal_Velocity", -100) == 0
    time.sleep(0.1)
    assert host.read(1, "Present_Velocity") == (0, -100)
    assert host.read(1, "Present_Position")[1] < 2048 - 100  # -100 units ~ -156 ticks/s


def test_eeprom_write_refused_while_torque_on(chain):
    emu, host = chain
    assert host.write(1, "Torque_Enable", 1) == 0
    assert host.write(1, "Operating_Mode", OperatingMode.CURRENT_BASED_POSITION) == StatusError.ACCESS
    assert emu.register(1, "Operating_Mode") == OperatingMode.POSITION
    assert host.write(1, "Torque_Enable", 0) == 0
    assert host.write(1, "Operating_Mode", OperatingMode.CURRENT_BASED_POSITION) == 0
    assert emu.register(1, "Operating_Mode") == OperatingMode.CURRENT_BASED_POSITION
    # the XL430 has no current-based position mode
    assert host.write(7, "Operating_Mode", OperatingMode.CURRENT_BASED_POSITION, "XL430-W250") == StatusError.DATA_RANGE


def test_read_only_and_limits_refused(chain):
    emu, host = chain
    assert host.write(1, "Present_Position", 5) == StatusError.ACCESS
    assert host.write(1, "Max_Position", 3000) == 0
    assert host.write(1, "Torque_Enable", 1) == 0
    assert host.write(1, "Goal_Position", 3500) == StatusError.DATA_LIMIT
    assert emu.register(1, "Goal_Position") == 2048
    # a write that does not cover whole registers
    (status,) = host.send(1, Instruction.WRITE, _le(117, 2) + b"\x01")
    assert status.error == StatusError.DATA_LENGTH


def test_writes_are_logged_including_each_motor_of_a_sync_write(chain):
    emu, host = chain
    host.write(1, "Torque_Enable", 1)
    params = _le(116, 2) + _le(4, 2) + bytes([1]) + _le(1000, 4) + bytes([2]) + _le(-5, 4, signed=True)
    assert host.send(BROADCAST_ID, Instruction.SYNC_WRITE, params, replies=0, wait_s=0) == []
    emu.drain()  # no reply to wait for
    assert emu.writes == [(1, "Torque_Enable", 1), (1, "Goal_Position", 1000), (2, "Goal_Position", -5)]
    assert emu.register(1, "Goal_Position") == 1000
    assert emu.register(2, "Goal_Position") == 2048  # logged as received, refused: below Min_Position


def test_shadow_follows_master_and_stays_quiet(chain):
    emu, host = chain
    assert emu.register(3, "Secondary_ID") == 2
    assert len(host.send(2, Instruction.PING, replies=2, wait_s=0.1)) == 1  # only the master answers
    assert host.write(2, "Torque_Enable", 1) == 0
    assert host.write(2, "Goal_Position", 2500) == 0
    assert emu.register(3, "Torque_Enable") == 1 and emu.register(3, "Goal_Position") == 2500
    assert emu.writes == [(2, "Torque_Enable", 1), (2, "Goal_Position", 2500)]  # logged once
    (own,) = host.send(3, Instruction.PING)  # still answers its own ID
    assert own.motor_id == 3


def test_overload_alerts_until_reboot(chain):
    emu, host = chain
    host.write(1, "Torque_Enable", 1)
    emu.trigger_overload(1)
    error, value = host.read(1, "Hardware_Error_Status")
    assert error == ALERT_BIT and value == HardwareError.OVERLOAD
    assert host.send(1, Instruction.PING)[0].error == ALERT_BIT
    assert host.write(1, "Torque_Enable", 1) == ALERT_BIT  # accepted on the wire, torque stays off
    assert emu.register(1, "Torque_Enable") == 0
    assert host.read(2, "Hardware_Error_Status") == (0, 0)  # the others are fine
    (status,) = host.send(1, Instruction.REBOOT)
    assert status.error == ALERT_BIT  # answered before rebooting
    assert host.send(1, Instruction.PING, wait_s=0.02) == []  # booting (boot_s = 0.3)
    time.sleep(0.3)
    assert host.read(1, "Hardware_Error_Status") == (0, 0)
    assert host.write(1, "Torque_Enable", 1) == 0 and emu.register(1, "Torque_Enable") == 1


def test_bus_watchdog_stops_the_motor(chain):
    emu, host = chain
    assert host.write(1, "Torque_Enable", 1) == 0
    assert host.write(1, "Bus_Watchdog", 5) == 0  # 100 ms
    assert host.write(1, "Goal_Position", 3000) == 0
    time.sleep(0.3)  # the host goes quiet
    assert host.read(1, "Bus_Watchdog") == (0, -1)
    frozen = emu.register(1, "Goal_Position")
    assert 2048 < frozen < 3000 and emu.register(1, "Torque_Enable") == 1
    time.sleep(0.05)
    assert abs(emu.register(1, "Present_Position") - frozen) <= 1  # stopped where it was
    assert host.write(1, "Goal_Position", 3000) == StatusError.DATA_RANGE
    assert host.write(1, "Bus_Watchdog", 0) == 0  # clears the watchdog error
    assert host.write(1, "Goal_Position", 3000) == 0


def test_faults_on_demand(chain):
    emu, host = chain
    emu.inject("drop_reply", motor_id=1)
    assert host.send(1, Instruction.PING, wait_s=0.05) == []
    assert len(host.send(1, Instruction.PING)) == 1  # count=1: only one reply lost

    emu.inject("corrupt_crc", motor_id=1, count=2)
    reply = host.raw(encode_instruction(1, Instruction.PING), 14)
    assert isinstance(PacketReader().feed(reply)[0][1], PacketError)

    emu.inject("late_reply", motor_id=2)
    start = time.monotonic()
    assert len(host.send(2, Instruction.PING)) == 1
    assert time.monotonic() - start >= emu.late_reply_s

    emu.clear_faults()
    emu.inject("silent", motor_id=1)
    for _ in range(3):
        assert host.send(1, Instruction.PING, wait_s=0.03) == []
    assert len(host.send(2, Instruction.PING)) == 1
    emu.clear_faults()
    assert len(host.send(1, Instruction.PING)) == 1
    with pytest.raises(ValueError, match="unknown fault"):
        emu.inject("explode")


def test_corrupt_instruction_gets_crc_error_status(chain):
    _, host = chain
    raw = bytearray(encode_instruction(1, Instruction.PING))
    raw[-1] ^= 0x55
    ((_, status),) = PacketReader().feed(host.raw(bytes(raw), 11))
    assert status.error == StatusError.CRC


def test_wrong_baud_rate_gets_no_answer(chain):
    _, host = chain
    host.ser.baudrate = 57_600
    assert host.send(1, Instruction.PING, wait_s=0.05) == []
    host.ser.baudrate = 1_000_000
    assert len(host.send(1, Instruction.PING)) == 1


def test_wire_time_of_a_sync_read(chain):
    emu, host = chain
    for motor_id in (1, 2):
        host.write(motor_id, "Return_Delay_Time", 0)
    host.send(BROADCAST_ID, Instruction.SYNC_READ, sync_read_params(126, 10, [1, 2]), replies=2)
    record = emu.transactions[-1]
    # 14 + 2 IDs in; per motor a status of 11 + 10 bytes out; 10 bits a byte at 1 Mbps
    assert (record.bytes_in, record.bytes_out, record.replies) == (16, 42, 2)
    assert record.wire_s == pytest.approx(58 * 10 / 1e6)
    assert emu.bus_time_s(16, 42, return_delays_us=1000) == pytest.approx(58e-5 + 1e-3)


def test_constructor_validates():
    with pytest.raises(ValueError, match="XM430-W350"):
        MotorChainEmulator({1: "XM999"})
    with pytest.raises(ValueError, match="not a Dynamixel rate"):
        MotorChainEmulator({1: "XM430-W350"}, baudrate=12345)
    with pytest.raises(ValueError, match="shadow ID 4"):
        MotorChainEmulator({1: "XM430-W350"}, secondary={4: 1})
