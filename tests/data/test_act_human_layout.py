"""The original ACT human sim datasets (``sim_transfer_cube_human``, ``sim_insertion_human``
of tonyzhaozh/act): a synthetic file in their layout opens, trains and names no task.

Their layout is record_sim_episodes.py's: ``attrs['sim'] = True`` and nothing else,
``/observations/qpos`` and ``qvel`` (T, 14), ``/observations/images/top`` (T, 480, 640, 3)
uint8 chunked (1, 480, 640, 3), ``/action`` (T, 14); no env_state, effort, task or seed,
no checksums; T = 500 for insertion (constants.py, episode_len of sim_insertion_human).
The test uses 32x40 images to stay small; nothing in the reader depends on the size.
"""

from __future__ import annotations

import h5py
import numpy as np

from alohakit.data.hdf5 import EpisodeFile
from alohakit.data.lerobot import open_episodes
from alohakit.robot import start_qpos

T, H, W = 500, 32, 40


def write_original(path, seed):
    rng = np.random.default_rng(seed)
    qpos = np.tile(start_qpos(), (T, 1)) + 0.01 * rng.standard_normal((T, 14)).cumsum(0) / 20
    with h5py.File(path, "w", rdcc_nbytes=1024 ** 2 * 2) as root:
        root.attrs["sim"] = True
        obs = root.create_group("observations")
        image = obs.create_group("images")
        image.create_dataset("top", (T, H, W, 3), dtype="uint8", chunks=(1, H, W, 3))[...] = rng.integers(
            0, 255, (T, H, W, 3), dtype=np.uint8)
        obs.create_dataset("qpos", (T, 14), dtype="float32")[...] = qpos
        obs.create_dataset("qvel", (T, 14), dtype="float32")[...] = np.gradient(qpos, axis=0)
        root.create_dataset("action", (T, 14), dtype="float32")[...] = np.roll(qpos, -1, axis=0)
    return qpos


def test_reader_opens_the_original_human_insertion_layout(tmp_path):
    qpos = write_original(tmp_path / "episode_0.hdf5", 0)
    with EpisodeFile(tmp_path / "episode_0.hdf5") as f:
        assert f.length == T and f.cameras == ("top",) and f.sim and not f.checksummed
        assert f.attrs == {"sim": True} and f.env_state is None and f.effort is None
        np.testing.assert_allclose(f.qpos, qpos, atol=1e-6)
        assert f.image("top", 499).shape == (H, W, 3)
        episode = f.to_episode()
    assert len(episode.qpos) == T and episode.attrs == {} and episode.images["top"].shape == (T, H, W, 3)


def test_a_folder_of_them_trains_with_its_task_given(tmp_path, one_torch_thread):
    (tmp_path / "data").mkdir()
    for i in range(3):
        write_original(tmp_path / "data" / f"episode_{i}.hdf5", i)
    readers = open_episodes(tmp_path / "data")
    assert [r.length for r in readers] == [T] * 3
    from alohakit.checkpoint import load_run
    from alohakit.evaluate_run import training_data
    from alohakit.policies.config import make_config
    from alohakit.train import TrainConfig, train

    act = make_config("cpu", image_size=(32, 40), d_model=32, dim_feedforward=64, chunk_size=10, batch_size=2)
    train(act, TrainConfig(str(tmp_path / "data"), steps=2, val_every=2, device="cpu"), tmp_path / "run")
    task, size, seeds = training_data(load_run(tmp_path / "run"))
    assert task is None and size == (H, W) and seeds == []  # the files name no task: eval needs --task
