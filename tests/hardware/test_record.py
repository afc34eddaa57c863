"""Real recording on four emulated arms and synthetic cameras: episodes in the ACT layout
with effort, never overwritten, Ctrl-C keeps the earlier ones, redo, and the training
data pipeline loads them."""

import json

import numpy as np
import pytest

from alohakit.data.dataset import ChunkDataset, compute_dataset_stats, list_episodes
from alohakit.data.hdf5 import EpisodeFile, write_episode
from alohakit.hardware.cameras import CameraGroup, SyntheticCamera
from alohakit.hardware.session.episodes import RecordSettings, decide, next_index
from alohakit.hardware.session.recording import record_session
from alohakit.hardware.safety import SafeStop


CAMS = ("cam_high", "cam_left_wrist")


class Keys:
    """Scripted key presses: poll() returns them in order, one per call that asks."""

    def __init__(self, script):
        self.script = list(script)

    def poll(self):
        if not self.script:
            return None
        key = self.script.pop(0)
        if key == "CTRL-C":
            raise KeyboardInterrupt
        return key


def _cameras():
    return CameraGroup([SyntheticCamera(c, fps=60, seed=i) for i, c in enumerate(CAMS)],
                       stale_after_s=0.5, height=48, width=64)


def _existing(tmp_path):
    """An episode already in the folder, which recording must not touch."""
    from alohakit.data.episode import Episode

    n = 5
    ep = Episode(qpos=np.zeros((n, 14)), qvel=np.zeros((n, 14)), action=np.zeros((n, 14)),
                 effort=np.zeros((n, 14)), sim=False, attrs={"task": "old"},
                 images={c: np.zeros((n, 48, 64, 3), np.uint8) for c in CAMS})
    write_episode(tmp_path / "episode_0.hdf5", ep)
    return (tmp_path / "episode_0.hdf5").read_bytes()


pytestmark = pytest.mark.usefixtures("quick_ceremony")


def test_record_by_gestures_never_overwrites_and_loads_for_training(tmp_path, guarded_rig):
    before = _existing(tmp_path)
    settings = RecordSettings(task="demo", episodes=2, steps=25, out_dir=tmp_path)
    # No keys: the emulated operator's gestures start and keep each episode.
    said = []
    with guarded_rig() as (rig, emus, leaders, followers), _cameras() as cams:
        result = record_session(leaders, followers, cams, settings, 200, keys=None, say=said.append)
    assert [p.name for p in result.paths] == ["episode_1.hdf5", "episode_2.hdf5"]
    # Each episode says, after its rate line, how many steps each camera repeated a frame.
    reuse = [line for line in said if line.startswith("frames reused: ")]
    assert len(reuse) == 2 and all("cam_high " in line and "/25 (" in line for line in reuse)
    assert (tmp_path / "episode_0.hdf5").read_bytes() == before
    ep = EpisodeFile(result.paths[0])
    assert ep.length == 25 and ep.effort.shape == (25, 14) and not ep.attrs["sim"]
    assert set(ep.cameras) == set(CAMS) and ep.image("cam_high", 3).shape == (48, 64, 3)
    assert ep.attrs["task"] == "demo" and ep.attrs["mean_rate_hz"] > 0
    reused = json.loads(ep.attrs["frames_reused"])  # {camera: steps given the previous step's frame}
    assert set(reused) == set(CAMS) and all(0 <= n < 25 for n in reused.values())
    # The leader moved (puppeteer trajectory) and the action's grippers are normalized.
    # the leader gripper is normalized from whole ticks (one tick ~ 0.0015 of its range), so
    # the open end may come out a rounding above 1
    assert np.ptp(ep.action[:, 0]) > 0.01 and -1e-3 <= ep.action[:, 6].min() <= ep.action[:, 6].max() <= 1 + 1e-3
    # qpos follows the action (teleop): the follower's waist tracks the leader's.
    assert np.corrcoef(ep.qpos[5:, 0], ep.action[5:, 0])[0, 1] > 0.5
    # Recorded files load in the training data pipeline.
    paths = list_episodes(tmp_path)
    stats = compute_dataset_stats(paths, use_env_state=False)
    data = ChunkDataset(paths, cameras=CAMS, image_size=(48, 64), chunk_size=10, stats=stats,
                        use_env_state=False, in_memory=False)
    sample = data[3]
    assert sample["action"].shape == (10, 14) and sample["images"].shape == (2, 3, 48, 64)
    assert next_index(tmp_path) == 3


def test_redo_by_key_and_ctrl_c_keeps_earlier_episodes(tmp_path, guarded_rig):
    settings = RecordSettings(task="demo", episodes=3, steps=20, out_dir=tmp_path)
    # poll() is asked once per cycle: by the opening until a key starts it, by the
    # episode once per step, by the decision until a verdict. Start, 20 steps, keep;
    # start, 20 steps, redo; start, Ctrl-C in the sixth step.
    keys = Keys(["", *[None] * 20, "k", "", *[None] * 20, "r", "", *[None] * 5, "CTRL-C"])
    with guarded_rig(operator=False) as (rig, emus, leaders, followers), _cameras() as cams:
        with pytest.raises(SafeStop) as e:
            record_session(leaders, followers, cams, settings, 200, keys=keys)
    assert e.value.interrupted and "Ctrl-C" in str(e.value) and "holding position" in str(e.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode_0.hdf5"]  # no partial file
    assert EpisodeFile(tmp_path / "episode_0.hdf5").length == 20


def test_slow_episode_defaults_to_redo():
    assert decide([], Keys([""]), slow=True) == "redo"
    assert decide([], Keys([""]), slow=False) == "keep"
    assert decide([], Keys(["k"]), slow=True) == "keep"
    assert decide([], Keys([None, "q"]), slow=False) == "quit"
    with pytest.raises(TimeoutError):
        decide([], Keys([]), slow=False, timeout_s=0.05)


def test_settings_are_checked():
    with pytest.raises(ValueError, match="episodes >= 1"):
        RecordSettings(task="t", episodes=0, steps=10, out_dir=".")


def test_a_stale_camera_stops_recording_safely(tmp_path, guarded_rig):
    settings = RecordSettings(task="demo", episodes=1, steps=50, out_dir=tmp_path)
    wrist = SyntheticCamera("cam_left_wrist", fps=60, seed=1)
    cams = CameraGroup([SyntheticCamera("cam_high", fps=60), wrist], stale_after_s=0.1, height=48, width=64)

    class HangAtStep5(Keys):
        def poll(self):
            key = super().poll()
            if not self.script:
                wrist.paused.set()  # the wrist camera stops delivering mid-episode
            return key

    with guarded_rig(operator=False) as (rig, emus, leaders, followers), cams:
        with pytest.raises(SafeStop) as e:
            record_session(leaders, followers, cams, settings, 200, keys=HangAtStep5(["", None, None]))
    message = str(e.value)
    assert "camera cam_left_wrist is stale" in message and "holding position" in message
    assert not e.value.interrupted and list(tmp_path.iterdir()) == []


def test_a_gripper_overload_flags_the_episode_and_recording_goes_on(tmp_path, guarded_rig):
    settings = RecordSettings(task="demo", episodes=2, steps=60, out_dir=tmp_path)
    lines = []
    with guarded_rig(operator=False) as (rig, emus, leaders, followers), _cameras() as cams:
        emu = emus["follower_left"]
        gripper = rig.arms["follower_left"].gripper.master_id

        class Overload(Keys):  # the episode polls once per step: overload in its tenth step
            def poll(self):
                if len(self.script) == 124 - 10:  # of 124 polls scripted: "", 60 steps, "k", twice
                    emu.trigger_overload(gripper)
                return super().poll()

        keys = Overload(["", *[None] * 60, "k", "", *[None] * 60, "k"])
        result = record_session(leaders, followers, cams, settings, 200, keys=keys, say=lines.append)
        assert emu.register(gripper, "Hardware_Error_Status") == 0  # rebooted before the second
    first, second = (EpisodeFile(p) for p in result.paths)
    assert first.attrs["gripper_fault"] == "follower_left" and first.length == 60
    assert second.attrs["gripper_fault"] == "" and second.length == 60
    assert any("gripper overload on follower_left" in line for line in lines)
