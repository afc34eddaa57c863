"""How `alohakit teleop` ends on the emulated rig: --seconds ends cleanly, SIGTERM takes
Ctrl-C's path (hold, summary, exit 0 for teleop), and the stop message is printed once."""

import os
import signal
import threading

import pytest

from alohakit import cli
from alohakit.hardware.emulation.rig import emulated_rig
from alohakit.hardware.rig import load_rig, save_rig

pytestmark = pytest.mark.usefixtures("quick_ceremony")


def test_sigterm_holds_and_prints_the_stop_once(tmp_path, capsys):
    with emulated_rig(load_rig(), time_constant_s=0.03) as (rig, _):
        path = save_rig(rig, tmp_path / "emulated.toml")
        timer = threading.Timer(2.5, os.kill, (os.getpid(), signal.SIGTERM))
        timer.start()
        try:
            assert cli.main(["teleop", "--rig", str(path), "--seconds", "30"]) == 0
        finally:
            timer.cancel()
    captured = capsys.readouterr()
    assert captured.err.count("stopped by Ctrl-C") == 1
    assert "\nstopped by Ctrl-C; holding position: follower_left, follower_right" in captured.err


def test_seconds_ends_without_a_safe_stop(tmp_path, capsys):
    with emulated_rig(load_rig(), time_constant_s=0.03) as (rig, _):
        path = save_rig(rig, tmp_path / "emulated.toml")
        assert cli.main(["teleop", "--rig", str(path), "--seconds", "1"]) == 0  # default bus options
    captured = capsys.readouterr()
    assert "teleop:" in captured.out and "Hz over 50 cycles" in captured.out
    assert "safe stop" not in captured.err and "error" not in captured.err
