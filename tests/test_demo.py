"""``alohakit demo`` end to end at a tiny size: the real recorder, trainer and evaluator."""

from __future__ import annotations

import json

import imageio.v3 as iio
import pytest

from alohakit.cli import main
from alohakit.commands.demo import VIDEO_SIZE, format_minutes


@pytest.mark.parametrize("seconds,text", [(0.4, "0 min 0 s"), (59.4, "0 min 59 s"), (59.6, "1 min 0 s"),
                                          (60.0, "1 min 0 s"), (119.7, "2 min 0 s"), (125.4, "2 min 5 s")])
def test_minutes_round_to_whole_seconds_first(seconds, text):
    assert format_minutes(seconds) == text


def test_demo_rejects_a_bad_option_naming_it(capsys):
    assert main(["demo", "--steps", "0"]) == 2
    assert "alohakit demo: error: --steps must be a positive integer, got 0" in capsys.readouterr().err


def test_demo_records_trains_evaluates_and_says_where(tmp_path, capsys, one_torch_thread):
    out = tmp_path / "demo"
    argv = ["demo", "--out", str(out), "--episodes", "2", "--steps", "2", "--eval-episodes", "1", "--workers", "1"]
    assert main(argv) == 0
    printed = capsys.readouterr().out

    assert len(list((out / "data").glob("episode_*.hdf5"))) == 2
    assert (out / "run" / "best.safetensors").is_file() and (out / "run" / "last.safetensors").is_file()
    results = json.loads((out / "results.json").read_text())
    assert results["episodes"] == 1 and results["settings"]["checkpoint"] == "best"
    (video,) = results["videos"]
    assert iio.imread(video).shape == (401, *VIDEO_SIZE, 3)
    # It says where the results are, how long each phase took, and the paper's command.
    for text in (str(out / "results.json"), video, "total", "--preset paper"):
        assert text in printed
