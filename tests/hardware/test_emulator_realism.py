"""The emulator's realism (hardware/emulation/): USB latency timer and Return_Delay_Time
delays, stored registers and presets, Drive_Mode, Homing_Offset, Status_Return_Level,
gravity, torque-on keeping the last goal, and the reply faults a real bus shows (too long,
cut short, late, stale)."""

from __future__ import annotations

import time

from dataclasses import replace

import pytest

from alohakit.hardware.dynamixel.protocol import Instruction, PacketError, PacketReader, encode_instruction
from alohakit.hardware.emulation.chain import MotorChainEmulator
from alohakit.hardware.emulation.rig import emulated_rig, stored_registers
from alohakit.hardware.rig import load_rig
from tests.hardware.test_emulator import Host


def _ping_s(host: Host, motor_id: int = 1) -> float:
    start = time.monotonic()
    assert len(host.send(motor_id, Instruction.PING)) == 1
    return time.monotonic() - start


def _best_ping_s(emu, motor_id=1, n=5) -> float:
    host = Host(emu.port)
    try:
        return min(_ping_s(host, motor_id) for _ in range(n))
    finally:
        host.close()


def test_replies_wait_for_the_latency_timer_and_the_return_delay():
    with MotorChainEmulator({1: "XM430-W350"}, latency_timer_ms=16) as emu:
        assert _best_ping_s(emu) >= 0.016
    with MotorChainEmulator({1: "XM430-W350"}, latency_timer_ms=1, stored={1: {"Return_Delay_Time": 0}}) as emu:
        assert _best_ping_s(emu) < 0.012
    # Return_Delay_Time in units of 2 us: 254 -> 508 us more per reply than 0
    with MotorChainEmulator({1: "XM430-W350", 2: "XM430-W350"}, stored={2: {"Return_Delay_Time": 254}}) as emu:
        assert emu.register(1, "Return_Delay_Time") == 250  # the factory value
        assert _best_ping_s(emu, 2) >= 0.000508


def test_latency_timer_follows_the_fake_sysfs_file(tmp_path):
    with MotorChainEmulator({1: "XM430-W350"}, latency_timer_ms=16, sysfs_root=tmp_path) as emu:
        path = emu.latency.path
        assert path.startswith(str(tmp_path)) and open(path).read().strip() == "16"
        assert _best_ping_s(emu) >= 0.016
        time.sleep(0.01)  # a new mtime
        with open(path, "w") as f:
            f.write("1\n")
        assert _best_ping_s(emu) < 0.012


def test_stored_registers_drive_mode_and_homing_offset():
    stored = {1: {"Drive_Mode": 1, "Homing_Offset": 100, "Min_Position": 1000, "Max_Position": 3000}}
    with MotorChainEmulator({1: "XM430-W350", 2: "XM430-W350"}, stored=stored, time_constant_s=0.01) as emu:
        host = Host(emu.port)
        assert host.read(1, "Present_Position") == (0, 2048 + 100)  # centre shaft, shifted
        assert host.read(2, "Present_Position") == (0, 2048)
        host.write(1, "Goal_Position", 2148)
        host.write(1, "Torque_Enable", 1)  # torque on keeps the goal it was given
        host.write(1, "Goal_Position", 2448)
        time.sleep(0.1)
        assert abs(host.read(1, "Present_Position")[1] - 2448) <= 2  # reaches it, reversed inside
        assert host.read(1, "Present_Velocity")[1] == 0
        # a goal outside Min/Max_Position is not applied (a write gets the data limit error)
        assert host.write(1, "Goal_Position", 3500) != 0
        assert host.read(1, "Goal_Position") == (0, 2448)
        host.close()


def test_torque_on_keeps_the_last_goal_not_the_present_position():
    with MotorChainEmulator({1: "XM430-W350"}, time_constant_s=0.01) as emu:
        host = Host(emu.port)
        host.write(1, "Goal_Position", 2500)
        emu.set_position(1, 1500)  # moved by hand with torque off
        host.write(1, "Torque_Enable", 1)
        assert host.read(1, "Goal_Position") == (0, 2500)
        time.sleep(0.1)
        assert abs(host.read(1, "Present_Position")[1] - 2500) <= 2  # it jumped there
        host.close()


@pytest.mark.parametrize("level, answered", [(0, {"ping"}), (1, {"ping", "read"}), (2, {"ping", "read", "write"})])
def test_status_return_level(level, answered):
    with MotorChainEmulator({1: "XM430-W350"}, stored={1: {"Status_Return_Level": level}}) as emu:
        host = Host(emu.port)
        got = {
            "ping": bool(host.send(1, Instruction.PING, wait_s=0.05)),
            "read": bool(host.send(1, Instruction.READ, bytes((132, 0, 4, 0)), wait_s=0.05)),
            "write": bool(host.send(1, Instruction.WRITE, bytes((65, 0, 1)), wait_s=0.05)),
        }
        assert {k for k, v in got.items() if v} == answered
        assert emu.register(1, "LED") == 1  # the write was carried out all the same
        host.close()


def test_reply_faults_long_short_stale():
    with MotorChainEmulator({1: "XM430-W350"}) as emu:
        host = Host(emu.port)
        emu.inject("long_reply", motor_id=1)
        (status,) = host.send(1, Instruction.READ, bytes((132, 0, 4, 0)))
        assert len(status.params) == 8 and status.params[:4] == bytes(4)  # well formed, too long
        emu.inject("short_reply", motor_id=1)
        reply = host.raw(encode_instruction(1, Instruction.PING), 14, wait_s=0.05)
        assert len(reply) == 11
        host.read(1, "Present_Position")  # the motor's last good reply: 4 bytes of position
        emu.set_position(1, 3000)
        host.ser.reset_input_buffer()
        emu.inject("stale_reply", motor_id=1)  # unasked: sits in the host's input
        time.sleep(0.02)
        stale = PacketReader().feed(host.ser.read(64))
        assert len(stale) == 1 and int.from_bytes(stale[0][1].params, "little") == 2048
        assert not isinstance(stale[0][1], PacketError)
        host.close()


def test_late_reply_arrives_during_the_next_request():
    with MotorChainEmulator({1: "XM430-W350"}, late_reply_s=0.05) as emu:
        host = Host(emu.port)
        emu.inject("late_reply", motor_id=1)
        start = time.monotonic()
        assert host.send(1, Instruction.PING, wait_s=0.02) == []  # the host gives up
        host.ser.write(encode_instruction(1, Instruction.PING))  # next request: no input reset
        reader, got = PacketReader(), []
        while len(got) < 2 and time.monotonic() - start < 1:
            got += reader.feed(host.ser.read(64))
        assert len(got) == 2 and time.monotonic() - start >= 0.05  # the late one, then the answer
        host.close()


def test_gravity_drops_a_follower_with_torque_off():
    rig = load_rig()
    with emulated_rig(rig, operator=False) as (_, emus):
        spec = rig.arms["follower_left"]
        emu = emus["follower_left"]
        shoulder, elbow, waist = (spec.joint(n).master_id for n in ("shoulder", "elbow", "waist"))
        before = [emu.register(i, "Present_Position") for i in (shoulder, elbow, waist)]
        time.sleep(0.1)
        after = [emu.register(i, "Present_Position") for i in (shoulder, elbow, waist)]
        ticks_per_degree = 4096 / 360
        assert abs(after[0] - before[0]) >= 2 * ticks_per_degree  # a few degrees per 100 ms
        assert abs(after[1] - before[1]) >= 2 * ticks_per_degree
        assert after[2] == before[2]  # the waist does not fall
        lead = emus["leader_left"]
        assert lead.register(2, "Present_Position") == 2048  # leaders are counterbalanced


def test_presets():
    rig = load_rig()
    spec = rig.arms["follower_left"]
    factory = stored_registers(spec, "factory")
    assert set(factory) == set(spec.motor_models) and factory[3] == {"Secondary_ID": 255}
    aloha = stored_registers(spec, "aloha")
    assert aloha[3]["Secondary_ID"] == 2 and aloha[2]["Drive_Mode"] == 1
    with emulated_rig(rig, operator=False,  # the default preset: a configured kit
                      stored={"follower_left": {9: {"Return_Delay_Time": 250}}}) as (_, emus):
        emu = emus["follower_left"]
        assert emu.register(2, "Drive_Mode") == 1 and emu.register(1, "Return_Delay_Time") == 0
        assert emu.register(9, "Return_Delay_Time") == 250
    with emulated_rig(rig, operator=False, preset="factory") as (_, emus):
        assert emus["follower_left"].register(3, "Secondary_ID") == 255
        assert emus["follower_left"].register(2, "Return_Delay_Time") == 250
    with pytest.raises(ValueError, match="preset"):
        stored_registers(spec, "mystery")


def test_aloha_preset_takes_the_rigs_gripper_current_limit():
    rig = load_rig()
    rig = replace(rig, safety=replace(rig.safety, gripper_current_limit=300))
    with emulated_rig(rig, operator=False) as (_, emus):
        assert emus["follower_left"].register(9, "Current_Limit") == 300
