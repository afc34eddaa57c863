"""`alohakit convert` and `alohakit check` through the CLI's one error path."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from alohakit.cli import main
from alohakit.data.hdf5 import read_episode, write_episode

sys.path.insert(0, str(Path(__file__).parent / "data"))
from test_lerobot import smooth_episode  # noqa: E402


def test_convert_both_ways_and_check(tmp_path, capsys):
    act = tmp_path / "act"
    act.mkdir()
    for i in range(2):
        write_episode(act / f"episode_{i}.hdf5", smooth_episode(i, real=True))
    assert main(["convert", str(act), str(tmp_path / "lr"), "--to", "lerobot", "--no-progress"]) == 0
    assert main(["check", str(tmp_path / "lr"), "--no-progress"]) == 0
    assert main(["convert", str(tmp_path / "lr"), str(tmp_path / "back"), "--to", "act", "--no-progress"]) == 0
    a, b = read_episode(act / "episode_1.hdf5"), read_episode(tmp_path / "back/episode_1.hdf5")
    assert np.array_equal(a.effort, b.effort) and not b.sim and b.env_state is None
    out = capsys.readouterr().out
    assert "2 episodes written as lerobot" in out and "all 2 episodes read fully" in out


def test_check_lists_each_damaged_file_and_exits_1(tmp_path, capsys):
    for i in range(3):
        write_episode(tmp_path / f"episode_{i}.hdf5", smooth_episode(i))
    bad = tmp_path / "episode_2.hdf5"
    data = bytearray(bad.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside the image chunks
    bad.write_bytes(bytes(data))
    assert main(["check", str(tmp_path), "--no-progress"]) == 1
    captured = capsys.readouterr()
    lines = captured.out.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0]
    assert captured.err.strip().splitlines()[-1].startswith("alohakit check: error: 1 of 3 episodes")


def test_bad_input_is_one_line_exit_2(tmp_path, capsys):
    assert main(["convert", str(tmp_path / "none"), str(tmp_path / "out"), "--to", "lerobot"]) == 2
    assert main(["check", str(tmp_path)]) == 2  # no episodes at all
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith("alohakit convert: error:") and "no such folder" in err[0]
    assert err[-1].startswith("alohakit check: error:")
