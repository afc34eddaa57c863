"""record-sim's core: seeds, kept files, manifest, resume, atomicity, Ctrl-C, and parallel
recording equal to serial. A small synthetic producer stands in for the sim except in the
last test, which records with the real scripted pipeline at a tiny image size."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from alohakit.data.episode import Episode
from alohakit.data.hdf5 import EpisodeFile
from alohakit.cli import main
from alohakit.record_sim import MANIFEST, RecordConfig, read_manifest, record
from alohakit.sim import SimSpec


def synthetic_producer(seed: int):
    """Deterministic in the seed; seeds 1, 4, 7, ... fail (stage seed % 4)."""
    rng = np.random.default_rng(seed)
    t = 5
    episode = Episode(
        qpos=rng.normal(size=(t, 14)),
        qvel=rng.normal(size=(t, 14)),
        action=rng.normal(size=(t, 14)),
        images={"top": rng.integers(0, 256, (t, 8, 10, 3), dtype=np.uint8)},
        env_state=rng.normal(size=(t, 7)),
    )
    success = seed % 3 != 1
    return episode, {"success": success, "max_reward": 4 if success else seed % 4}


def failing_producer(seed: int):
    if seed == 3:
        raise RuntimeError("simulated crash in the producer")
    return synthetic_producer(seed)


SIM = SimSpec("transfer_cube", height=8, width=10)
CONFIG = RecordConfig(SIM, episodes=4, compression="lzf")


def changed(config: RecordConfig, **fields) -> RecordConfig:
    """``config`` with some of its own or its SimSpec's fields replaced."""
    sim = {k: v for k, v in fields.items() if k in SimSpec.__dataclass_fields__}
    own = {k: v for k, v in fields.items() if k not in sim}
    return dataclasses.replace(config, sim=dataclasses.replace(config.sim, **sim), **own)


def folder_bytes(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_keeps_successes_numbered_in_seed_order(tmp_path):
    manifest = record(tmp_path, CONFIG, workers=1, produce=synthetic_producer, progress=False)
    # Seeds 0..5 attempted; 1 and 4 fail; kept 0, 2, 3, 5 as episode_0..3.
    assert manifest == read_manifest(tmp_path)
    assert [e["seed"] for e in manifest["seeds"]] == [0, 1, 2, 3, 4, 5]
    assert [e["file"] for e in manifest["seeds"]] == [
        "episode_0.hdf5", None, "episode_1.hdf5", "episode_2.hdf5", None, "episode_3.hdf5"
    ]
    assert (manifest["attempts"], manifest["successes"], manifest["kept"]) == (6, 4, 4)
    assert manifest["task"] == "transfer_cube" and manifest["cameras"] == ["top"]
    assert (manifest["height"], manifest["width"], manifest["render"], manifest["compression"]) == (8, 10, "fast", "lzf")
    assert set(manifest["versions"]) >= {"alohakit", "mujoco"}
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([MANIFEST] + [f"episode_{i}.hdf5" for i in range(4)])
    for i, seed in enumerate([0, 2, 3, 5]):
        with EpisodeFile(tmp_path / f"episode_{i}.hdf5") as ef:
            assert ef.attrs["seed"] == seed and ef.attrs["task"] == "transfer_cube" and ef.attrs["success"]
            expected, _ = synthetic_producer(seed)
            np.testing.assert_array_equal(ef.image("top", 2), expected.images["top"][2])


def test_keep_failed_keeps_every_attempt(tmp_path):
    config = RecordConfig(SimSpec("insertion", height=8, width=10), episodes=3, keep_failed=True)
    manifest = record(tmp_path, config, workers=1, produce=synthetic_producer, progress=False)
    assert [e["file"] for e in manifest["seeds"]] == ["episode_0.hdf5", "episode_1.hdf5", "episode_2.hdf5"]
    with EpisodeFile(tmp_path / "episode_1.hdf5") as ef:
        assert ef.attrs["success"] is False and ef.attrs["max_reward"] == 1


def test_parallel_equals_serial(tmp_path):
    record(tmp_path / "serial", CONFIG, workers=1, produce=synthetic_producer, progress=False)
    record(tmp_path / "parallel", CONFIG, workers=2, produce=synthetic_producer, progress=False)
    assert folder_bytes(tmp_path / "serial") == folder_bytes(tmp_path / "parallel")


def test_resume_neither_overwrites_nor_duplicates(tmp_path):
    record(tmp_path / "once", CONFIG, workers=1, produce=synthetic_producer, progress=False)
    two = changed(CONFIG, episodes=2)
    record(tmp_path / "twice", two, workers=1, produce=synthetic_producer, progress=False)
    first = folder_bytes(tmp_path / "twice")
    stamps = {n: os.stat(tmp_path / "twice" / n).st_mtime_ns for n in first if n != MANIFEST}
    record(tmp_path / "twice", CONFIG, workers=2, produce=synthetic_producer, progress=False)
    assert folder_bytes(tmp_path / "twice") == folder_bytes(tmp_path / "once")
    for name, stamp in stamps.items():  # the episodes of the first run were not rewritten
        assert os.stat(tmp_path / "twice" / name).st_mtime_ns == stamp
    # Nothing left to do: a third run changes nothing.
    record(tmp_path / "twice", CONFIG, workers=1, produce=synthetic_producer, progress=False)
    assert folder_bytes(tmp_path / "twice") == folder_bytes(tmp_path / "once")


@pytest.mark.parametrize(
    "change,field",
    [({"task": "insertion"}, "task"), ({"cameras": ("top", "angle")}, "cameras"), ({"height": 16}, "height"),
     ({"seed": 5}, "seed"), ({"compression": "gzip"}, "compression")],
)
def test_resume_refuses_a_different_recording(tmp_path, change, field):
    record(tmp_path, changed(CONFIG, episodes=1), workers=1, produce=synthetic_producer,
           progress=False)
    with pytest.raises(ValueError, match=f"holds a different recording \\({field}: folder has"):
        record(tmp_path, changed(CONFIG, **change), workers=1, produce=synthetic_producer,
               progress=False)


def test_refuses_folder_of_foreign_episodes_and_missing_files(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "episode_0.hdf5").write_bytes(b"")
    with pytest.raises(ValueError, match="no manifest.json"):
        record(tmp_path / "a", CONFIG, workers=1, produce=synthetic_producer, progress=False)
    record(tmp_path / "b", CONFIG, workers=1, produce=synthetic_producer, progress=False)
    (tmp_path / "b" / "episode_1.hdf5").unlink()
    with pytest.raises(ValueError, match="lists episode_1.hdf5 \\(seed 2\\) but the file is missing"):
        record(tmp_path / "b", changed(CONFIG, episodes=5), workers=1,
               produce=synthetic_producer, progress=False)


@pytest.mark.parametrize("workers", [1, 2])
def test_crash_leaves_a_consistent_folder_that_resumes(tmp_path, workers):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / ".stale.hdf5.tmp").write_bytes(b"left by a killed run")
    with pytest.raises(RuntimeError, match="simulated crash"):
        record(tmp_path / "x", CONFIG, workers=workers, produce=failing_producer, progress=False)
    manifest = read_manifest(tmp_path / "x")
    assert [e["seed"] for e in manifest["seeds"]] == [0, 1, 2]  # everything before the crash
    assert sorted(p.name for p in (tmp_path / "x").iterdir()) == ["episode_0.hdf5", "episode_1.hdf5", MANIFEST]
    record(tmp_path / "x", CONFIG, workers=workers, produce=synthetic_producer, progress=False)
    record(tmp_path / "ref", CONFIG, workers=1, produce=synthetic_producer, progress=False)
    assert folder_bytes(tmp_path / "x") == folder_bytes(tmp_path / "ref")


def test_gives_up_after_max_attempts(tmp_path):
    config = changed(CONFIG, max_attempts=3)
    with pytest.raises(RuntimeError, match="only 2 of 4 episodes after 3 attempts"):
        record(tmp_path, config, workers=1, produce=synthetic_producer, progress=False)
    assert read_manifest(tmp_path)["attempts"] == 3


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="^episodes must be at least 1, got 0$"):
        RecordConfig(SIM, episodes=0)
    with pytest.raises(ValueError, match="^cameras must name at least one camera"):
        RecordConfig(SimSpec("insertion", cameras=()), episodes=1)
    with pytest.raises(ValueError, match="^max_attempts must be at least 1"):
        RecordConfig(SIM, episodes=1, max_attempts=0)
    with pytest.raises(ValueError, match="^sim must be a SimSpec"):
        RecordConfig("insertion", episodes=1)


def test_manifest_settings_keep_their_keys():
    """Folders recorded before SimSpec existed resume: the manifest's settings are unchanged."""
    assert changed(CONFIG, cameras=("top", "angle")).settings() == {
        "task": "transfer_cube", "cameras": ["top", "angle"], "height": 8, "width": 10, "render": "fast",
        "seed": 0, "keep_failed": False, "compression": "lzf", "episode_len": 400,
    }


@pytest.mark.parametrize("options, message", [
    (["--cameras", "topp"], "--cameras includes unknown camera(s) topp; valid: left_pillar, right_pillar, top, "),
    (["--episodes", "0"], "--episodes must be at least 1, got 0"),
    (["--height", "0"], "--height must be at least 1 pixel, got 0"),
    (["--episode-len", "0"], "--episode-len must be at least 1 step, got 0"),
    (["--workers", "0"], "--workers must be at least 1, got 0"),
    (["--max-attempts", "0"], "--max-attempts must be at least 1, got 0"),
])
def test_record_sim_refuses_bad_options_before_creating_anything(tmp_path, capsys, options, message):
    out = tmp_path / "out"
    argv = ["record-sim", "--task", "transfer_cube", "--episodes", "1", "--out", str(out), *options]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"alohakit record-sim: error: {message}"), err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


# The script restores Python's Ctrl-C handler first: a child inherits an ignored SIGINT, and a
# suite started as a background job of a non-interactive shell runs with SIGINT ignored
# (POSIX, "Shell Command Language", Asynchronous Lists), where a terminal's Ctrl-C would not be.
CTRL_C_SCRIPT = """
import signal, sys, time
signal.signal(signal.SIGINT, signal.default_int_handler)
sys.path.insert(0, {tests!r})
from test_record_sim import synthetic_producer
from alohakit.record_sim import RecordConfig, record
from alohakit.sim import SimSpec

def slow(seed):
    time.sleep(0.4)
    return synthetic_producer(seed)

if __name__ == "__main__":
    record(sys.argv[1], RecordConfig(SimSpec("transfer_cube", height=8, width=10), episodes=40), workers=2,
           produce=slow, progress=False)
"""


def test_ctrl_c_loses_only_the_episodes_in_flight(tmp_path):
    script = tmp_path / "rec.py"
    script.write_text(CTRL_C_SCRIPT.format(tests=str(Path(__file__).parent)))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, str(script), str(out)], stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out / "episode_1.hdf5").exists():
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
    _, err = proc.communicate(timeout=30)
    assert proc.returncode != 0 and b"KeyboardInterrupt" in err
    manifest = json.loads((out / MANIFEST).read_text())
    files = sorted(p.name for p in out.iterdir())
    kept = [e["file"] for e in manifest["seeds"] if e["file"]]
    assert 2 <= len(kept) < 40
    assert files == sorted([MANIFEST, *kept])  # no temp files, no unlisted episodes
    assert kept == [f"episode_{i}.hdf5" for i in range(len(kept))]


@pytest.mark.slow
def test_records_with_the_real_scripted_pipeline(tmp_path):
    """Serial and in 2 spawned workers (each with its own GL context): the same bytes."""
    config = RecordConfig(SimSpec("transfer_cube", height=48, width=64), episodes=1, max_attempts=2)
    manifest = record(tmp_path / "serial", config, workers=1, progress=False)
    assert manifest["kept"] == 1 and manifest["seeds"][0]["success"]
    record(tmp_path / "parallel", config, workers=2, progress=False)
    assert folder_bytes(tmp_path / "serial") == folder_bytes(tmp_path / "parallel")
    with EpisodeFile(tmp_path / "serial" / "episode_0.hdf5") as ef:
        assert ef.length == 400 and ef.cameras == ("top",) and ef.sim
        assert ef.image("top", 399).shape == (48, 64, 3)
        assert ef.env_state.shape == (400, 7)
        assert ef.attrs["max_reward"] == 4 and ef.attrs["seed"] == 0 and ef.attrs["fps"] == 50


def test_settings_the_producer_rejects_do_not_pin_the_folder(tmp_path):
    def reject(seed):
        raise ValueError("unknown camera 'topp'")

    with pytest.raises(ValueError, match="topp"):
        record(tmp_path, CONFIG, workers=1, produce=reject, progress=False)
    assert list(tmp_path.iterdir()) == []
    record(tmp_path, changed(CONFIG, height=16), workers=1, produce=synthetic_producer,
           progress=False)


def test_cameras_help_lists_the_sim_cameras(capsys):
    from alohakit.sim import SIM_CAMERAS

    with pytest.raises(SystemExit):
        main(["record-sim", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert f"comma-separated cameras to record: {', '.join(SIM_CAMERAS)}" in help_text
