"""SIGTERM takes Ctrl-C's safe-stop path in `alohakit record` and `alohakit eval --rig`, as in
teleop (tests/hardware/test_teleop_stop.py): followers held, the stop said once, exit 130."""

import contextlib
import os
import signal
import threading
import time

import pytest

from alohakit import cli
from alohakit.hardware.emulation.rig import emulated_rig
from alohakit.hardware.rig import load_rig, save_rig

pytestmark = pytest.mark.usefixtures("quick_ceremony")


class Unhandled(Exception):
    """SIGTERM reached the test's own handler: the command did not take it."""


@contextlib.contextmanager
def sigterm_after(seconds):
    """Send this process SIGTERM after ``seconds``; without a handler of the command's it
    raises Unhandled instead of killing the test run."""
    def unhandled(*_):
        raise Unhandled("SIGTERM was not turned into the safe stop")

    previous = signal.signal(signal.SIGTERM, unhandled)
    timer = threading.Timer(seconds, os.kill, (os.getpid(), signal.SIGTERM))
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
        signal.signal(signal.SIGTERM, previous)


def test_sigterm_stops_record_like_ctrl_c(tmp_path, capsys):
    with emulated_rig(load_rig(), time_constant_s=0.03) as (rig, _):
        path = save_rig(rig, tmp_path / "emulated.toml")
        argv = ["record", "--rig", str(path), "--task", "t", "--episodes", "2", "--steps", "2000",
                "--out", str(tmp_path / "data"), "--timeout-ms", "50", "--height", "48", "--width", "64"]
        with sigterm_after(3.0):
            assert cli.main(argv) == cli.EXIT_INTERRUPTED
    err = capsys.readouterr().err
    assert err.count("stopped by Ctrl-C") == 1
    assert "holding position: follower_left, follower_right" in err
    assert f"episodes written before the stop are complete in {tmp_path / 'data'}" in err


def test_sigterm_stops_eval_on_the_rig_like_ctrl_c(tmp_path, monkeypatch, capsys):
    from alohakit.commands import evaluate

    def rollouts(*args, **kwargs):  # the rig's rollouts, until the signal comes
        time.sleep(10)

    monkeypatch.setattr(evaluate, "run_eval", rollouts)
    with sigterm_after(0.5):
        assert cli.main(["eval", "--run", str(tmp_path), "--rig", "rig.toml", "--episodes", "1"]) == 130
    assert "alohakit eval: interrupted" in capsys.readouterr().err
