"""Our LeRobot v3.0 export, opened by LeRobot 0.4.4's own LeRobotDataset in its own venv (the
peer's loader, not our reading of its format): same totals, numbers bit-exact, and the frames
it decodes are the ones our own LeRobot reader decodes (the synthetic frames are noise, which
the lossy codec does not keep; the round trip's error on real frames is measured by
benchmarks/bench_convert.py). Skipped where there is no such venv."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from alohakit.data.hdf5 import read_episode
from alohakit.data.lerobot import convert, open_episodes

LEROBOT_PYTHON = Path(os.environ.get("ALOHAKIT_LEROBOT_PYTHON", "/work/venv-lerobot/bin/python"))
SCRIPT = Path(__file__).resolve().parents[1] / "lerobot_dataset_load.py"


@pytest.mark.skipif(not LEROBOT_PYTHON.is_file(), reason=f"no LeRobot venv at {LEROBOT_PYTHON} "
                    "(set ALOHAKIT_LEROBOT_PYTHON to a python with lerobot 0.4.4)")
def test_lerobot_dataset_reads_our_export(tmp_path, write_episodes):
    paths = write_episodes(tmp_path / "act", [12, 9], image_hw=(48, 64))
    convert(tmp_path / "act", tmp_path / "lerobot", to="lerobot", progress=False)
    proc = subprocess.run([str(LEROBOT_PYTHON), str(SCRIPT), str(tmp_path / "lerobot"), str(tmp_path)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    episodes = [read_episode(p) for p in paths]
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert (meta["num_episodes"], meta["num_frames"], meta["fps"]) == (2, 21, 50)
    assert {"observation.state", "action", "observation.images.top", "episode_index"} <= set(meta["keys"])
    assert meta["episode_index"] == [0] * 12 + [1] * 9
    np.testing.assert_array_equal(np.load(tmp_path / "state.npy"), np.concatenate([e.qpos for e in episodes]))
    np.testing.assert_array_equal(np.load(tmp_path / "action.npy"), np.concatenate([e.action for e in episodes]))
    ours = np.concatenate([r.to_episode().images["top"] for r in open_episodes(tmp_path / "lerobot")])
    theirs = np.load(tmp_path / "top.npy")
    assert theirs.shape == ours.shape == (21, 48, 64, 3)
    # the same decoded frames; LeRobot's float conversion rounds back to within one level
    assert np.abs(theirs.astype(np.int16) - ours.astype(np.int16)).max() <= 1
