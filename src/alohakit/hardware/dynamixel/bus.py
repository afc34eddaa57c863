"""One Dynamixel Protocol 2.0 bus (a U2D2 adapter and its chain of motors).

Built on dynamixel-sdk's PortHandler and PacketHandler(2.0); sync writes use its
GroupSyncWrite. Every transaction has a bounded timeout and a bounded number of retries,
and a failure raises (``hardware/dynamixel/errors.py``): no method returns 0 or a stale value.

Deviations from the SDK's defaults (``hardware/dynamixel/port.py``):

* The SDK allows ``2 x 16 ms`` (the default USB latency timer) + 2 ms beyond a packet's wire
  time and busy-polls a non-blocking port, which burns a CPU core. Here the port's latency
  timer is lowered to 1 ms at open (or the bus refuses to open, naming the udev rule), the
  margin is that timer + ``timeout_ms``, and a read waits in ``select``.
* Pending input is discarded before every request, and a reply whose length does not
  match its request is corrupt (retried), so a reply to an abandoned request never
  becomes the answer to the next one.
* GroupSyncRead drops each reply's error byte, so a motor's alert bit (overload...) would go
  unseen; the bus therefore sends the SDK's SYNC_READ and reads each reply itself.

After a failed attempt the bus waits one more latency + ``timeout_ms`` and discards what arrived, so
a late reply to the failed attempt is never taken for the answer to the retry.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable, Sequence

import numpy as np
import serial
from dynamixel_sdk import GroupSyncWrite, PortHandler, robotis_def

from alohakit.hardware.dynamixel import errors
from alohakit.hardware.dynamixel.port import (
    PTY_MIN_TIMEOUT_MS, CheckedPacketHandler, PortHandler2, ensure_low_latency, is_pseudo_terminal,
)
from alohakit.hardware.dynamixel.protocol import ALERT_BIT, MAX_ID, StatusError
from alohakit.hardware.dynamixel.registers import (
    BAUD_RATES, HardwareError, Register, model_name, register, registers_in_span,
)

log = logging.getLogger(__name__)

_OK = robotis_def.COMM_SUCCESS
#: dynamixel-sdk's broadcast ping listens ~0.8 s at 1 Mbps (3 ms per possible ID + margin).
_BROADCAST_WINDOW_MS = 800.0
_BOOT_TIMEOUT_S = 2.0  # how long a rebooted motor may take to answer again
_SDK_BAUDS = {b for b in BAUD_RATES.values() if PortHandler("").getCFlagBaud(b) > 0}


class DynamixelBus:
    """A Dynamixel Protocol 2.0 bus on one serial port; a context manager.

    Args:
        port: serial device, e.g. ``/dev/ttyDXL_follower_left`` or an emulator's ``.port``.
        baudrate: bits per second; the motors' Baud_Rate must match (ALOHA: 1 Mbps).
        timeout_ms: how long to wait for a reply beyond its wire time and the adapter's
            latency timer.
        retries: extra attempts after a failed transaction (so ``retries + 1`` in all).
        sysfs_root: where the adapters' latency_timer files are (default
            /sys/bus/usb-serial/devices, or $ALOHAKIT_USB_SERIAL_SYSFS).
        allow_slow_usb: open even when the latency timer stays above 1 ms (a warning; the
            timeouts allow for it) instead of refusing.

    Attributes:
        retries_used: how many retries the bus has needed so far (a noisy bus shows here).
        latency_ms: the adapter's latency timer found at open (0: not a USB adapter).
    """

    def __init__(self, port: str, baudrate: int = 1_000_000, timeout_ms: float = 10, retries: int = 2,
                 sysfs_root=None, allow_slow_usb: bool = False):
        if baudrate not in _SDK_BAUDS:
            raise ValueError(f"baudrate {baudrate} is not a Dynamixel rate; choose from {sorted(_SDK_BAUDS)}")
        if not timeout_ms > 0:
            raise ValueError(f"timeout_ms must be > 0, got {timeout_ms}")
        if not (isinstance(retries, int) and retries >= 0):
            raise ValueError(f"retries must be an integer >= 0, got {retries!r}")
        self.port = port
        self.baudrate = baudrate
        self.timeout_ms = timeout_ms
        self.retries = retries
        self.retries_used = 0
        self.sysfs_root, self.allow_slow_usb = sysfs_root, allow_slow_usb
        self.latency_ms = 0.0
        self._models: dict[int, int] = {}
        # An overload alone (https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/#hardware-error-status70) on a
        # ``tolerated`` motor is put in ``alerts`` (cleared by its reboot) instead of raised.
        self.tolerated: set[int] = set()
        self.alerts: dict[int, HardwareError] = {}
        self._lock = threading.RLock()
        self._port: PortHandler2 | None = None
        self._packet = CheckedPacketHandler()

    # --- lifecycle -----------------------------------------------------------------------

    def open(self) -> DynamixelBus:
        """Open the port. Raises ConnectionError saying how to fix a missing port or a slow
        USB latency timer (UsbLatencyError)."""
        timeout_ms = max(self.timeout_ms, PTY_MIN_TIMEOUT_MS) if is_pseudo_terminal(self.port) else self.timeout_ms
        handler = PortHandler2(self.port, timeout_ms)
        handler.baudrate = self.baudrate
        try:
            handler.openPort()
        except (serial.SerialException, OSError) as exc:
            raise ConnectionError(
                f"cannot open motor bus port {self.port}: {exc}. Check that the adapter is "
                "plugged in (ls /dev/serial/by-id/), that your user may open it (group "
                "dialout), and that no other program holds it"
            ) from exc
        try:
            self.latency_ms = handler.latency_ms = ensure_low_latency(
                self.port, self.sysfs_root, handler.ser, self.allow_slow_usb)
        except BaseException:
            handler.closePort()
            raise
        self._port = handler
        return self

    def close(self) -> None:
        if self._port is not None:
            self._port.closePort()
            self._port = None

    @property
    def is_open(self) -> bool:
        return self._port is not None

    def __enter__(self) -> DynamixelBus:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # --- single-motor transactions -------------------------------------------------------

    def ping(self, motor_id: int) -> int:
        """The model number of ``motor_id`` (answers even when its alert bit is set)."""
        _check_id(motor_id)
        with self._lock:
            model = self._retry(motor_id, None, lambda: self._ping_result(motor_id))
            self._models[motor_id] = model
            return model

    def scan(self, ids: Iterable[int] = range(0, MAX_ID + 1)) -> dict[int, int]:
        """ID -> model number of every motor in ``ids`` that answers a PING.

        A few IDs are pinged one by one; for many, one broadcast PING (about 0.8 s at
        1 Mbps, repeated up to ``retries`` times when the replies collide) is faster than
        waiting out the timeout of each absent ID.
        """
        wanted_set = set(ids)
        wanted = sorted(wanted_set)
        for motor_id in wanted:
            _check_id(motor_id)
        with self._lock:
            if len(wanted) * (self.retries + 1) * self.timeout_ms <= _BROADCAST_WINDOW_MS:
                found = {}
                for motor_id in wanted:
                    try:
                        found[motor_id] = self.ping(motor_id)
                    except errors.MotorCommError:
                        continue
                return found
            found = self._broadcast_ping()
            self._models.update(found)
            return {i: m for i, m in found.items() if i in wanted_set}

    def read(self, motor_id: int, name: str) -> int:
        """Read one register; signed where the register is signed."""
        with self._lock:
            reg = self._register(motor_id, name)
            data, error = self._retry(motor_id, name, lambda: self._read_once(motor_id, reg))
            self._check_status(motor_id, reg, error)
            return reg.decode(data)

    def write(self, motor_id: int, name: str, value: int) -> None:
        """Write one register and check the motor's status reply (reads nothing back)."""
        with self._lock:
            reg = self._register(motor_id, name)
            if not reg.writable:
                raise ValueError(f"{name} is read-only; it cannot be written (motor {motor_id} on {self.port})")
            data = list(reg.encode(value))
            error = self._retry(motor_id, name, lambda: self._write_once(motor_id, reg, data))
            self._check_status(motor_id, reg, error)

    def reboot(self, motor_id: int) -> None:
        """Reboot a motor (clears a hardware error) and wait until it answers again."""
        _check_id(motor_id)
        self.alerts.pop(motor_id, None)
        with self._lock:
            def attempt():
                return self._status_result(*self._packet.reboot(self._open(), motor_id))

            error = self._retry(motor_id, None, attempt)
            if error & ~ALERT_BIT:  # the alert bit is what the reboot clears
                raise errors.refused_error(error, port=self.port, motor_id=motor_id, register=None, eeprom=False)
            deadline = time.monotonic() + _BOOT_TIMEOUT_S
            while True:
                result, _ = self._ping_result(motor_id)
                if result == _OK:
                    return
                if time.monotonic() > deadline:
                    raise errors.MotorCommError(
                        f"no answer within {_BOOT_TIMEOUT_S} s after REBOOT; check its power and cable",
                        port=self.port, motor_id=motor_id, register=None, result=result,
                    )

    def hardware_error(self, motor_id: int) -> HardwareError:
        """Decoded Hardware_Error_Status of a motor; does not raise on the alert bit."""
        with self._lock:
            reg = self._register(motor_id, "Hardware_Error_Status")
            data, _ = self._retry(motor_id, reg.name, lambda: self._read_once(motor_id, reg))
            return HardwareError(reg.decode(data) & sum(HardwareError))

    # --- sync transactions (one packet for many motors) ----------------------------------

    def sync_read(self, ids: Sequence[int], name: str) -> np.ndarray:
        """One SYNC_READ of a register. Returns (len(ids),) int64 in ``ids`` order."""
        with self._lock:
            ids = _check_ids(ids)
            reg = self._common_register(ids, name)
            raw = self._sync_read_raw(ids, reg.address, reg.size, name)
            return np.array([reg.decode(raw[i]) for i in ids], dtype=np.int64)

    def sync_read_span(self, ids: Sequence[int], first: str, last: str) -> dict[str, np.ndarray]:
        """One SYNC_READ of the addresses from register ``first`` to register ``last``
        (e.g. Present_Current 126 .. Present_Position 132: 10 bytes), decoded into every
        register wholly inside the span. Returns name -> (len(ids),) int64."""
        with self._lock:
            ids = _check_ids(ids)
            start_reg, end_reg = self._common_register(ids, first), self._common_register(ids, last)
            start, end = start_reg.address, end_reg.address + end_reg.size
            if end <= start:
                raise ValueError(f"register {last} (address {end_reg.address}) comes before {first} ({start})")
            spans = {tuple(registers_in_span(self._models[i], start, end)) for i in ids}
            if len(spans) != 1:
                raise ValueError(f"motors {ids} have different registers between {first} and {last}")
            regs = spans.pop()
            raw = self._sync_read_raw(ids, start, end - start, f"{first}..{last}")
            return {
                r.name: np.array(
                    [r.decode(raw[i][r.address - start : r.address - start + r.size]) for i in ids], dtype=np.int64
                )
                for r in regs
            }

    def sync_write(self, ids: Sequence[int], name: str, values) -> None:
        """One SYNC_WRITE of a register: ``values[k]`` to ``ids[k]`` (integers). The motors
        send no reply, so only a failure to transmit can be detected."""
        with self._lock:
            ids = _check_ids(ids)
            values = np.asarray(values)
            if values.shape != (len(ids),) or not np.issubdtype(values.dtype, np.integer):
                raise ValueError(
                    f"sync_write of {name} needs {len(ids)} integer values (one per ID {ids}), "
                    f"got shape {values.shape} dtype {values.dtype}; round to register units first"
                )
            reg = self._common_register(ids, name)
            if not reg.writable:
                raise ValueError(f"{name} is read-only; it cannot be written")
            group = GroupSyncWrite(self._open(), self._packet, reg.address, reg.size)
            for motor_id, value in zip(ids, values.tolist()):
                try:
                    group.addParam(motor_id, list(reg.encode(value)))
                except ValueError as exc:
                    raise ValueError(f"motor {motor_id}: {exc}") from None
            self._retry(ids[0], name, lambda: (group.txPacket(), None))

    # --- internals -----------------------------------------------------------------------

    def _open(self) -> PortHandler2:
        if self._port is None:
            raise ConnectionError(f"motor bus on {self.port} is not open; call open() or use `with DynamixelBus(...)`")
        return self._port

    def _retry(self, motor_id, register_name, attempt: Callable[[], tuple[int, object]]):
        """Run ``attempt`` (returns an SDK result code and a payload) up to retries + 1 times."""
        for n in range(1, self.retries + 2):
            # The bus lock serializes transactions; the SDK's own busy flag would stay set
            # after an interrupted one (Ctrl-C mid-read) and refuse the torque-off after it.
            self._open().is_using = False
            result, payload = attempt()
            if result == _OK:
                return payload
            log.debug("%s motor %s %s: attempt %d failed (%s)", self.port, motor_id, register_name, n, result)
            if n <= self.retries:
                self.retries_used += 1
                time.sleep(self._open().wait_ms / 1000)  # let a late reply arrive, then drop it
                self._open().clearPort()
        raise errors.comm_error(result, self.retries + 1, port=self.port, motor_id=motor_id, register=register_name)

    @staticmethod
    def _status_result(result: int, error: int) -> tuple[int, int]:
        """A motor that saw our packet with a bad CRC is a transmission failure: retry it."""
        if result == _OK and error & ~ALERT_BIT == StatusError.CRC:
            return errors.RESULT_MOTOR_CRC, error
        return result, error

    def _ping_result(self, motor_id: int) -> tuple[int, int]:
        model, result, error = self._packet.ping(self._open(), motor_id)
        return self._status_result(result, error)[0], model

    def _read_once(self, motor_id: int, reg: Register) -> tuple[int, tuple[list[int], int]]:
        data, result, error = self._packet.readTxRx(self._open(), motor_id, reg.address, reg.size)
        result, error = self._status_result(result, error)
        if result == _OK and error & ~ALERT_BIT == 0 and len(data) != reg.size:
            result = robotis_def.COMM_RX_CORRUPT
        return result, (data, error)

    def _write_once(self, motor_id: int, reg: Register, data: list[int]) -> tuple[int, int]:
        result, error = self._packet.writeTxRx(self._open(), motor_id, reg.address, reg.size, data)
        return self._status_result(result, error)

    def _broadcast_ping(self) -> dict[int, int]:
        found: dict[int, int] = {}
        for _ in range(self.retries + 1):
            replies, result = self._packet.broadcastPing(self._open())
            found.update({motor_id: model for motor_id, (model, _firmware) in replies.items()})
            if result != robotis_def.COMM_RX_CORRUPT:
                break
            self.retries_used += 1
        return found

    def _sync_read_raw(self, ids: list[int], address: int, length: int, label: str) -> dict[int, list[int]]:
        failed = [ids[0]]  # the motor that did not answer, for the error message

        def attempt():
            port = self._open()
            result = self._packet.syncReadTx(port, address, length, ids, len(ids), False)
            if result != _OK:
                return result, None
            got = {}
            for motor_id in ids:
                data, result, error = self._packet.readRx(port, motor_id, length)
                result, error = self._status_result(result, error)
                if result == _OK and error & ~ALERT_BIT == 0 and len(data) != length:
                    result = robotis_def.COMM_RX_CORRUPT
                if result != _OK:
                    port.is_using = False
                    failed[0] = motor_id
                    return result, None
                got[motor_id] = (data, error)
            return _OK, got

        try:
            got = self._retry(ids, label, attempt)
        except errors.MotorCommError as exc:
            raise errors.comm_error(
                exc.result, self.retries + 1, port=self.port, motor_id=failed[0], register=label
            ) from None
        for motor_id, (_, error) in got.items():
            self._check_status(motor_id, Register(label, address, length), error)
        return {motor_id: data for motor_id, (data, _) in got.items()}

    def _check_status(self, motor_id: int, reg: Register, error: int) -> None:
        """Raise for a status error byte: the alert bit first, then an error number."""
        if error & ALERT_BIT and motor_id in self.alerts:
            error &= ~ALERT_BIT  # a tolerated overload, already read
        if error & ALERT_BIT:
            hw = self._register(motor_id, "Hardware_Error_Status")
            data, _ = self._retry(motor_id, hw.name, lambda: self._read_once(motor_id, hw))
            if motor_id in self.tolerated and hw.decode(data) & sum(HardwareError) == HardwareError.OVERLOAD:
                self.alerts[motor_id] = HardwareError.OVERLOAD
                log.warning("%s motor %d: overload shutdown (torque off until it reboots); going on", self.port, motor_id)
                return self._check_status(motor_id, reg, error & ~ALERT_BIT)
            raise errors.hardware_error(hw.decode(data), port=self.port, motor_id=motor_id, register=reg.name)
        if error:
            raise errors.refused_error(error, port=self.port, motor_id=motor_id, register=reg.name, eeprom=reg.eeprom)

    def _register(self, motor_id: int, name: str) -> Register:
        _check_id(motor_id)
        if motor_id not in self._models:
            self.ping(motor_id)
        try:
            return register(self._models[motor_id], name)
        except ValueError as exc:
            raise ValueError(f"motor {motor_id} on {self.port}: {exc}") from None

    def _common_register(self, ids: list[int], name: str) -> Register:
        regs = {self._register(i, name) for i in ids}
        if len(regs) != 1:
            models = {i: model_name(self._models[i]) for i in ids}
            raise ValueError(f"register {name} differs between the models {models}; sync them separately")
        return regs.pop()


def _check_id(motor_id: int) -> None:
    if not (isinstance(motor_id, (int, np.integer)) and 0 <= motor_id <= MAX_ID):
        raise ValueError(f"motor ID must be an integer 0..{MAX_ID}, got {motor_id!r}")


def _check_ids(ids: Sequence[int]) -> list[int]:
    ids = [int(i) for i in ids]
    if not ids or len(set(ids)) != len(ids):
        raise ValueError(f"need a non-empty list of distinct motor IDs, got {ids}")
    for motor_id in ids:
        _check_id(motor_id)
    return ids
