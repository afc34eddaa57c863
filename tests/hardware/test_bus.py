"""DynamixelBus (dynamixel-sdk underneath) against the emulator on a real pseudo-terminal:
every call of the bus contract, retries on dropped and corrupt replies, and the errors."""

from __future__ import annotations

import time

import numpy as np
import pytest

from alohakit.hardware.dynamixel.bus import DynamixelBus
from alohakit.hardware.emulation.chain import MotorChainEmulator
from alohakit.hardware.dynamixel.errors import MotorCommError, MotorError, MotorHardwareError, MotorRefusedError
from alohakit.hardware.dynamixel.protocol import Instruction, StatusError
from alohakit.hardware.dynamixel.registers import HardwareError, OperatingMode

ARM = {1: "XM540-W270", 2: "XM540-W270", 3: "XM540-W270", 4: "XM540-W270", 5: "XM540-W270",
       6: "XM540-W270", 7: "XM430-W350", 8: "XM430-W350", 9: "XM430-W350"}  # a ViperX follower
SHADOWS = {3: 2, 5: 4}


@pytest.fixture
def emu():
    with MotorChainEmulator(ARM, secondary=SHADOWS) as emulator:
        yield emulator


@pytest.fixture
def bus(emu):
    # 50 ms rather than 10: the host and the emulator share two loaded cores here
    with DynamixelBus(emu.port, timeout_ms=50) as b:
        yield b


def _count(emu, instruction, motor_id=None):
    return sum(t.instruction == instruction and motor_id in (None, t.motor_id) for t in emu.transactions)


def test_ping_and_scan(emu, bus):
    assert bus.ping(1) == 1120 and bus.ping(9) == 1020
    assert bus.scan([1, 7, 10, 11]) == {1: 1120, 7: 1020}  # per-ID pings
    assert bus.scan() == {i: (1120 if i <= 6 else 1020) for i in range(1, 10)}  # broadcast ping
    assert _count(emu, Instruction.PING, 0xFE) == 1
    with pytest.raises(MotorCommError):
        bus.ping(42)


def test_read_write_signed(emu, bus):
    emu.set_position(1, -1234)
    assert bus.read(1, "Present_Position") == -1234
    bus.write(1, "Torque_Enable", 1)
    assert emu.register(1, "Torque_Enable") == 1
    bus.write(1, "Bus_Watchdog", 0)
    bus.write(1, "Goal_Current", -300)
    assert bus.read(1, "Goal_Current") == -300
    assert emu.writes[-3:] == [(1, "Torque_Enable", 1), (1, "Bus_Watchdog", 0), (1, "Goal_Current", -300)]
    with pytest.raises(ValueError, match="did you mean 'Present_Position'"):
        bus.read(1, "Present_Positon")
    with pytest.raises(ValueError, match="read-only"):
        bus.write(1, "Present_Position", 0)
    with pytest.raises(ValueError, match="-32768..32767"):
        bus.write(1, "Goal_Current", 40000)


def test_sync_read_is_one_packet_in_ids_order(emu, bus):
    for motor_id in ARM:
        emu.set_position(motor_id, 100 * motor_id - 300)
    ids = [9, 1, 4, 7]
    before = _count(emu, Instruction.SYNC_READ)
    positions = bus.sync_read(ids, "Present_Position")
    assert positions.dtype == np.int64 and positions.tolist() == [600, -200, 100, 400]
    assert _count(emu, Instruction.SYNC_READ) - before == 1 + bus.retries_used


def test_sync_read_span_decodes_each_register():
    # a slow lag (tau 1000 s) keeps the values still while they are read
    with MotorChainEmulator({1: "XM430-W350", 2: "XM430-W350", 3: "XM540-W270"}, time_constant_s=1000.0) as emu, \
            DynamixelBus(emu.port, timeout_ms=50) as bus:
        bus.write(1, "Operating_Mode", OperatingMode.VELOCITY)
        bus.write(1, "Torque_Enable", 1)
        bus.write(1, "Goal_Velocity", -50)
        bus.write(2, "Operating_Mode", OperatingMode.CURRENT_BASED_POSITION)
        bus.write(2, "Goal_Current", 30)
        bus.write(2, "Torque_Enable", 1)
        bus.write(2, "Goal_Position", 4000)
        emu.set_position(3, -1234)
        before = _count(emu, Instruction.SYNC_READ)
        span = bus.sync_read_span([1, 2, 3], "Present_Current", "Present_Position")
        assert _count(emu, Instruction.SYNC_READ) - before == 1 + bus.retries_used
        record = emu.transactions[-1]
    assert list(span) == ["Present_Current", "Present_Velocity", "Present_Position"]
    assert span["Present_Current"].tolist() == [0, 30, 0]
    assert span["Present_Velocity"].tolist() == [-50, 0, 0]
    assert span["Present_Position"][2] == -1234
    # addresses 126..135; bytes_out is 3 x (11 + 10) plus any byte stuffing the values need
    assert record.bytes_in == 14 + 3 and record.replies == 3 and record.bytes_out >= 3 * 21


def test_stuffed_reply_decodes(emu, bus):
    bus.write(1, "Profile_Velocity", 2**32 - 1)  # FF FF FF FF
    bus.write(1, "Goal_Position", 253)  # FD 00 00 00: the span holds FF FF FD
    span = bus.sync_read_span([1], "Profile_Velocity", "Goal_Position")
    assert {name: v.tolist() for name, v in span.items()} == {"Profile_Velocity": [2**32 - 1], "Goal_Position": [253]}
    assert emu.transactions[-1].bytes_out == 11 + 8 + 1  # one stuffing byte on the wire


def test_sync_write_is_one_packet_per_motor_logged(emu, bus):
    ids = [1, 2, 4, 6]
    for motor_id in ids:
        bus.write(motor_id, "Torque_Enable", 1)
    before = _count(emu, Instruction.SYNC_WRITE)
    bus.sync_write(ids, "Goal_Position", np.array([1000, 1100, 1200, 1300]))
    emu.drain()  # no reply to wait for
    assert _count(emu, Instruction.SYNC_WRITE) - before == 1
    assert emu.writes[-4:] == [(1, "Goal_Position", 1000), (2, "Goal_Position", 1100),
                               (4, "Goal_Position", 1200), (6, "Goal_Position", 1300)]
    assert emu.register(3, "Goal_Position") == 1100 and emu.register(5, "Goal_Position") == 1200  # shadows
    with pytest.raises(ValueError, match="integer values"):
        bus.sync_write(ids, "Goal_Position", [1.5, 2.0, 3.0, 4.0])
    with pytest.raises(ValueError, match="4 integer values"):
        bus.sync_write(ids, "Goal_Position", [1, 2])
    with pytest.raises(ValueError, match="motor 2: Goal_Position"):
        bus.sync_write(ids, "Goal_Position", [0, 2**40, 0, 0])


@pytest.mark.parametrize("fault", ["drop_reply", "corrupt_crc", "late_reply"])
def test_bad_reply_is_retried(emu, fault):
    with DynamixelBus(emu.port, timeout_ms=10) as bus:
        emu.set_position(2, 777)
        emu.set_position(7, 555)
        emu.inject(fault, motor_id=2)
        assert bus.read(2, "Present_Position") == 777
        emu.inject(fault, motor_id=7)
        assert bus.sync_read([1, 7, 8], "Present_Position").tolist() == [2048, 555, 2048]
        # a (late) reply to a failed attempt is not taken for a later answer
        assert bus.read(2, "Goal_Position") == 2048 and bus.read(2, "Present_Position") == 777
        if fault != "late_reply":  # a host descheduled past the late reply may accept it
            assert bus.retries_used >= 2


def test_silent_motor_raises_after_bounded_retries(emu):
    with DynamixelBus(emu.port, timeout_ms=10, retries=2) as bus:
        bus.ping(4)
        emu.inject("silent", motor_id=4)
        reads_before = _count(emu, Instruction.READ, 4)
        with pytest.raises(MotorCommError) as info:
            bus.read(4, "Present_Position")
        assert _count(emu, Instruction.READ, 4) - reads_before == 3  # 1 + retries, then stop
        error = info.value
        assert (error.port, error.motor_id, error.register) == (emu.port, 4, "Present_Position")
        assert f"port {emu.port}, motor ID 4, register Present_Position" in str(error)
        assert "no reply before the timeout after 3 attempt(s)" in str(error)
        with pytest.raises(MotorCommError) as info:
            bus.sync_read([1, 4, 6], "Present_Position")
        assert info.value.motor_id == 4  # the motor that did not answer, not the first one
        emu.clear_faults()
        assert bus.read(4, "Present_Position") == 2048


def test_bus_recovers_from_an_interrupted_transaction(emu, bus, monkeypatch):
    def interrupted(*args):
        raise KeyboardInterrupt  # Ctrl-C after the SDK marked the port busy

    port = bus._port
    monkeypatch.setattr(port, "readPort", interrupted)
    with pytest.raises(KeyboardInterrupt):
        bus.read(1, "Present_Position")
    assert port.is_using  # the SDK's flag is left set
    monkeypatch.undo()
    bus.write(1, "Torque_Enable", 0)  # the shutdown path still reaches the motor
    assert bus.read(1, "Present_Position") == 2048


def test_overload_is_reported_with_decoded_bits_and_reboot_clears_it(emu, bus):
    bus.write(9, "Torque_Enable", 1)
    emu.trigger_overload(9)
    for call in (lambda: bus.read(9, "Present_Position"), lambda: bus.write(9, "Torque_Enable", 1),
                 lambda: bus.sync_read([8, 9], "Present_Position")):
        with pytest.raises(MotorHardwareError) as info:
            call()
        assert info.value.motor_id == 9 and info.value.bits == HardwareError.OVERLOAD
        assert "overload" in str(info.value) and "reboot" in str(info.value)
    assert bus.hardware_error(9) == HardwareError.OVERLOAD and bus.hardware_error(8) == HardwareError(0)
    assert bus.ping(9) == 1020  # still answers a ping
    bus.reboot(9)  # returns once the motor answers again
    assert bus.hardware_error(9) == HardwareError(0)
    bus.write(9, "Torque_Enable", 1)
    assert bus.read(9, "Torque_Enable") == 1


def test_eeprom_write_with_torque_on_is_refused_clearly(emu, bus):
    bus.write(7, "Torque_Enable", 1)
    with pytest.raises(MotorRefusedError) as info:
        bus.write(7, "Operating_Mode", OperatingMode.CURRENT_BASED_POSITION)
    assert info.value.status_error == StatusError.ACCESS
    assert "EEPROM" in str(info.value) and "Torque_Enable 0" in str(info.value)
    bus.write(7, "Torque_Enable", 0)
    bus.write(7, "Operating_Mode", OperatingMode.CURRENT_BASED_POSITION)
    assert emu.register(7, "Operating_Mode") == OperatingMode.CURRENT_BASED_POSITION
    bus.write(7, "Operating_Mode", OperatingMode.POSITION)
    bus.write(7, "Torque_Enable", 1)
    with pytest.raises(MotorRefusedError) as info:  # position mode checks Min/Max_Position
        bus.write(7, "Goal_Position", 5000)
    assert info.value.status_error == StatusError.DATA_LIMIT


def test_watchdog_value_reads_signed(emu, bus):
    bus.write(1, "Torque_Enable", 1)
    bus.write(1, "Bus_Watchdog", 1)  # 20 ms
    time.sleep(0.06)
    assert bus.read(1, "Bus_Watchdog") == -1
    with pytest.raises(MotorRefusedError):
        bus.write(1, "Goal_Position", 3000)


def test_models_without_current_sensing():
    with MotorChainEmulator({1: "XL430-W250", 2: "XM430-W350"}) as emu, DynamixelBus(emu.port, timeout_ms=50) as bus:
        assert bus.read(1, "Present_Load") == 0
        with pytest.raises(ValueError, match="XL430-W250 has no register 'Present_Current'"):
            bus.sync_read([1, 2], "Present_Current")
        assert bus.sync_read([1, 2], "Present_Position").tolist() == [2048, 2048]


def test_wrong_baud_rate_finds_nothing(emu):
    with DynamixelBus(emu.port, baudrate=57_600, timeout_ms=10) as bus:
        assert bus.scan(range(1, 10)) == {}


def test_port_errors():
    with pytest.raises(ConnectionError, match="cannot open motor bus port /dev/nonexistent"):
        DynamixelBus("/dev/nonexistent").open()
    with pytest.raises(ConnectionError, match="not open"):
        DynamixelBus("/dev/null").read(1, "ID")
    with pytest.raises(ValueError, match="baudrate"):
        DynamixelBus("/dev/null", baudrate=1234)
    with pytest.raises(ValueError, match="retries"):
        DynamixelBus("/dev/null", retries=-1)
    assert issubclass(MotorCommError, ConnectionError) and issubclass(MotorHardwareError, RuntimeError)
    assert issubclass(MotorRefusedError, MotorError)
