"""The emulated bus's wire: a raw pseudo-terminal in place of the U2D2's serial line, and
the time a transaction would occupy a real bus (the record of each one the chain serves).
"""

from __future__ import annotations

import os
import termios
import tty
from dataclasses import dataclass


def open_raw_pty(baudrate: int) -> tuple[int, int, str]:
    """A pseudo-terminal in raw mode (no echo, no line discipline: a byte pipe like a
    serial line) with its speed set to ``baudrate`` where termios knows that rate, so a
    host at another speed can be told apart. Returns (master fd, slave fd, slave path)."""
    master, slave = os.openpty()
    tty.setraw(slave)
    speed = getattr(termios, f"B{baudrate}", None)
    if speed is not None:
        attrs = termios.tcgetattr(slave)
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
    return master, slave, os.ttyname(slave)


@dataclass(frozen=True)
class Transaction:
    """One instruction packet and its replies, as the bus would carry them."""

    received_s: float  # time.monotonic() when the instruction arrived
    instruction: int
    motor_id: int  # the packet's ID (BROADCAST_ID for sync reads and writes)
    bytes_in: int  # host -> motors
    bytes_out: int  # motors -> host
    replies: int
    wire_s: float  # bytes at 10 bits each at the baud rate + each reply's return delay


def bus_time_s(n_bytes_in: int, n_bytes_out: int, baudrate: int, return_delays_us: float = 0.0) -> float:
    """Time a transaction occupies the bus: 10 bits per byte (start, 8 data, stop) each
    way at ``baudrate``, plus the replying motors' total Return_Delay_Time in us."""
    return (n_bytes_in + n_bytes_out) * 10 / baudrate + return_delays_us * 1e-6


#: The FTDI chip's latency timer by default (ms); the ALOHA udev rule sets 1 ms. A reply
#: shorter than the chip's USB packet waits this long in the adapter before the host sees it
#: (the Linux ftdi_sio driver's ``latency_timer`` attribute).
FTDI_DEFAULT_LATENCY_MS = 16


class LatencyTimer:
    """The adapter's latency timer, optionally published as a fake sysfs file
    ``<sysfs_root>/<tty>/latency_timer`` (the layout of /sys/bus/usb-serial/devices), so a
    host that reads or lowers it there changes what the emulator waits.

    Args:
        ms: the latency timer at start.
        sysfs_root: folder of the fake sysfs tree, or None (nothing published).
    """

    def __init__(self, ms: float, sysfs_root=None):
        if ms < 0:
            raise ValueError(f"latency_timer_ms must be >= 0, got {ms}")
        self.ms = float(ms)
        self.sysfs_root = sysfs_root
        self.path = None
        self._mtime = None

    def publish(self, port: str) -> None:
        if self.sysfs_root is None:
            return
        folder = os.path.join(str(self.sysfs_root), os.path.basename(os.path.realpath(port)))
        os.makedirs(folder, exist_ok=True)
        self.path = os.path.join(folder, "latency_timer")
        with open(self.path, "w") as f:
            f.write(f"{round(self.ms)}\n")
        self._mtime = os.stat(self.path).st_mtime_ns

    def current_ms(self) -> float:
        """The latency now (re-read when the published file changed)."""
        if self.path is not None:
            try:
                mtime = os.stat(self.path).st_mtime_ns
                if mtime != self._mtime:
                    with open(self.path) as f:
                        self.ms = float(f.read().strip())
                    self._mtime = mtime
            except (OSError, ValueError):
                pass
        return self.ms


class Outbox:
    """Bytes the emulated adapter will deliver to the host, each at its due time, in order
    (a later reply never overtakes an earlier one on the wire)."""

    def __init__(self) -> None:
        self._queue: list[tuple[float, bytes]] = []

    def add(self, due_s: float, data: bytes) -> None:
        if self._queue:
            due_s = max(due_s, self._queue[-1][0])
        self._queue.append((due_s, data))

    def next_due(self) -> float | None:
        return self._queue[0][0] if self._queue else None

    def pop_due(self, now: float) -> bytes:
        out = b""
        while self._queue and self._queue[0][0] <= now:
            out += self._queue.pop(0)[1]
        return out
