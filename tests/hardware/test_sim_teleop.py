"""Sim teleoperation: emulated leaders drive the simulated followers; the recorded
episode replays to the same states; the live view file."""


import numpy as np
import pytest

from alohakit.data.hdf5 import EpisodeFile
from alohakit.hardware.session.episodes import RecordSettings
from alohakit.hardware.session.sim_teleop import FileView, make_view, sim_teleop_session
from alohakit.sim import SimSpec, make_env



pytestmark = pytest.mark.usefixtures("quick_ceremony")


def test_sim_teleop_records_an_episode_that_replays_to_the_same_state(tmp_path, guarded_rig):
    env = make_env(SimSpec("transfer_cube", cameras=("top",), height=48, width=64))
    settings = RecordSettings(task="transfer_cube", episodes=1, steps=40, out_dir=tmp_path / "eps")
    view = FileView(tmp_path / "view.jpg", period_s=0.05)
    with guarded_rig() as (rig, emus, leaders, followers):
        result = sim_teleop_session(leaders, env, settings, first_seed=3, view=view)
    view.close()
    assert (tmp_path / "view.jpg").stat().st_size > 0
    ep = EpisodeFile(result.paths[0]).to_episode()
    assert len(ep) == 40 and ep.sim and ep.attrs["seed"] == 3 and ep.env_state.shape == (40, 7)
    assert np.ptp(ep.action[:, 0]) > 0.01  # the leaders moved the sim arms
    # The sim followed the leader: waist position tracks the commanded waist.
    assert np.corrcoef(ep.qpos[10:, 0], ep.action[10:, 0])[0, 1] > 0.5
    # Replay the actions from the same seed: the same states, to the final one.
    replay = make_env(SimSpec("transfer_cube", cameras=(), height=48, width=64))
    obs, _ = replay.reset(seed=3)
    states = []
    for a in ep.action:
        states.append(obs["qpos"])
        obs, *_ = replay.step(a)
    np.testing.assert_allclose(np.array(states), ep.qpos, atol=1e-5)  # float32 on disk
    np.testing.assert_allclose(states[-1], ep.qpos[-1], atol=1e-5)


def test_views():
    with pytest.raises(ValueError, match="window"):
        make_view("popup", None)
    assert make_view("none", None).show({}, None) is None


def test_window_view_needs_a_display(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(RuntimeError, match="--view file"):
        make_view("window", None)
