import json

import numpy as np
import pytest

from alohakit.data.dataset import compute_dataset_stats
from alohakit.data.hdf5 import EpisodeFile
from alohakit.data.stats import STD_MIN, compute_stats, load_stats, save_stats, stats_arrays


def test_stats_match_numpy_over_all_frames():
    rng = np.random.default_rng(0)
    episodes = [rng.normal(3.0, 2.0, size=(n, 14)) for n in (5, 17, 40)]
    episodes[1][:, 4] = 7.0  # a joint that never moves in one episode only
    stats = compute_stats({"qpos": episodes})
    frames = np.concatenate(episodes)
    np.testing.assert_allclose(stats["qpos"]["mean"], frames.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(stats["qpos"]["std"], frames.std(axis=0), rtol=1e-12)


def test_std_is_clipped_below():
    frames = np.zeros((10, 14))
    frames[:, 0] = np.arange(10)  # std ~2.87, kept
    frames[:, 1] = 1e-4 * np.arange(10)  # std ~3e-4, clipped
    std = compute_stats({"action": [frames]})["action"]["std"]
    assert std[0] == pytest.approx(np.arange(10).std())
    assert std[1] == STD_MIN and std[2] == STD_MIN


def test_dataset_stats_from_files(tmp_path, write_episodes):
    paths = write_episodes(tmp_path, [12, 30], cameras=(), env_state_dim=7)
    stats = compute_dataset_stats(paths, use_env_state=True)
    for key in ("qpos", "action", "env_state"):
        frames = np.concatenate([getattr(EpisodeFile(p), key) for p in paths]).astype(np.float64)
        np.testing.assert_allclose(stats[key]["mean"], frames.mean(axis=0), rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(stats[key]["std"], np.maximum(frames.std(axis=0), STD_MIN), rtol=1e-6)
    assert set(compute_dataset_stats(paths, use_env_state=False)) == {"qpos", "action"}


def test_json_round_trip_and_damaged_file(tmp_path):
    stats = compute_stats({"qpos": [np.arange(28.0).reshape(2, 14)]})
    path = tmp_path / "stats.json"
    save_stats(path, stats)
    assert load_stats(path) == stats
    mean, std = stats_arrays(load_stats(path), ["qpos"])["qpos"]
    assert mean.dtype == np.float32 and mean.shape == (14,)
    with pytest.raises(ValueError, match="lack 'action'"):
        stats_arrays(stats, ["action"])
    path.write_text(json.dumps({"qpos": {"mean": [0.0], "std": [0.0]}}))
    with pytest.raises(ValueError, match="std >= "):
        load_stats(path)


def test_inconsistent_widths_rejected():
    with pytest.raises(ValueError, match="one width"):
        compute_stats({"qpos": [np.zeros((3, 14)), np.zeros((3, 7))]})
