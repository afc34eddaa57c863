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
