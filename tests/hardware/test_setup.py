"""alohakit setup: the udev rules of the shipped rigs (a port per arm with the 1 ms latency
timer, a link per camera), serials from the rig file, --write into a temporary file."""

from dataclasses import replace

import pytest

from alohakit import cli
from alohakit.hardware.rig import RigError, load_rig, save_rig
from alohakit.hardware.udev import RELOAD, udev_rules, write_rules


@pytest.mark.parametrize("name", ["aloha_original", "aloha2"])
def test_rules_of_the_shipped_rigs(name):
    rig = load_rig(name)
    text = udev_rules(rig)
    tty = [line for line in text.splitlines() if line.startswith('SUBSYSTEM=="tty"')]
    video = [line for line in text.splitlines() if line.startswith('SUBSYSTEM=="video4linux"')]
    assert len(tty) == len(rig.arms) == 4 and len(video) == len(rig.cameras) == 4
    for arm, line in zip(rig.arms.values(), tty):
        assert f'SYMLINK+="{arm.port.removeprefix("/dev/")}"' in line
        assert 'ATTR{device/latency_timer}="1"' in line and 'ENV{ID_MM_DEVICE_IGNORE}="1"' in line
        assert f'ATTRS{{serial}}=="SERIAL_OF_{arm.name}"' in line
    for device, line in zip(rig.cameras.values(), video):
        assert f'SYMLINK+="{device.removeprefix("/dev/")}"' in line and 'ATTR{index}=="0"' in line
    assert "udevadm info --name=/dev/ttyUSB0 --attribute-walk" in text  # how to read a serial
    assert "{{" not in text and "{rules}" not in text and "{source}" not in text  # the template filled in


def _rig_with_serials(tmp_path):
    rig = load_rig()
    arms = {k: replace(a, serial=f"FT{i:06d}") for i, (k, a) in enumerate(rig.arms.items())}
    rig = replace(rig, arms=arms, camera_serials={c: f"CAM{i}" for i, c in enumerate(rig.cameras)})
    path = save_rig(rig, tmp_path / "rig.toml")
    return load_rig(path), path


def test_serials_from_the_rig_file_and_write(tmp_path, capsys):
    rig, path = _rig_with_serials(tmp_path)
    assert rig.arms["follower_left"].serial == "FT000002" and rig.camera_serials["cam_low"] == "CAM1"
    text = udev_rules(rig)
    assert "SERIAL_OF_" not in text.split("\n\n", 1)[1]
    assert 'ATTRS{serial}=="FT000002", ENV{ID_MM_DEVICE_IGNORE}="1", ATTR{device/latency_timer}="1", ' \
           'SYMLINK+="ttyDXL_puppet_left"' in text
    assert 'SUBSYSTEM=="video4linux", ATTRS{serial}=="CAM1", ATTR{index}=="0", SYMLINK+="CAM_LOW"' in text
    out = tmp_path / "99-alohakit.rules"
    assert cli.main(["setup", "--rig", str(path), "--write", "--rules-file", str(out), "--no-reload"]) == 0
    assert out.read_text() == text and f"wrote {out}" in capsys.readouterr().out
    ran = []
    write_rules(rig, out, run=lambda cmd, check: ran.append(cmd))
    assert ran == [list(c) for c in RELOAD] == [["udevadm", "control", "--reload"], ["udevadm", "trigger"]]


def test_write_refuses_placeholders_and_printing_keeps_stdout_clean(tmp_path, capsys):
    out = tmp_path / "99-alohakit.rules"
    assert cli.main(["setup", "--write", "--rules-file", str(out), "--no-reload"]) != 0
    err = capsys.readouterr().err
    assert "no USB serial" in err and "leader_left" in err and not out.exists()
    assert cli.main(["setup"]) == 0
    captured = capsys.readouterr()
    assert captured.out.startswith("# udev rules") and "placeholder serials" in captured.err


def test_camera_serials_must_name_a_camera(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text(load_rig().source.read_text() + '\n[camera_serials]\ncam_top = "X1"\n')
    with pytest.raises(RigError, match="camera_serials.cam_top"):
        load_rig(path)
