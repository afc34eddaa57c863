"""Damaged episode files: every truncation or byte flip either ends in EpisodeFormatError
naming the file, or reads back numbers identical to the original; never another exception,
never altered numbers. Files without checksums get plausibility checks instead."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from alohakit.data.episode import Episode, EpisodeBuilder
from alohakit.data.hdf5 import EpisodeFile, EpisodeFormatError, read_episode, write_episode
from alohakit.data.integrity import check_folder

T = 20
H, W = 24, 32


def recorded_episode(seed: int = 0) -> Episode:
    """A small episode built step by step as a recorder does, with one camera of smooth
    gradients and a moving square (compressible, like real frames)."""
    rng = np.random.default_rng(seed)
    builder = EpisodeBuilder(sim=True)
    yy, xx = np.mgrid[0:H, 0:W]
    for t in range(T):
        image = np.stack([(xx * 8 + t) % 256, yy * 10, np.full_like(xx, 90)], axis=-1).astype(np.uint8)
        image[4:10, t:t + 6] = (250, 20, 20)
        qpos = rng.uniform(-1, 1, 14).astype(np.float32)
        builder.add(qpos, rng.uniform(-1, 1, 14).astype(np.float32), qpos + np.float32(0.01),
                    images={"top": image}, env_state=rng.uniform(-1, 1, 7).astype(np.float32))
    return builder.build({"task": "transfer_cube", "seed": seed, "max_reward": 4, "success": True})


def damaged_copies(data: bytes, n_truncations: int = 10, n_flips: int = 20, seed: int = 1234):
    """(name, bytes) of truncations at evenly spread offsets and of random byte flips."""
    for i in range(n_truncations):
        keep = int(len(data) * (i + 0.5) / n_truncations)
        yield f"trunc{keep}", data[:keep]
    rng = np.random.default_rng(seed)
    for i in range(n_flips):
        damaged = bytearray(data)
        for offset in rng.integers(0, len(data), size=1 + i % 4):
            damaged[offset] ^= 1 << int(rng.integers(0, 8))
        yield f"flip{i}", bytes(damaged)


def same_episode(a: Episode, b: Episode) -> bool:
    arrays = ("qpos", "qvel", "action", "effort", "env_state")
    if any((getattr(a, k) is None) != (getattr(b, k) is None) for k in arrays):
        return False
    if any(getattr(a, k) is not None and not np.array_equal(getattr(a, k), getattr(b, k)) for k in arrays):
        return False
    if sorted(a.images) != sorted(b.images) or a.sim != b.sim or a.attrs != b.attrs:
        return False
    return all(np.array_equal(a.images[c], b.images[c]) for c in a.images)


@pytest.mark.parametrize("compression", ["gzip", "none"])
def test_damage_is_reported_or_harmless(tmp_path, compression):
    original = tmp_path / "original.hdf5"
    write_episode(original, recorded_episode(), compression=compression)
    reference = read_episode(original)
    outcomes = {"error": 0, "identical": 0}
    for name, data in damaged_copies(original.read_bytes()):
        path = tmp_path / f"{name}.hdf5"
        path.write_bytes(data)
        try:
            back = read_episode(path)
        except EpisodeFormatError as e:
            assert str(path) in str(e), e
            assert "\n" not in str(e)
            outcomes["error"] += 1
        else:
            assert same_episode(back, reference), f"{name}: read back altered numbers"
            outcomes["identical"] += 1
    assert outcomes["error"] >= 10  # every truncation at least


def test_check_folder_names_each_bad_file(tmp_path):
    for i in range(3):
        write_episode(tmp_path / f"episode_{i}.hdf5", recorded_episode(i))
    bad = tmp_path / "episode_1.hdf5"
    data = bad.read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    n, problems = check_folder(tmp_path, progress=False)
    assert n == 3 and [p.path.name for p in problems] == ["episode_1.hdf5"]
    assert str(bad) in problems[0].message


def test_writer_checksums_every_dataset(tmp_path):
    path = tmp_path / "episode_0.hdf5"
    write_episode(path, recorded_episode(), compression="gzip")
    with h5py.File(path, "r") as f:
        datasets = []
        f.visititems(lambda _, obj: datasets.append(obj) if isinstance(obj, h5py.Dataset) else None)
        assert datasets and all(ds.fletcher32 for ds in datasets)
        assert f["/observations/images/top"].compression == "gzip"
    assert EpisodeFile(path).checksummed


def _write_unchecksummed(path, episode: Episode) -> None:
    """The original ACT writer's layout: contiguous float datasets, no filters."""
    with h5py.File(path, "w") as f:
        f.attrs["sim"] = True
        f["/observations/qpos"] = episode.qpos
        f["/observations/qvel"] = episode.qvel
        f["/action"] = episode.action
        f.create_dataset("/observations/images/top", data=episode.images["top"], chunks=(1, H, W, 3))


@pytest.mark.parametrize(
    ("key", "index", "value", "expected"),
    [
        ("/observations/qpos", (5, 2), np.nan, "'/observations/qpos'[5, 2]"),
        ("/action", (7, 0), 1e30, "'/action'[7, 0]"),
        ("/action", (3, 6), 40.0, "'/action'[3, 6]"),  # a gripper far outside its normalized band
        ("/observations/qvel", (9, 1), -np.inf, "'/observations/qvel'[9, 1]"),
    ],
)
def test_files_without_checksums_get_plausibility_checks(tmp_path, key, index, value, expected):
    path = tmp_path / "episode_0.hdf5"
    episode = recorded_episode()
    getattr(episode, {"/observations/qpos": "qpos", "/action": "action", "/observations/qvel": "qvel"}[key])[index] = value
    _write_unchecksummed(path, episode)
    with EpisodeFile(path) as ef:
        assert not ef.checksummed
        with pytest.raises(EpisodeFormatError, match=str(path)) as info:
            ef.to_episode()
    assert expected in str(info.value)


def test_plausible_file_without_checksums_loads(tmp_path):
    path = tmp_path / "episode_0.hdf5"
    episode = recorded_episode()
    _write_unchecksummed(path, episode)
    back = read_episode(path)
    np.testing.assert_array_equal(back.qpos, episode.qpos)
