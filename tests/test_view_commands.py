"""alohakit replay / video / plot on a small real episode (scripted transfer cube, 48x64)."""

from __future__ import annotations

import dataclasses

import imageio.v2 as imageio
import numpy as np
import pytest

from alohakit.cli import main
from alohakit.commands.plot import plot_joints
from alohakit.commands.replay import replay_episode
from alohakit.data.hdf5 import EpisodeFile, read_episode, write_episode
from alohakit.data.video import grid_shape, tile
from alohakit.robot import STATE_NAMES
from alohakit.scripted import scripted_episode
from alohakit.sim import SimSpec


@pytest.fixture(scope="module")
def episode_path(tmp_path_factory):
    episode, info = scripted_episode(SimSpec("transfer_cube", cameras=("top", "angle"), height=48, width=64), 0)
    assert info["success"]
    path = tmp_path_factory.mktemp("view") / "episode_0.hdf5"
    write_episode(path, episode)
    return path


def test_replay_succeeds_and_is_deterministic(episode_path, capsys):
    assert main(["replay", str(episode_path)]) == 0
    out = capsys.readouterr().out
    assert "replay succeeds, stage reached 4/4 (Transfer)" in out and "recorded: stage 4/4" in out
    with EpisodeFile(episode_path) as ef:
        first, second = replay_episode(ef), replay_episode(ef)
        recorded = ef.qpos
    assert first.success and first.max_reward == 4
    held = first.stages == 4
    assert first.stages.shape == (len(recorded),) and first.stages.max() == 4 and not held[0]
    assert f"stage 4 held for {held.sum()} of {len(held)} steps (first at step {np.argmax(held)}); " \
           f"the last step is at stage {first.stages[-1]}" in out
    np.testing.assert_array_equal(first.qpos, second.qpos)
    # Before any contact the replay follows the recording to float32 rounding: the same
    # object pose and actions drive the same physics.
    np.testing.assert_allclose(first.qpos[:150], recorded[:150], atol=1e-6)


def test_replay_reports_failure_with_exit_code_1(episode_path, tmp_path, capsys):
    episode = read_episode(episode_path)
    frozen = dataclasses.replace(episode, action=np.repeat(episode.action[:1], len(episode), axis=0))
    write_episode(tmp_path / "frozen.hdf5", frozen)  # arms never move: nothing is touched
    assert main(["replay", str(tmp_path / "frozen.hdf5")]) == 1
    assert "replay fails, stage reached 0/4 (none)" in capsys.readouterr().out


def test_replay_needs_the_object_pose(episode_path, tmp_path, capsys):
    episode = dataclasses.replace(read_episode(episode_path), env_state=None)
    write_episode(tmp_path / "no_pose.hdf5", episode)
    assert main(["replay", str(tmp_path / "no_pose.hdf5")]) == 2
    assert "has no '/observations/env_state'" in capsys.readouterr().err


def test_replay_refuses_an_episode_of_the_real_robot(episode_path, tmp_path, capsys):
    episode = dataclasses.replace(read_episode(episode_path), sim=False)
    write_episode(tmp_path / "real.hdf5", episode)
    assert main(["replay", str(tmp_path / "real.hdf5")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("alohakit replay: error: ") and "recorded on a real robot" in err
    assert "only sim episodes replay" in err and len(err.strip().splitlines()) == 1


def test_view_commands_report_a_broken_file_in_one_line(tmp_path, capsys):
    (tmp_path / "broken.hdf5").write_bytes(b"not hdf5")
    for verb, extra in (("replay", []), ("video", ["-o", str(tmp_path / "v.mp4")]),
                        ("plot", ["-o", str(tmp_path / "p.png")])):
        assert main([verb, str(tmp_path / "broken.hdf5"), *extra]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"alohakit {verb}: error: ") and len(err.strip().splitlines()) == 1, err


def test_video_tiles_all_cameras_at_the_recording_fps(episode_path, tmp_path, capsys):
    out = tmp_path / "out.mp4"
    assert main(["video", str(episode_path), "-o", str(out)]) == 0
    assert "400 frames at 50 fps, cameras angle, top in a 1x2 grid" in capsys.readouterr().out
    reader = imageio.get_reader(str(out))
    assert reader.get_meta_data()["fps"] == 50
    frames = [frame for frame in reader]
    reader.close()
    assert len(frames) == 400 and frames[0].shape == (48, 128, 3)
    with EpisodeFile(episode_path) as ef:
        expected = np.concatenate([ef.image("angle", 200), ef.image("top", 200)], axis=1)
    assert np.abs(frames[200].astype(int) - expected).mean() < 8  # lossy H.264


def test_tile_grid():
    assert [grid_shape(n) for n in (1, 2, 3, 4, 5)] == [(1, 1), (1, 2), (2, 2), (2, 2), (2, 3)]
    a = np.full((3, 5, 3), 10, np.uint8)
    b = np.full((6, 10, 3), 200, np.uint8)  # another size: resized to the first one's
    out = tile([a, b, a])
    assert out.shape == (6, 10, 3)  # 2x2 grid of 3x5 tiles, already even
    assert (out[:3, :5] == 10).all() and (out[:3, 5:] == 200).all() and (out[3:, :5] == 10).all()
    assert (out[3:, 5:] == 0).all()  # the empty cell
    assert tile([a]).shape == (4, 6, 3)  # padded to even sides for H.264


def test_plot_shows_qpos_and_action_of_every_dimension(episode_path, tmp_path, capsys):
    out = tmp_path / "joints.png"
    assert main(["plot", str(episode_path), "-o", str(out), "--dpi", "30"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with EpisodeFile(episode_path) as ef:
        qpos, action = ef.qpos, ef.action
    fig = plot_joints(qpos, action, fps=50)
    axes = {ax.get_title(): ax for ax in fig.axes}
    assert sorted(axes) == sorted(STATE_NAMES)
    for i, name in enumerate(STATE_NAMES):
        q_line, a_line = axes[name].get_lines()
        np.testing.assert_array_equal(q_line.get_ydata(), qpos[:, i])
        np.testing.assert_array_equal(a_line.get_ydata(), action[:, i])
        assert q_line.get_xdata()[-1] == pytest.approx(399 / 50)
