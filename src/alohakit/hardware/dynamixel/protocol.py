"""Dynamixel Protocol 2.0 packets: CRC-16, byte stuffing, encode and decode.

The host side of the bus talks through dynamixel-sdk (``hardware/dynamixel/bus.py``); this module is
the independent implementation that the emulator serves and that tests check against the
e-manual's example packets (https://emanual.robotis.com/docs/en/dxl/protocol2/, and https://emanual.robotis.com/docs/en/dxl/crc/ for the CRC).

Packet layout::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | [ERR] | params | CRC_L CRC_H

LEN counts the bytes after itself (instruction, error byte of a status, stuffed params,
CRC). Inside that payload every ``FF FF FD`` gets an extra ``FD`` so a receiver never
mistakes data for a header. The CRC covers everything from the first FF to the last
(stuffed) parameter byte.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC  # 252: the highest ID a motor can have
STATUS = 0x55  # the instruction byte of every status packet
ALERT_BIT = 0x80  # status error byte: the motor has a hardware error (read register 70)

_STUFF_PATTERN = b"\xff\xff\xfd"


class Instruction(enum.IntEnum):
    """Instruction bytes used by alohakit (https://emanual.robotis.com/docs/en/dxl/protocol2/#instruction)."""

    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REBOOT = 0x08
    SYNC_READ = 0x82  # each listed ID answers in turn, in list order
    SYNC_WRITE = 0x83  # no status packet


class StatusError(enum.IntEnum):
    """Error number in the low 7 bits of a status packet's error byte (bit 7 is ALERT_BIT)."""

    RESULT_FAIL = 1
    INSTRUCTION = 2
    CRC = 3
    DATA_RANGE = 4
    DATA_LENGTH = 5
    DATA_LIMIT = 6
    ACCESS = 7


class PacketError(ValueError):
    """Bytes that are not a valid Protocol 2.0 packet (bad header, length or CRC)."""


def _crc_table() -> tuple[int, ...]:
    # CRC-16, polynomial 0x8005, MSB first (not reflected), init 0, no final xor.
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16(data: bytes) -> int:
    """Protocol 2.0 CRC-16 of ``data`` (https://emanual.robotis.com/docs/en/dxl/crc/)."""
    crc = 0
    for byte in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ byte) & 0xFF]) & 0xFFFF
    return crc


def stuff(payload: bytes) -> bytes:
    """Insert an extra ``FD`` after every ``FF FF FD`` of ``payload``."""
    out = bytearray()
    for i, byte in enumerate(payload):
        out.append(byte)
        if byte == 0xFD and i >= 2 and payload[i - 2 : i + 1] == _STUFF_PATTERN:
            out.append(0xFD)
    return bytes(out)


def unstuff(payload: bytes) -> bytes:
    """Inverse of :func:`stuff`. Raises PacketError if a stuffing byte is missing."""
    out = bytearray()
    expect_stuffing = False
    for byte in payload:
        if expect_stuffing:
            if byte != 0xFD:
                raise PacketError(f"stuffing byte FD missing after FF FF FD in {payload.hex(' ')}")
            expect_stuffing = False
            continue
        out.append(byte)
        expect_stuffing = out[-3:] == _STUFF_PATTERN
    if expect_stuffing:
        raise PacketError(f"payload ends inside a stuffing sequence: {payload.hex(' ')}")
    return bytes(out)


@dataclass(frozen=True)
class Packet:
    """A decoded packet. ``error`` is None for an instruction packet, the error byte for a
    status packet (``instruction == STATUS``). ``params`` are unstuffed."""

    motor_id: int
    instruction: int
    params: bytes = b""
    error: int | None = None

    @property
    def is_status(self) -> bool:
        return self.instruction == STATUS


def _encode(motor_id: int, body: bytes) -> bytes:
    if not 0 <= motor_id <= BROADCAST_ID:
        raise ValueError(f"motor ID must be 0..{BROADCAST_ID}, got {motor_id}")
    payload = stuff(body)
    length = len(payload) + 2  # + CRC
    head = HEADER + bytes((motor_id, length & 0xFF, length >> 8)) + payload
    crc = crc16(head)
    return head + bytes((crc & 0xFF, crc >> 8))


def encode_instruction(motor_id: int, instruction: int, params: bytes = b"") -> bytes:
    """An instruction packet (LEN = params + 3 before stuffing)."""
    return _encode(motor_id, bytes((instruction,)) + bytes(params))


def encode_status(motor_id: int, error: int, params: bytes = b"") -> bytes:
    """A status packet (LEN = params + 4 before stuffing)."""
    return _encode(motor_id, bytes((STATUS, error)) + bytes(params))


def decode(packet: bytes) -> Packet:
    """Decode one whole packet (instruction or status).

    Raises:
        PacketError: bad header, a length that does not match, or a CRC mismatch.
    """
    packet = bytes(packet)
    if len(packet) < 10 or packet[:4] != HEADER:
        raise PacketError(f"not a Protocol 2.0 packet (header FF FF FD 00): {packet.hex(' ')}")
    length = packet[5] | (packet[6] << 8)
    if len(packet) != 7 + length:
        raise PacketError(f"length field says {length} bytes follow, got {len(packet) - 7}")
    crc = packet[-2] | (packet[-1] << 8)
    expected = crc16(packet[:-2])
    if crc != expected:
        raise PacketError(f"CRC mismatch: packet has {crc:04X}, bytes give {expected:04X}")
    body = unstuff(packet[7:-2])
    if body[0] == STATUS:
        if len(body) < 2:
            raise PacketError(f"status packet without an error byte: {packet.hex(' ')}")
        return Packet(packet[4], STATUS, body[2:], body[1])
    return Packet(packet[4], body[0], body[1:])


class PacketReader:
    """Splits a byte stream into packets; feed bytes as they arrive.

    :meth:`feed` returns whole packets, each as ``(raw_bytes, Packet or PacketError)``, so a
    receiver can answer a packet whose CRC failed (a motor replies with a CRC error).
    Bytes before a header are dropped, as a motor on the bus does.
    """

    def __init__(self) -> None:
        self._buffer = bytearray()

    def feed(self, data: bytes) -> list[tuple[bytes, Packet | PacketError]]:
        self._buffer += data
        packets = []
        while True:
            start = self._buffer.find(HEADER)
            if start < 0:
                del self._buffer[: max(0, len(self._buffer) - 3)]  # keep a partial header
                return packets
            del self._buffer[:start]
            if len(self._buffer) < 7:
                return packets
            total = 7 + (self._buffer[5] | (self._buffer[6] << 8))
            if len(self._buffer) < total:
                return packets
            raw = bytes(self._buffer[:total])
            del self._buffer[:total]
            try:
                packets.append((raw, decode(raw)))
            except PacketError as exc:
                packets.append((raw, exc))


def sync_read_params(address: int, length: int, motor_ids: list[int]) -> bytes:
    """Parameters of a SYNC_READ: start address, data length (each 2 bytes LE), the IDs."""
    return address.to_bytes(2, "little") + length.to_bytes(2, "little") + bytes(motor_ids)
