"""Observation histories: dataset windows against the episodes, rollout windows, their padding."""

from __future__ import annotations

import numpy as np
import torch

from alohakit.data.dataset import ChunkDataset, compute_dataset_stats
from alohakit.policies.baselines.history import HistoryDataset, ObservationHistory, history_steps


def test_history_steps_clamp_to_the_episode_start_and_flag_it():
    steps, pad = history_steps(np.array([10, 12, 3]), np.array([10, 10, 0]), 4)
    np.testing.assert_array_equal(steps, [[10, 10, 10, 10], [10, 10, 11, 12], [0, 1, 2, 3]])
    np.testing.assert_array_equal(pad, [[True, True, True, False], [True, False, False, False], [False] * 4])


def test_history_dataset_windows_match_the_episodes(tmp_path, write_episodes):
    paths = write_episodes(tmp_path, [5, 7], image_hw=(32, 32))
    stats = compute_dataset_stats(paths, use_env_state=False)
    base = ChunkDataset(paths, cameras=("top",), image_size=(32, 32), chunk_size=2, stats=stats,
                        use_env_state=False, in_memory=True)
    data = HistoryDataset(base, history=3)
    batch = data.__getitems__([0, 6, 11])  # episode 0 t=0; episode 1 t=1 and t=6
    assert batch["history_images"].shape == (3, 3, 1, 3, 32, 32)
    np.testing.assert_array_equal(batch["history_pad"], [[True, True, False], [True, False, False], [False] * 3])
    for b, flat in enumerate([[0, 0, 0], [5, 5, 6], [9, 10, 11]]):
        one = base.__getitems__(flat)
        torch.testing.assert_close(batch["history_qpos"][b], one["qpos"])
        torch.testing.assert_close(batch["history_action"][b], one["action"][:, 0])
        assert torch.equal(batch["history_images"][b], one["images"])
    torch.testing.assert_close(batch["qpos"], batch["history_qpos"][:, -1])  # the window ends now
    features = np.arange(len(base), dtype=np.float32)[:, None] * np.ones((1, 4), np.float32)
    featured = HistoryDataset(base, history=3, features=features).__getitems__([6])
    np.testing.assert_array_equal(featured["history_features"][0, :, 0], [5, 5, 6])


def test_observation_history_pads_like_the_dataset_and_resets():
    window = ObservationHistory(3)
    got, pad = window.push(torch.tensor([1.0]))
    assert got.tolist() == [[1.0]] * 3 and pad.tolist() == [True, True, False]
    window.push(torch.tensor([2.0]))
    window.push(torch.tensor([3.0]))
    got, pad = window.push(torch.tensor([4.0]))
    assert got.flatten().tolist() == [2.0, 3.0, 4.0] and not pad.any()
    window.reset()
    got, pad = window.push(torch.tensor([9.0]))
    assert got.flatten().tolist() == [9.0] * 3 and len(window) == 1
