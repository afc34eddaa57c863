"""`alohakit motors` run in-process (cli.main) against an emulated chain on a pty."""

from __future__ import annotations

import argparse

import pytest

from alohakit import cli
from alohakit.commands.motors import parse_ids
from alohakit.hardware.emulation.chain import MotorChainEmulator


@pytest.fixture
def emu():
    with MotorChainEmulator({1: "XM540-W270", 2: "XM430-W350", 9: "XL430-W250"}) as emulator:
        yield emulator


def run(*argv: str) -> int:
    return cli.main(["motors", *argv])


def test_scan_lists_ids_models_and_hardware_errors(emu, capsys):
    emu.trigger_overload(2)
    assert run("scan", "--port", emu.port) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"3 motor(s) on {emu.port} at 1000000 bps:"
    assert "ID   1  XM540-W270 (1120)" in lines[1] and "ERROR" not in lines[1]
    assert "ID   2  XM430-W350 (1020)" in lines[2] and "HARDWARE ERROR: overload" in lines[2]
    assert "ID   9  XL430-W250 (1060)" in lines[3]
    assert run("scan", "--port", emu.port, "--ids", "2,5-9") == 0
    assert [line.split()[1] for line in capsys.readouterr().out.splitlines()[1:]] == ["2", "9"]


def test_scan_with_the_wrong_baud_suggests_the_other(emu, capsys):
    assert run("scan", "--port", emu.port, "--baud", "57600", "--ids", "1-3") == 3  # unreachable
    err = capsys.readouterr().err
    assert "no motor answered" in err and "--baud 1000000" in err


def test_get_and_set_by_register_name(emu, capsys):
    emu.set_position(1, -42)
    assert run("get", "--port", emu.port, "--id", "1", "Present_Position") == 0
    assert capsys.readouterr().out.strip() == "Present_Position = -42"
    assert run("set", "--port", emu.port, "--id", "1", "Torque_Enable", "1") == 0
    assert emu.register(1, "Torque_Enable") == 1
    assert emu.writes == [(1, "Torque_Enable", 1)]


def test_register_typo_lists_valid_names(emu, capsys):
    assert run("get", "--port", emu.port, "--id", "1", "Present_Positon") == 2
    err = capsys.readouterr().err
    assert "did you mean 'Present_Position'" in err and "valid names: Model_Number" in err


def test_eeprom_set_with_torque_on_is_refused_with_the_fix(emu, capsys):
    run("set", "--port", emu.port, "--id", "2", "Torque_Enable", "1")
    assert run("set", "--port", emu.port, "--id", "2", "Operating_Mode", "5") == 1
    err = capsys.readouterr().err
    assert "EEPROM" in err and f"motors set --port {emu.port} --id 2 Torque_Enable 0" in err
    assert emu.register(2, "Operating_Mode") == 3  # nothing was written
    run("set", "--port", emu.port, "--id", "2", "Torque_Enable", "0")
    assert run("set", "--port", emu.port, "--id", "2", "Operating_Mode", "5") == 0
    assert emu.register(2, "Operating_Mode") == 5


def test_reboot_clears_an_overload(emu, capsys):
    emu.trigger_overload(1)
    assert run("get", "--port", emu.port, "--id", "1", "Present_Position") == 1
    assert "overload" in capsys.readouterr().err
    assert run("get", "--port", emu.port, "--id", "1", "Hardware_Error_Status") == 0
    assert capsys.readouterr().out.startswith("Hardware_Error_Status = 32 (overload")
    assert run("reboot", "--port", emu.port, "--id", "1") == 0
    assert emu.register(1, "Hardware_Error_Status") == 0


def test_missing_motor_and_missing_port(emu, capsys):
    assert run("get", "--port", emu.port, "--id", "5", "ID", "--timeout-ms", "5") == 3  # unreachable
    assert "motor ID 5" in capsys.readouterr().err
    assert run("scan", "--port", "/dev/nonexistent-dxl") == 3
    assert "cannot open motor bus port /dev/nonexistent-dxl" in capsys.readouterr().err


def test_bad_options_exit_2_naming_the_option_before_the_port_is_opened(capsys):
    # the port does not exist: these fail on the option, never reaching the bus
    assert run("scan", "--port", "/dev/nonexistent-dxl", "--baud", "12345") == 2
    err = capsys.readouterr().err
    assert err.count("error:") == 1 and err.startswith("alohakit motors: error: --baud 12345")
    assert run("get", "--port", "/dev/nonexistent-dxl", "--id", "300", "ID") == 2
    assert "--id must lie in 0..252" in capsys.readouterr().err
    assert run("scan", "--port", "/dev/nonexistent-dxl", "--timeout-ms", "0") == 2
    assert "--timeout-ms" in capsys.readouterr().err


def test_parse_ids():
    assert parse_ids("0-3,7,9-10") == [0, 1, 2, 3, 7, 9, 10]
    for bad in ("1-300", "a-b", "-5"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_ids(bad)


def test_new_motor_at_factory_baud_is_found_and_moved_to_aloha_settings(capsys):
    with MotorChainEmulator({1: "XM430-W350"}, baudrate=57_600) as emu:
        assert run("scan", "--port", emu.port, "--ids", "0-3") == 3  # at 1 Mbps: nothing answers
        assert run("scan", "--port", emu.port, "--ids", "0-3", "--baud", "57600") == 0
        assert run("set", "--port", emu.port, "--baud", "57600", "--id", "1", "Baud_Rate", "3") == 0
        assert run("set", "--port", emu.port, "--id", "1", "ID", "4") == 0  # now at 1 Mbps
        capsys.readouterr()
        assert run("scan", "--port", emu.port, "--ids", "0-9") == 0
        assert "ID   4  XM430-W350" in capsys.readouterr().out


def test_scan_writes_a_rig_skeleton(tmp_path, capsys):
    from alohakit.hardware.rig import load_rig

    kit = ["XM430-W350"] * 5 + ["XL430-W250", "XC430-W150"]  # a Trossen leader
    models = {i: kit[j] for j, ids in enumerate([[1], [2, 3], [4, 5], [6], [7], [8], [9]]) for i in ids}
    out = tmp_path / "my_rig.toml"
    with MotorChainEmulator(models) as emu:
        assert run("scan", "--port", emu.port, "--ids", "1-9", "--rig-out", str(out), "--arm", "leader_right") == 0
        rig = load_rig(out)
        arm = rig.arms["leader_right"]
        assert arm.port == emu.port and arm.role == "leader" and arm.side == "right"
        assert [j.model for j in arm.joints] == kit
        assert arm.joint("shoulder").ids == (2, 3)
    assert "wrote leader_right" in capsys.readouterr().out
    with MotorChainEmulator({1: "XM540-W270"}) as emu:
        assert run("scan", "--port", emu.port, "--ids", "1-9", "--rig-out", str(out)) == 2  # not an arm
