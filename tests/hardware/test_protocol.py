"""Protocol 2.0 packets against the e-manual's example packets (https://emanual.robotis.com/docs/en/dxl/protocol2/), a bitwise
CRC, dynamixel-sdk's own CRC and stuffing, and round trips; register encoding."""

from __future__ import annotations

import pytest
from dynamixel_sdk import PacketHandler
from hypothesis import given
from hypothesis import strategies as st

from alohakit.hardware.dynamixel.protocol import (
    BROADCAST_ID,
    STATUS,
    Instruction,
    PacketError,
    PacketReader,
    crc16,
    decode,
    encode_instruction,
    encode_status,
    stuff,
    sync_read_params,
    unstuff,
)
from alohakit.hardware.dynamixel.registers import CONTROL_TABLES, MODEL_NAMES, control_table, register


def _le(value: int, size: int) -> bytes:
    return value.to_bytes(size, "little")


# (encoded by us, e-manual bytes, decoded fields)
VECTORS = [
    (encode_instruction(1, Instruction.PING), "FF FF FD 00 01 03 00 01 19 4E", (1, Instruction.PING, b"", None)),
    (
        encode_instruction(1, Instruction.READ, _le(132, 2) + _le(4, 2)),
        "FF FF FD 00 01 07 00 02 84 00 04 00 1D 15",
        (1, Instruction.READ, bytes.fromhex("84 00 04 00"), None),
    ),
    (
        encode_status(1, 0, _le(166, 4)),
        "FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0",
        (1, STATUS, bytes.fromhex("A6 00 00 00"), 0),
    ),
    (
        encode_instruction(BROADCAST_ID, Instruction.SYNC_READ, sync_read_params(132, 4, [1, 2])),
        "FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA",
        (BROADCAST_ID, Instruction.SYNC_READ, bytes.fromhex("84 00 04 00 01 02"), None),
    ),
    (encode_instruction(1, Instruction.REBOOT), "FF FF FD 00 01 03 00 08 2F 4E", (1, Instruction.REBOOT, b"", None)),
]


@pytest.mark.parametrize("ours, manual, fields", VECTORS, ids=["ping", "read", "read-reply", "sync-read", "reboot"])
def test_e_manual_vectors_encode_and_decode(ours, manual, fields):
    assert ours == bytes.fromhex(manual)
    packet = decode(bytes.fromhex(manual))
    assert (packet.motor_id, packet.instruction, packet.params, packet.error) == fields


def _crc_bitwise(data: bytes) -> int:
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


@given(st.binary(max_size=300))
def test_crc_matches_bitwise_definition_and_the_sdk(data):
    assert crc16(data) == _crc_bitwise(data) == PacketHandler(2.0).updateCRC(0, list(data), len(data))


# Payloads rich in the header bytes, so stuffing cases come up often.
header_heavy = st.lists(st.sampled_from([0xFF, 0xFD, 0x00, 0x55, 0x01]), max_size=60).map(bytes)


@given(header_heavy)
def test_stuffing_round_trip_and_no_header_left_in_payload(payload):
    stuffed = stuff(payload)
    assert unstuff(stuffed) == payload
    # every FF FF FD in the stuffed payload is followed by the stuffing FD
    for i in range(len(stuffed) - 2):
        if stuffed[i : i + 3] == b"\xff\xff\xfd":
            assert stuffed[i + 3 : i + 4] == b"\xfd"
    assert len(stuffed) == len(payload) + sum(payload[i : i + 3] == b"\xff\xff\xfd" for i in range(len(payload)))


def test_stuffing_examples():
    assert stuff(b"\xff\xff\xfd") == b"\xff\xff\xfd\xfd"
    assert stuff(b"\xff\xff\xfd\xfd") == b"\xff\xff\xfd\xfd\xfd"
    with pytest.raises(PacketError, match="stuffing"):
        unstuff(b"\xff\xff\xfd\x01")


@given(st.integers(0, 252), st.sampled_from(list(Instruction)), header_heavy)
def test_instruction_round_trip_matches_sdk_stuffing(motor_id, instruction, params):
    raw = encode_instruction(motor_id, instruction, params)
    packet = decode(raw)
    assert (packet.motor_id, packet.instruction, packet.params, packet.error) == (motor_id, instruction, params, None)
    # dynamixel-sdk builds the same bytes (its txPacket stuffs, fixes LEN, then adds the CRC)
    length = len(params) + 3
    sdk = [0xFF, 0xFF, 0xFD, 0x00, motor_id, length & 0xFF, length >> 8, instruction, *params, 0, 0]
    sdk = PacketHandler(2.0).addStuffing(sdk)
    n = (sdk[5] | sdk[6] << 8) + 7
    crc = crc16(bytes(sdk[: n - 2]))
    assert raw == bytes(sdk[: n - 2]) + bytes((crc & 0xFF, crc >> 8))


@given(st.integers(0, 252), st.integers(0, 255), header_heavy)
def test_status_round_trip(motor_id, error, params):
    packet = decode(encode_status(motor_id, error, params))
    assert (packet.motor_id, packet.is_status, packet.error, packet.params) == (motor_id, True, error, params)


@given(st.binary(min_size=1, max_size=20), st.data())
def test_any_flipped_byte_is_rejected(params, data):
    raw = bytearray(encode_instruction(3, Instruction.WRITE, params))
    index = data.draw(st.integers(0, len(raw) - 1))
    raw[index] ^= data.draw(st.integers(1, 255))
    with pytest.raises(PacketError):
        decode(bytes(raw))


def test_reader_splits_a_stream_with_noise_and_bad_crc():
    good = [encode_status(1, 0, _le(100, 4)), encode_status(2, 0x80, b"\xff\xff\xfd")]
    bad = bytearray(encode_status(3, 0))
    bad[-1] ^= 1
    stream = b"\x00\x12\xff" + good[0] + good[1] + bytes(bad)
    reader = PacketReader()
    out = []
    for i in range(0, len(stream), 5):  # in odd-sized chunks, as a serial port delivers them
        out += reader.feed(stream[i : i + 5])
    assert [raw for raw, _ in out] == [good[0], good[1], bytes(bad)]
    assert [p.motor_id for _, p in out[:2]] == [1, 2] and out[1][1].params == b"\xff\xff\xfd"
    assert isinstance(out[2][1], PacketError)


def test_encode_rejects_bad_id():
    with pytest.raises(ValueError, match="0..254"):
        encode_instruction(300, Instruction.PING)


# --- registers -------------------------------------------------------------------------


def test_control_tables_hold_the_reference_addresses():
    expected = {
        "Model_Number": (0, 2), "ID": (7, 1), "Baud_Rate": (8, 1), "Return_Delay_Time": (9, 1),
        "Drive_Mode": (10, 1), "Operating_Mode": (11, 1), "Secondary_ID": (12, 1), "Homing_Offset": (20, 4),
        "Current_Limit": (38, 2), "Velocity_Limit": (44, 4), "Max_Position": (48, 4), "Min_Position": (52, 4),
        "Shutdown": (63, 1), "Torque_Enable": (64, 1), "LED": (65, 1), "Status_Return_Level": (68, 1),
        "Hardware_Error_Status": (70, 1), "Position_D_Gain": (80, 2), "Position_I_Gain": (82, 2),
        "Position_P_Gain": (84, 2), "Bus_Watchdog": (98, 1), "Goal_PWM": (100, 2), "Goal_Current": (102, 2),
        "Goal_Velocity": (104, 4), "Profile_Acceleration": (108, 4), "Profile_Velocity": (112, 4),
        "Goal_Position": (116, 4), "Moving": (122, 1), "Present_PWM": (124, 2), "Present_Current": (126, 2),
        "Present_Velocity": (128, 4), "Present_Position": (132, 4), "Input_Voltage": (144, 2),
        "Present_Temperature": (146, 1),
    }
    for model in ("XM430-W350", "XM540-W270"):
        assert {k: control_table(model)[k] for k in expected} == expected
    for model in ("XL430-W250", "XC430-W150"):  # no current sensing
        table = control_table(model)
        assert "Present_Current" not in table and table["Present_Load"] == (126, 2)
    assert set(MODEL_NAMES.values()) == set(CONTROL_TABLES)


@pytest.mark.parametrize("table", list(CONTROL_TABLES.values()))
def test_registers_do_not_overlap(table):
    spans = sorted(table.values())
    for (a, size), (b, _) in zip(spans, spans[1:]):
        assert a + size <= b


def test_register_encoding_signed_and_ranges():
    position = register(1020, "Present_Position")
    assert position.signed and not position.eeprom and not position.writable
    assert position.decode(position.encode(-5)) == -5 and position.encode(-1) == b"\xff\xff\xff\xff"
    mode = register("XM430-W350", "Operating_Mode")
    assert mode.eeprom and not mode.signed and mode.writable
    with pytest.raises(ValueError, match="0..255"):
        mode.encode(256)
    with pytest.raises(ValueError, match="-128..127"):
        register(1020, "Bus_Watchdog").encode(200)


def test_register_typo_lists_valid_names():
    with pytest.raises(ValueError, match=r"did you mean 'Present_Position'.*valid names: Model_Number"):
        register(1020, "Present_Positon")
    with pytest.raises(ValueError, match="unknown Dynamixel model number 9999"):
        register(9999, "ID")
