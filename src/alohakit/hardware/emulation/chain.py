"""A chain of emulated Dynamixel X series motors behind a pseudo-terminal.

The host opens ``emu.port`` (the pty's slave device) with dynamixel-sdk/pyserial exactly
as it would open a U2D2, and a background thread answers Protocol 2.0
(``hardware/dynamixel/protocol.py``) for every motor. What is and is not emulated is
listed in the package docstring (``hardware/emulation/__init__.py``). One motor's table
and physics live in ``emulation/motor.py``, the pty and the wire time in
``emulation/wire.py``; this module serves the chain: the packets, Secondary_ID routing,
faults and the logs.
"""

from __future__ import annotations

import fcntl
import logging
import os
import select
import struct
import termios
import threading
import time

from alohakit.hardware.dynamixel.protocol import (
    BROADCAST_ID,
    Instruction,
    Packet,
    PacketError,
    PacketReader,
    StatusError,
    encode_status,
)
from alohakit.hardware.dynamixel.registers import BAUD_RATES
from alohakit.hardware.emulation.faults import Faults, mangle
from alohakit.hardware.emulation.motor import EmulatedMotor, check_chain
from alohakit.hardware.emulation.wire import LatencyTimer, Outbox, Transaction, bus_time_s, open_raw_pty

log = logging.getLogger(__name__)

#: Instructions a motor still answers at each Status_Return_Level (0: PING only, 1: and
#: READ, 2: all; https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/#status-return-level68).
_ANSWERED = {0: {Instruction.PING}, 1: {Instruction.PING, Instruction.READ, Instruction.SYNC_READ}}


class MotorChainEmulator:
    """Emulated motors on one pseudo-terminal; open :attr:`port` as the serial device.

    Args:
        motors: motor ID -> model name (``"XM430-W350"``, ``"XM540-W270"``,
            ``"XL430-W250"``, ``"XC430-W150"``).
        baudrate: the motors' Baud_Rate at start (a rate of the Baud_Rate table, https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/#baud-rate8).
        secondary: shadow ID -> master ID; sets the shadow's Secondary_ID.
        time_constant_s: the first-order lag of the position response.
        late_reply_s: how late a "late_reply" fault answers; longer than the host's timeout
            on a pty (hardware/dynamixel/port.py: PTY_MIN_TIMEOUT_MS, 50 ms), so it arrives
            while the host waits for its next request's reply.
        boot_s: how long a motor stays silent after a REBOOT.
        max_log: :attr:`writes` and :attr:`transactions` keep at most this many entries
            (the oldest half is dropped when full), so a long session does not grow forever.
        stored: motor ID -> {register: value} the motor holds at power-on, on top of the
            factory values (EEPROM as written by a setup tool, e.g. Drive_Mode, limits,
            Return_Delay_Time; RAM values as after the host's start-up writes).
        latency_timer_ms: the USB adapter's latency timer: every reply reaches the host
            this long after its last byte left the motors (FTDI default 16, ALOHA's udev
            rule 1; 0: no adapter, a bare pty).
        sysfs_root: publish the latency timer as ``<root>/<tty>/latency_timer`` (the
            layout of /sys/bus/usb-serial/devices) and follow what the host writes there.
        gravity: motor ID -> (ticks/s, resting tick): with torque off the shaft drifts at
            that rate until it rests (a follower's shoulder and elbow sag to the table).

    Attributes:
        writes: (motor_id, register_name, value) for every register write received, in
            order; a SYNC_WRITE logs one entry per listed motor.
        transactions: a :class:`Transaction` per instruction packet received.
    """

    def __init__(
        self,
        motors: dict[int, str],
        baudrate: int = 1_000_000,
        secondary: dict[int, int] | None = None,
        time_constant_s: float = 0.1,
        late_reply_s: float = 0.08,
        boot_s: float = 0.05,
        max_log: int = 100_000,
        stored: dict[int, dict[str, int]] | None = None,
        latency_timer_ms: float = 0.0,
        sysfs_root=None,
        gravity: dict[int, tuple[float, float]] | None = None,
    ):
        secondary, stored = secondary or {}, stored or {}
        baud_value = check_chain(motors, baudrate, secondary, time_constant_s, stored)
        self.latency = LatencyTimer(latency_timer_ms, sysfs_root)
        self.baudrate = baudrate
        self.late_reply_s = late_reply_s
        self.boot_s = boot_s
        self.max_log = max_log
        now = time.monotonic()
        self._motors = [EmulatedMotor(i, m, baud_value, time_constant_s, now,
                                      {**({"Secondary_ID": secondary[i]} if i in secondary else {}),
                                       **stored.get(i, {})})
                        for i, m in sorted(motors.items())]
        for motor_id, fall in (gravity or {}).items():
            self._motor(motor_id).gravity = fall
        self._outbox = Outbox()
        self._last_reply: dict[int, bytes] = {}
        self.writes: list[tuple[int, str, int]] = []
        self.transactions: list[Transaction] = []
        self._bytes_received = 0
        self._faults = Faults()
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._master = self._slave = -1
        self.port = ""

    # --- lifecycle -----------------------------------------------------------------------

    def start(self) -> MotorChainEmulator:
        """Open the pty and start answering. Returns self."""
        if self._thread is not None:
            raise RuntimeError("emulator already started")
        self._master, self._slave, self.port = open_raw_pty(self.baudrate)
        self.latency.publish(self.port)
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name=f"dxl-emulator {self.port}", daemon=True)
        self._thread.start()
        log.info("emulating %d motors on %s", len(self._motors), self.port)
        return self

    def stop(self) -> None:
        """Stop answering and close the pty."""
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join()
        self._thread = None
        os.close(self._master)
        os.close(self._slave)

    def __enter__(self) -> MotorChainEmulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # --- control from tests and demos ----------------------------------------------------

    def inject(self, fault: str, motor_id: int | None = None, count: int | None = None) -> None:
        """Make the next reply (or replies) of a motor misbehave.

        Args:
            fault: ``"drop_reply"`` (act, but send nothing), ``"corrupt_crc"`` (reply with a
                wrong CRC), ``"late_reply"`` (reply after ``late_reply_s``), ``"silent"``
                (ignore everything, as if unplugged), ``"long_reply"`` (a well-formed reply
                with more data than asked: 4 extra bytes first, as a longer read's answer),
                ``"short_reply"`` (the reply cut short: its last 3 bytes never come),
                ``"stale_reply"`` (now, unasked: the motor's previous reply again, as a reply
                to a request the host abandoned sits in its input; ``count`` copies).
            motor_id: the motor, or None for whichever motor replies next (for ``"silent"``:
                all motors).
            count: how many replies (packets for ``"silent"``) it affects; None means 1 for
                the reply faults and until :meth:`clear_faults` for ``"silent"``.
        """
        fault, count = self._faults.check(fault, count)
        if motor_id is not None:
            self._motor(motor_id)
        with self._lock:
            if fault == "stale_reply":
                motor = self._motor(motor_id) if motor_id is not None else self._motors[0]
                reply = self._last_reply.get(motor.motor_id) or encode_status(motor.motor_id, 0, bytes(4))
                self._outbox.add(time.monotonic(), reply * count)
                os.write(self._master, self._outbox.pop_due(time.monotonic()))  # now, not at the next wake-up
                return
            self._faults.add(fault, motor_id, count)

    def clear_faults(self) -> None:
        with self._lock:
            self._faults.clear()

    def drain(self, timeout_s: float = 2.0, quiet_s: float = 0.02) -> None:
        """Wait until the bytes the host has written have been handled.

        A SYNC_WRITE gets no reply, so a host that checks :attr:`writes` or a register
        after one has nothing else to wait for. Linux moves bytes from a pty's slave to
        its master asynchronously, so "handled" means: none pending and none arriving for
        ``quiet_s``. Raises TimeoutError if the chain is still busy after ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        seen, quiet_since = -1, time.monotonic()
        while True:
            with self._lock:
                pending = struct.unpack("i", fcntl.ioctl(self._master, termios.FIONREAD, b"\0\0\0\0"))[0]
                received = self._bytes_received
            now = time.monotonic()
            if pending or received != seen:
                seen, quiet_since = received, now
            elif now - quiet_since >= quiet_s:
                return
            if now > deadline:
                raise TimeoutError(f"emulator on {self.port}: host bytes still arriving after {timeout_s} s")
            time.sleep(0.001)

    def trigger_overload(self, motor_id: int) -> None:
        """Overload shutdown: error bit set, torque off, alert in every status until REBOOT."""
        with self._lock:
            motor = self._motor(motor_id)
            motor.update(time.monotonic())
            motor.overload()

    def register(self, motor_id: int, name: str) -> int:
        """The emulated value of a register (brought up to date first)."""
        with self._lock:
            motor = self._motor(motor_id)
            motor.update(time.monotonic())
            return motor.get(name)

    def set_position(self, motor_id: int, ticks: float) -> None:
        """Move a motor by hand (an operator moving a leader arm with torque off)."""
        with self._lock:
            motor = self._motor(motor_id)
            motor.update(time.monotonic())
            motor.place(ticks)

    def bus_time_s(self, n_bytes_in: int, n_bytes_out: int, return_delays_us: float = 0.0) -> float:
        """:func:`bus_time_s` at this chain's baud rate."""
        return bus_time_s(n_bytes_in, n_bytes_out, self.baudrate, return_delays_us)

    def _motor(self, motor_id: int) -> EmulatedMotor:
        for motor in self._motors:
            if motor.motor_id == motor_id:
                return motor
        raise ValueError(f"no emulated motor with ID {motor_id}; IDs: {[m.motor_id for m in self._motors]}")

    # --- serving -------------------------------------------------------------------------

    def _serve(self) -> None:
        reader = PacketReader()
        while not self._stop.is_set():
            with self._lock:
                due = self._outbox.next_due()
            wait = 0.05 if due is None else min(0.05, max(0.0, due - time.monotonic()))
            ready, _, _ = select.select([self._master], [], [], wait)
            with self._lock:
                out = self._outbox.pop_due(time.monotonic())
                if out:
                    os.write(self._master, out)
            if not ready:
                continue
            # Read and handle under the lock, so drain() never sees bytes read but unhandled.
            with self._lock:
                try:
                    data = os.read(self._master, 4096)
                except OSError:  # the slave side went away
                    return
                self._bytes_received += len(data)
                for raw, packet in reader.feed(data):
                    try:
                        self._handle(raw, packet, time.monotonic())
                    except Exception:  # keep serving: one bad packet must not kill the chain
                        log.exception("emulator failed on packet %s", raw.hex(" "))

    def _route(self, now: float) -> dict[int, list[tuple[EmulatedMotor, bool]]]:
        """ID -> the motors listening on it (by ID: True, by Secondary_ID: False), built once
        per packet; booting motors and motors at another baud rate than the host hear nothing."""
        host_speed = termios.tcgetattr(self._slave)[4]
        route: dict[int, list[tuple[EmulatedMotor, bool]]] = {}
        for motor in self._motors:
            speed = getattr(termios, f"B{BAUD_RATES[motor.get('Baud_Rate')]}", None)
            if now < motor.booting_until_s or speed not in (None, host_speed):
                continue
            route.setdefault(motor.motor_id, []).append((motor, True))
            route.setdefault(motor.get("Secondary_ID"), []).append((motor, False))
        return route

    def _listeners(self, route, target: int, now: float) -> list[tuple[EmulatedMotor, bool]]:
        """The motors of ``route`` that act on a packet for ``target``, with whether each
        replies, brought up to date; silent motors are left out."""
        out = []
        for motor, primary in route.get(target, ()):
            if self._faults.silent(motor.motor_id):
                continue
            motor.update(now)
            motor.last_comm_s = now
            out.append((motor, primary))
        return out

    def _handle(self, raw: bytes, packet: Packet | PacketError, now: float) -> None:
        replies: list[tuple[EmulatedMotor, bytes]] = []
        route = self._route(now)
        if isinstance(packet, PacketError):
            # The motor sees its ID but a bad CRC: it answers with the CRC error number.
            instruction, target = -1, raw[4]
            for motor, primary in self._listeners(route, target, now) if target != BROADCAST_ID else []:
                if primary:
                    replies.append((motor, encode_status(target, StatusError.CRC | motor.error_byte)))
        else:
            instruction, target = packet.instruction, packet.motor_id
            if instruction == Instruction.SYNC_READ:
                replies = self._sync_read(route, packet.params, now)
            elif instruction == Instruction.SYNC_WRITE:
                self._sync_write(route, packet.params, now)
            elif target == BROADCAST_ID and instruction == Instruction.PING:
                for motor_id in sorted(route):  # each answers in ID order
                    replies += [(m, self._answer(m, packet)) for m, p in self._listeners(route, motor_id, now) if p]
            else:
                for motor, primary in self._listeners(route, target, now):
                    reply = self._answer(motor, packet)
                    if primary:
                        replies.append((motor, reply))
        self._send(replies, Transaction(now, instruction, target, len(raw), 0, 0, 0.0))

    def _answer(self, motor: EmulatedMotor, packet: Packet) -> bytes:
        """Carry out one instruction on one motor; return its status packet."""
        motor_id, params = motor.motor_id, packet.params
        if packet.instruction == Instruction.PING:
            model = motor.get("Model_Number")
            firmware = motor.get("Firmware_Version")
            return encode_status(motor_id, motor.error_byte, bytes((model & 0xFF, model >> 8, firmware)))
        if packet.instruction == Instruction.READ and len(params) == 4:
            error, data = motor.read(int.from_bytes(params[:2], "little"), int.from_bytes(params[2:], "little"))
            return encode_status(motor_id, error | motor.error_byte, data)
        if packet.instruction == Instruction.WRITE and len(params) > 2:
            error = self._write(motor, packet.motor_id, int.from_bytes(params[:2], "little"), params[2:])
            return encode_status(motor_id, error | motor.error_byte)
        if packet.instruction == Instruction.REBOOT:
            reply = encode_status(motor_id, motor.error_byte)
            motor.reset_ram()
            motor.booting_until_s = time.monotonic() + self.boot_s
            return reply
        return encode_status(motor_id, StatusError.INSTRUCTION | motor.error_byte)

    def _write(self, motor: EmulatedMotor, logged_id: int, address: int, data: bytes) -> int:
        regs = motor.split(address, data)
        if regs is None:
            return StatusError.DATA_LENGTH
        if motor.motor_id == logged_id:  # log what the host sent once, not per shadow
            self._log(self.writes, [(logged_id, r.name, value) for r, value in regs])
        return motor.write(regs)

    def _sync_read(self, route, params: bytes, now: float) -> list[tuple[EmulatedMotor, bytes]]:
        address, length = int.from_bytes(params[:2], "little"), int.from_bytes(params[2:4], "little")
        replies = []
        for motor_id in params[4:]:  # each answers in list order
            for motor, primary in self._listeners(route, motor_id, now):
                if primary:
                    error, data = motor.read(address, length)
                    replies.append((motor, encode_status(motor_id, error | motor.error_byte, data)))
        return replies

    def _sync_write(self, route, params: bytes, now: float) -> None:
        address, length = int.from_bytes(params[:2], "little"), int.from_bytes(params[2:4], "little")
        block = 1 + length
        for start in range(4, len(params) - block + 1, block):
            motor_id, data = params[start], params[start + 1 : start + block]
            for motor, _ in self._listeners(route, motor_id, now):
                self._write(motor, motor_id, address, data)

    def _send(self, replies: list[tuple[EmulatedMotor, bytes]], record: Transaction) -> None:
        """Schedule the replies: each reaches the host after the instruction's and the
        earlier replies' wire time, its motor's Return_Delay_Time and the adapter's latency
        timer. Every reply's fate is decided and the transaction logged first, so a host
        that has its replies always finds the record."""
        out: list[tuple[bytes, bool, EmulatedMotor]] = []  # (bytes, late, motor)
        delays_us = 0.0
        for motor, reply in replies:
            level = motor.get("Status_Return_Level")
            if level < 2 and record.instruction not in _ANSWERED.get(level, ()):
                continue  # the motor acts but does not answer
            fault = self._faults.take(motor.motor_id)
            if fault == "drop_reply":
                continue
            reply = mangle(fault, reply)
            if fault is None:
                self._last_reply[motor.motor_id] = reply
            out.append((reply, fault == "late_reply", motor))
            delays_us += 2.0 * motor.get("Return_Delay_Time")  # units of 2 us
        n_out = sum(len(reply) for reply, _, _ in out)
        wire = self.bus_time_s(record.bytes_in, n_out, delays_us)
        done = Transaction(
            record.received_s, record.instruction, record.motor_id, record.bytes_in, n_out, len(out), wire
        )
        self._log(self.transactions, [done])
        latency_s = self.latency.current_ms() / 1000
        elapsed = self.bus_time_s(record.bytes_in, 0)
        for reply, late, motor in out:
            elapsed += self.bus_time_s(0, len(reply), 2.0 * motor.get("Return_Delay_Time"))
            due = record.received_s + elapsed + latency_s + (self.late_reply_s if late else 0.0)
            self._outbox.add(due, reply)

    def _log(self, log_list: list, entries: list) -> None:
        log_list.extend(entries)
        if len(log_list) > self.max_log:
            del log_list[: len(log_list) // 2]
