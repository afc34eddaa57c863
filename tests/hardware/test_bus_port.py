"""The bus's port (hardware/dynamixel/port.py) against the emulator: the USB latency timer
read from a fake sysfs tree and lowered, refused or allowed for; stale input discarded;
replies of the wrong length retried, never decoded."""

from __future__ import annotations

import dynamixel_sdk
import numpy as np
import pytest

from alohakit.hardware.dynamixel import port as port_module
from alohakit.hardware.dynamixel.bus import DynamixelBus
from alohakit.hardware.dynamixel.port import UsbLatencyError, latency_timer_path
from alohakit.hardware.emulation.chain import MotorChainEmulator

ARM = {1: "XM540-W270", 2: "XM540-W270", 7: "XM430-W350"}


def test_latency_timer_is_found_through_the_symlink_and_lowered(tmp_path):
    sysfs = tmp_path / "sys"
    with MotorChainEmulator(ARM, latency_timer_ms=16, sysfs_root=sysfs) as emu:
        link = tmp_path / "ttyDXL_follower_left"
        link.symlink_to(emu.port)
        assert latency_timer_path(str(link), sysfs).read_text().strip() == "16"
        with DynamixelBus(str(link), sysfs_root=sysfs) as bus:  # the 10 ms default timeout
            assert bus.latency_ms == 1
            assert latency_timer_path(str(link), sysfs).read_text().strip() == "1"
            assert bus.ping(1) == 1120


def test_a_latency_timer_that_cannot_be_lowered_is_refused_with_the_udev_rule(tmp_path, monkeypatch):
    def refuse(path, ms):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(port_module, "write_latency_timer", refuse)
    with MotorChainEmulator(ARM, latency_timer_ms=16, sysfs_root=tmp_path) as emu:
        with pytest.raises(UsbLatencyError, match=r'ATTR\{device/latency_timer\}="1"') as info:
            DynamixelBus(emu.port, sysfs_root=tmp_path).open()
        assert isinstance(info.value, ConnectionError) and "16 ms" in str(info.value)
        assert "alohakit setup --rig FILE --write" in str(info.value)  # the verb that writes the rules
        # allowed: the timeouts cover the 16 ms the replies wait (the 10 ms default alone would not)
        with DynamixelBus(emu.port, sysfs_root=tmp_path, allow_slow_usb=True, retries=0) as bus:
            assert bus.latency_ms == 16
            for _ in range(5):
                assert list(bus.sync_read([1, 2, 7], "Present_Position")) == [2048] * 3


def test_stale_input_is_discarded_even_with_an_sdk_that_only_flushes_output(monkeypatch):
    # dynamixel-sdk before 4.0.5: clearPort() flushed the output, stale replies stayed
    monkeypatch.setattr(dynamixel_sdk.PortHandler, "clearPort", lambda self: self.ser.flush())
    with MotorChainEmulator(ARM) as emu, DynamixelBus(emu.port, timeout_ms=50) as bus:
        assert bus.read(1, "Present_Position") == 2048
        emu.set_position(1, 3000)
        emu.inject("stale_reply", motor_id=1, count=2)  # the old answer, waiting in the input
        emu.drain()
        assert bus.read(1, "Present_Position") == 3000
        assert list(bus.sync_read([1], "Present_Position")) == [3000]


def test_a_too_long_reply_is_retried_not_decoded():
    with MotorChainEmulator(ARM) as emu, DynamixelBus(emu.port, timeout_ms=50) as bus:
        emu.set_position(1, 3000)
        bus.ping(1), bus.ping(2), bus.ping(7)
        emu.inject("long_reply", motor_id=1)
        assert bus.read(1, "Present_Position") == 3000
        assert bus.retries_used == 1
        emu.inject("long_reply", motor_id=7)  # a sync read reply of the wrong size
        assert list(bus.sync_read([1, 2, 7], "Present_Position")) == [3000, 2048, 2048]
        assert bus.retries_used == 2
        emu.inject("long_reply", motor_id=2)
        state = bus.sync_read_span([1, 2, 7], "Present_Current", "Present_Position")
        assert list(state["Present_Position"]) == [3000, 2048, 2048] and bus.retries_used == 3


def test_a_cut_reply_is_retried():
    with MotorChainEmulator(ARM) as emu, DynamixelBus(emu.port, timeout_ms=20) as bus:
        bus.ping(1), bus.ping(2), bus.ping(7)
        emu.inject("short_reply", motor_id=2)
        assert np.array_equal(bus.sync_read([1, 2, 7], "Present_Position"), [2048] * 3)
        assert bus.retries_used == 1
