import cv2
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from alohakit.data.dataset import ChunkDataset, collate_batch, compute_dataset_stats, list_episodes, scan_episodes
from alohakit.data.frames import decode_frame
from alohakit.data.hdf5 import EpisodeFile
from alohakit.data.sampler import StepBatchSampler
from alohakit.data.split import split_episodes


def _dataset(paths, in_memory=True, chunk=8, cameras=("top",), size=(32, 40), env_state=False):
    stats = compute_dataset_stats(paths, use_env_state=env_state)
    return ChunkDataset(paths, cameras=cameras, image_size=size, chunk_size=chunk, stats=stats,
                        use_env_state=env_state, in_memory=in_memory), stats


def test_chunk_and_is_pad_at_episode_end(tmp_path, write_episodes):
    paths = write_episodes(tmp_path, [10, 6], cameras=())
    ds, stats = _dataset(paths, cameras=())
    assert len(ds) == 16
    mean = np.asarray(stats["action"]["mean"], np.float32)
    std = np.asarray(stats["action"]["std"], np.float32)
    raw = EpisodeFile(paths[1]).action  # the second episode: flat indices 10..15
    sample = ds[10 + 3]  # t = 3 of a 6-step episode: 3 real actions, 5 padded
    assert sample["is_pad"].tolist() == [False] * 3 + [True] * 5
    np.testing.assert_allclose(sample["action"][:3].numpy(), (raw[3:6] - mean) / std, rtol=1e-6)
    assert torch.all(sample["action"][3:] == 0)
    qmean = np.asarray(stats["qpos"]["mean"], np.float32)
    qstd = np.asarray(stats["qpos"]["std"], np.float32)
    np.testing.assert_allclose(sample["qpos"].numpy(), (EpisodeFile(paths[1]).qpos[3] - qmean) / qstd,
                               rtol=1e-6)
    last = ds[15]
    assert last["is_pad"].tolist() == [False] + [True] * 7
    first = ds[0]  # chunk inside the first episode, none of the second
    assert not first["is_pad"].any()
    np.testing.assert_allclose(first["action"].numpy(), (EpisodeFile(paths[0]).action[:8] - mean) / std,
                               rtol=1e-6)


def test_batch_shapes_and_dtypes(tmp_path, write_episodes):
    paths = write_episodes(tmp_path, [9], cameras=("top", "angle"), env_state_dim=7)
    ds, _ = _dataset(paths, cameras=("angle", "top"), env_state=True)
    batch = ds.__getitems__([0, 4, 8])
    assert batch["qpos"].shape == (3, 14) and batch["qpos"].dtype == torch.float32
    assert batch["images"].shape == (3, 2, 3, 32, 40) and batch["images"].dtype == torch.uint8
    assert batch["env_state"].shape == (3, 7)
    assert batch["action"].shape == (3, 8, 14) and batch["is_pad"].dtype == torch.bool


def test_images_resized_with_inter_area_in_config_order(tmp_path, write_episodes):
    paths = write_episodes(tmp_path, [5], cameras=("top", "angle"), image_hw=(48, 64))
    ep = EpisodeFile(paths[0])
    for in_memory in (True, False):
        ds, _ = _dataset(paths, in_memory=in_memory, cameras=("angle", "top"), size=(32, 40))
        images = ds[2]["images"].numpy()  # (2, 3, 32, 40)
        for c, cam in enumerate(("angle", "top")):
            expected = cv2.resize(ep.image(cam, 2), (40, 32), interpolation=cv2.INTER_AREA)
            np.testing.assert_array_equal(images[c], expected.transpose(2, 0, 1))
    frame = ep.image("top", 0)
    np.testing.assert_array_equal(decode_frame(frame, (48, 64)), frame.transpose(2, 0, 1))


def test_lazy_workers_match_in_memory(tmp_path, write_episodes):
    paths = write_episodes(tmp_path, [7, 11], cameras=("top",))
    eager, stats = _dataset(paths, in_memory=True)
    parallel = ChunkDataset(paths, cameras=("top",), image_size=(32, 40), chunk_size=8, stats=stats,
                            use_env_state=False, in_memory=True, decode_workers=2)
    assert torch.equal(parallel.__getitems__(range(18))["images"], eager.__getitems__(range(18))["images"])
    lazy, _ = _dataset(paths, in_memory=False)
    sampler = StepBatchSampler(len(lazy), batch_size=4, seed=3, steps=3)
    loader = DataLoader(lazy, batch_sampler=sampler, collate_fn=collate_batch, num_workers=2)
    for indices, batch in zip(sampler, loader):
        expected = eager.__getitems__(indices)
        for key in expected:
            assert torch.equal(batch[key], expected[key]), key


def test_missing_camera_names_the_file(tmp_path, write_episodes):
    paths = write_episodes(tmp_path, [4, 4], cameras=("top",))
    with pytest.raises(ValueError, match=r"episode_0\.hdf5: has no camera \['left_wrist'\]"):
        _dataset(paths, cameras=("top", "left_wrist"))


def test_env_state_required_when_asked(tmp_path, write_episodes):
    paths = write_episodes(tmp_path, [4], cameras=())
    with pytest.raises(ValueError, match="episode_0.hdf5: has no env_state"):
        ChunkDataset(paths, cameras=(), image_size=(32, 32), chunk_size=4,
                     stats={k: {"mean": [0.0] * 7, "std": [1.0] * 7} for k in ("env_state",)}
                     | compute_dataset_stats(paths, use_env_state=False),
                     use_env_state=True, in_memory=True)


def test_sampler_uniform_over_timesteps(tmp_path):
    lengths = [3, 10, 27]
    n = sum(lengths)
    sampler = StepBatchSampler(n, batch_size=4, seed=0, steps=n * 5 // 4)  # 5 epochs exactly
    drawn = np.concatenate([b for b in sampler])
    counts = np.bincount(drawn, minlength=n)
    assert np.all(counts == 5)  # each timestep once per epoch, so episodes by length
    starts = np.cumsum([0] + lengths[:-1])
    per_episode = [counts[s:s + length].sum() for s, length in zip(starts, lengths)]
    assert per_episode == [5 * length for length in lengths]


def test_sampler_depends_only_on_seed_and_step():
    full = list(StepBatchSampler(50, batch_size=8, seed=1, steps=20))
    resumed = list(StepBatchSampler(50, batch_size=8, seed=1, start_step=13, steps=7))
    assert resumed == full[13:]
    ranks = [list(StepBatchSampler(50, 8, seed=1, steps=20, rank=r, world_size=2)) for r in (0, 1)]
    assert [a + b for a, b in zip(*ranks)] == full
    assert list(StepBatchSampler(50, 8, seed=2, steps=20)) != full
    with pytest.raises(ValueError, match="not divisible"):
        StepBatchSampler(50, 7, seed=0, world_size=2)


def test_split_and_listing(tmp_path, write_episodes):
    paths = write_episodes(tmp_path, [3] * 12, cameras=(), seed=40)
    listed = list_episodes(tmp_path)
    assert [p.name for p in listed[:3]] == ["episode_0.hdf5", "episode_1.hdf5", "episode_2.hdf5"]
    assert listed[10].name == "episode_10.hdf5"
    train, val = split_episodes(listed, 0.2, seed=5)
    assert len(val) == 2 and len(train) == 10 and not set(train) & set(val)
    assert split_episodes(listed, 0.2, seed=5) == (train, val)
    assert split_episodes(listed, 0.0, seed=5) == (listed, [])
    assert [i.seed for i in scan_episodes(paths)] == list(range(40, 52))
    with pytest.raises(ValueError, match="--val-fraction 0"):
        split_episodes(listed[:1], 0.2, seed=0)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no .hdf5 episodes"):
        list_episodes(tmp_path / "empty")
    with pytest.raises(ValueError, match="does not exist"):
        list_episodes(tmp_path / "missing")
