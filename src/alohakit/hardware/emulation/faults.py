"""Faults an emulated chain injects on demand (``MotorChainEmulator.inject``): which are
pending for which motor, and what each does to a reply's bytes."""

from __future__ import annotations

from alohakit.hardware.dynamixel.protocol import decode, encode_status

FAULTS = ("drop_reply", "corrupt_crc", "late_reply", "silent", "long_reply", "short_reply", "stale_reply")
LONG_REPLY_EXTRA = 4  # bytes a too-long reply carries before the data (a longer read's answer)
SHORT_REPLY_CUT = 3  # bytes a cut reply loses at its end (its CRC and a data byte)


def mangle(fault: str | None, reply: bytes) -> bytes:
    """The bytes a reply fault sends instead of ``reply`` (unchanged for the others)."""
    if fault == "corrupt_crc":
        return reply[:-1] + bytes((reply[-1] ^ 0xFF,))
    if fault == "long_reply":  # well formed, CRC right, but more data than was asked
        status = decode(reply)
        return encode_status(status.motor_id, status.error, bytes(LONG_REPLY_EXTRA) + status.params)
    if fault == "short_reply":
        return reply[:-SHORT_REPLY_CUT]
    return reply


class Faults:
    """The pending faults: [fault, motor_id or None, remaining or None] each."""

    def __init__(self) -> None:
        self._pending: list[list] = []

    @staticmethod
    def check(fault: str, count: int | None) -> tuple[str, int | None]:
        """ValueError for an unknown fault or a bad count; returns (fault, count) with the
        default count (1 for the reply faults, None = until cleared for ``silent``)."""
        if fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r}; choose from {FAULTS}")
        if count is None:
            return fault, None if fault == "silent" else 1
        if count < 1:
            raise ValueError(f"count must be >= 1 or None, got {count}")
        return fault, count

    def add(self, fault: str, motor_id: int | None, count: int | None) -> None:
        self._pending.append([fault, motor_id, count])

    def clear(self) -> None:
        self._pending.clear()

    def silent(self, motor_id: int) -> bool:
        """Whether the motor ignores this packet (counts one packet of a ``silent`` fault)."""
        for fault in self._pending:
            if fault[0] == "silent" and fault[1] in (None, motor_id):
                if fault[2] is not None:
                    fault[2] -= 1
                    if fault[2] == 0:
                        self._pending.remove(fault)
                return True
        return False

    def take(self, motor_id: int) -> str | None:
        """The reply fault for this motor's next reply, if any (consumed)."""
        for fault in self._pending:
            if fault[0] != "silent" and fault[1] in (None, motor_id):
                fault[2] -= 1
                if fault[2] == 0:
                    self._pending.remove(fault)
                return fault[0]
        return None
