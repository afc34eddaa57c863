"""alohakit emulate in its own process, and teleop / record --sim against the rig file it
writes, through the CLI."""

import subprocess
import sys
import time

import pytest

from alohakit import cli
from alohakit.data.hdf5 import EpisodeFile
from alohakit.hardware.rig import load_rig


pytestmark = pytest.mark.usefixtures("quick_ceremony")


# The emulator process shares two loaded cores with the tests: allow slow replies.
SLOW_BUS = ["--timeout-ms", "50", "--retries", "3"]


def test_emulate_then_teleop_and_record_sim(tmp_path, capsys):
    rig_file = tmp_path / "emulated.toml"
    proc = subprocess.Popen(
        [sys.executable, "-m", "alohakit", "emulate", "--out", str(rig_file), "--seconds", "60",
         "--time-constant", "0.03"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30
        shown = []
        while "serving" not in (line := proc.stdout.readline()):
            assert line and time.monotonic() < deadline, "alohakit emulate did not start"
            shown.append(line)
        hint = [proc.stdout.readline(), proc.stdout.readline()]
        # the ports, then the hint last; not the whole rig file
        assert sum("/dev/pts/" in line for line in shown) == 4 and not any("[arms" in line for line in shown)
        assert hint == [f"rig file: {rig_file}\n", f"in another terminal: alohakit teleop --rig {rig_file}\n"]
        rig = load_rig(rig_file)
        assert all(a.port.startswith("/dev/pts/") for a in rig.arms.values())
        assert set(rig.cameras.values()) == {"synthetic"}
        assert cli.main(["teleop", "--rig", str(rig_file), "--seconds", "0.6", *SLOW_BUS]) == 0
        out = capsys.readouterr().out
        assert "teleop:" in out and "Hz over 30 cycles" in out
        assert cli.main(["record", "--rig", str(rig_file), "--sim", "transfer_cube", "--episodes", "1",
                         "--steps", "20", "--out", str(tmp_path / "sim"), "--view", "none",
                         "--height", "48", "--width", "64", *SLOW_BUS]) == 0
        ep = EpisodeFile(tmp_path / "sim" / "episode_0.hdf5")
        assert ep.length == 20 and ep.attrs["sim"] and ep.attrs["task"] == "transfer_cube"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_emulate_rejects_bad_options_before_starting_anything(tmp_path, capsys):
    assert cli.main(["emulate", "--period", "0", "--out", str(tmp_path / "r.toml")]) == 2
    assert "alohakit emulate: error: --period must be > 0" in capsys.readouterr().err
    assert cli.main(["emulate", "--out", str(tmp_path / "missing" / "r.toml")]) == 2
    assert "--out" in capsys.readouterr().err
    assert cli.main(["emulate", "--leader-trajectory", str(tmp_path / "none.hdf5")]) == 2
    assert "--leader-trajectory" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
