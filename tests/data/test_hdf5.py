"""ACT-layout episode files: exact round trips, old-reader compatibility, the act-plus-plus
compressed layout, and clear errors on damaged files."""

from __future__ import annotations

import multiprocessing
import pickle

import cv2
import h5py
import numpy as np
import pytest

from alohakit import __version__
from alohakit.data.episode import Episode
from alohakit.data.hdf5 import (
    COMPRESSIONS,
    EpisodeFile,
    EpisodeFormatError,
    read_episode,
    write_episode,
)

T = 6


def make_episode(rng: np.random.Generator, *, real: bool = False) -> Episode:
    """Random episode whose floats are exactly representable in float32 and lie within the
    plausibility bands the reader applies to files without checksums."""

    def f32(*shape):
        return rng.uniform(-1, 1, size=shape).astype(np.float32)

    return Episode(
        qpos=f32(T, 14),
        qvel=f32(T, 14),
        action=f32(T, 14),
        images={
            "top": rng.integers(0, 256, (T, 12, 16, 3), dtype=np.uint8),
            "angle": rng.integers(0, 256, (T, 8, 10, 3), dtype=np.uint8),
        },
        effort=f32(T, 14) if real else None,
        env_state=None if real else f32(T, 7),
        sim=not real,
        attrs={"task": "transfer_cube", "seed": 7, "max_reward": 4, "success": True, "fps": 50},
    )


@pytest.fixture
def episode() -> Episode:
    return make_episode(np.random.default_rng(0))


def assert_same_episode(a: Episode, b: Episode) -> None:
    for name in ("qpos", "qvel", "action", "effort", "env_state"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert y.dtype == np.float32 and np.array_equal(x, y), name
    assert sorted(a.images) == sorted(b.images)
    for cam in a.images:
        assert b.images[cam].dtype == np.uint8 and np.array_equal(a.images[cam], b.images[cam]), cam
    assert a.sim == b.sim


@pytest.mark.parametrize("compression", COMPRESSIONS)
@pytest.mark.parametrize("real", [False, True])
def test_round_trip_is_bit_exact(tmp_path, compression, real):
    ep = make_episode(np.random.default_rng(1), real=real)
    path = tmp_path / "episode_0.hdf5"
    write_episode(path, ep, compression=compression)
    back = read_episode(path)
    assert_same_episode(ep, back)
    assert back.attrs == {**ep.attrs, "alohakit_version": __version__}
    # Writing what was read gives the same bytes: the writer is deterministic.
    write_episode(tmp_path / "again.hdf5", back, compression=compression)
    assert (tmp_path / "again.hdf5").read_bytes() == path.read_bytes()


def test_float64_input_is_stored_as_float32(tmp_path, episode):
    episode.qpos = episode.qpos.astype(np.float64) + 1e-12
    write_episode(tmp_path / "e.hdf5", episode)
    with h5py.File(tmp_path / "e.hdf5") as f:
        assert f["/observations/qpos"].dtype == np.float32
        np.testing.assert_array_equal(f["/observations/qpos"][()], episode.qpos.astype(np.float32))


@pytest.mark.parametrize("compression", COMPRESSIONS)
def test_a_reader_knowing_only_the_original_layout_loads_it(tmp_path, episode, compression):
    path = tmp_path / "episode_0.hdf5"
    write_episode(path, episode, compression=compression)
    # What the original ACT's loader does, nothing more (tonyzhaozh/act utils.py).
    with h5py.File(path, "r") as root:
        is_sim = root.attrs["sim"]
        qpos = root["/observations/qpos"][()]
        qvel = root["/observations/qvel"][()]
        action = root["/action"][()]
        image_dict = {cam: root[f"/observations/images/{cam}"][()] for cam in ("top", "angle")}
        chunks = root["/observations/images/top"].chunks
        stored_filter = root["/observations/images/top"].compression
        start_ts = 3
        frame = root["/observations/images/top"][start_ts]
        qpos_t = root["/observations/qpos"][start_ts]
    assert is_sim
    assert qpos.dtype == qvel.dtype == action.dtype == np.float32
    assert qpos.shape == qvel.shape == action.shape == (T, 14)
    np.testing.assert_array_equal(action, episode.action)
    np.testing.assert_array_equal(image_dict["angle"], episode.images["angle"])
    np.testing.assert_array_equal(frame, episode.images["top"][start_ts])
    np.testing.assert_array_equal(qpos_t, episode.qpos[start_ts])
    assert chunks == (1, 12, 16, 3)
    assert stored_filter == (None if compression == "none" else compression)


def test_lazy_reader_fields(tmp_path, episode):
    path = tmp_path / "episode_0.hdf5"
    write_episode(path, episode)
    ef = EpisodeFile(path)  # without `with`
    assert ef.length == T and ef.cameras == ("angle", "top") and ef.sim and not ef.compressed
    assert ef.effort is None
    np.testing.assert_array_equal(ef.env_state, episode.env_state)
    np.testing.assert_array_equal(ef.image("top", 4), episode.images["top"][4])
    np.testing.assert_array_equal(ef.image("top", -1), episode.images["top"][-1])
    sub = ef.to_episode(cameras=["top"])
    assert sub.cameras == ("top",)
    with pytest.raises(ValueError, match="no camera 'left_wrist'"):
        ef.image("left_wrist", 0)
    with pytest.raises(IndexError, match="out of range"):
        ef.image("top", T)
    ef.close()


def test_one_frame_is_read_without_touching_the_others(tmp_path):
    """Corrupt the stored chunk of frame 2: frames 1 and 3 still read, frame 2 and the
    whole-episode read fail with a clear error."""
    episode = smooth_episode()  # compressible, so each chunk really goes through lzf
    path = tmp_path / "episode_0.hdf5"
    write_episode(path, episode, compression="lzf")
    with h5py.File(path) as f:
        info = f["/observations/images/top"].id.get_chunk_info(2)
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset)
        fh.write(b"\xff" * info.size)
    with EpisodeFile(path) as ef:
        np.testing.assert_array_equal(ef.image("top", 1), episode.images["top"][1])
        np.testing.assert_array_equal(ef.image("top", 3), episode.images["top"][3])
        with pytest.raises(EpisodeFormatError, match="observations/images/top"):
            ef.image("top", 2)
        with pytest.raises(EpisodeFormatError, match=str(path)):
            ef.to_episode()


def _read_frame(ef: EpisodeFile) -> np.ndarray:
    return ef.image("top", 2)


def test_reader_survives_pickling_and_fork(tmp_path, episode):
    path = tmp_path / "episode_0.hdf5"
    write_episode(path, episode)
    ef = EpisodeFile(path)
    ef.qpos  # opened in the parent before the fork, as a DataLoader's dataset would be
    clone = pickle.loads(pickle.dumps(ef))
    np.testing.assert_array_equal(clone.image("top", 2), episode.images["top"][2])
    with multiprocessing.get_context("fork").Pool(2) as pool:
        frames = pool.map(_read_frame, [ef, ef, ef])
    for frame in frames:
        np.testing.assert_array_equal(frame, episode.images["top"][2])
    np.testing.assert_array_equal(ef.image("top", 2), episode.images["top"][2])  # parent still fine


def test_failed_write_leaves_neither_file_nor_temp(tmp_path, episode, monkeypatch):
    path = tmp_path / "episode_0.hdf5"
    write_episode(path, episode)
    before = path.read_bytes()

    def explode(*args, **kwargs):
        raise KeyboardInterrupt  # as if Ctrl-C arrived in the middle of writing images

    monkeypatch.setattr(h5py.Group, "create_group", explode)
    with pytest.raises(KeyboardInterrupt):
        write_episode(path, make_episode(np.random.default_rng(5)))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode_0.hdf5"]


def test_writer_rejects_bad_arguments(tmp_path, episode):
    with pytest.raises(ValueError, match="compression must be one of"):
        write_episode(tmp_path / "e.hdf5", episode, compression="blosc")
    episode.attrs["stages"] = [1, 2]
    with pytest.raises(ValueError, match="'stages'"):
        write_episode(tmp_path / "e.hdf5", episode)
    assert list(tmp_path.iterdir()) == []


# -- damaged files ------------------------------------------------------------------------


@pytest.fixture
def good_file(tmp_path, episode):
    path = tmp_path / "episode_0.hdf5"
    write_episode(path, episode, compression="none")
    return path


def _error(path) -> str:
    with pytest.raises(EpisodeFormatError) as info:
        EpisodeFile(path).qpos
    message = str(info.value)
    assert str(path) in message
    return message


@pytest.mark.parametrize("keep", [0.3, 0.999])
def test_truncated_file(good_file, keep):
    data = good_file.read_bytes()
    good_file.write_bytes(data[: int(len(data) * keep)])
    assert "truncated or corrupt" in _error(good_file)


def test_not_hdf5_and_missing_file(tmp_path):
    (tmp_path / "junk.hdf5").write_bytes(b"not an hdf5 file at all")
    assert "cannot open as HDF5" in _error(tmp_path / "junk.hdf5")
    assert "no such episode file" in _error(tmp_path / "absent.hdf5")


@pytest.mark.parametrize("key", ["/observations/qpos", "/observations/qvel", "/action"])
def test_missing_dataset(good_file, key):
    with h5py.File(good_file, "r+") as f:
        del f[key]
    assert f"missing dataset {key!r}" in _error(good_file)


def test_missing_sim_attribute(good_file):
    with h5py.File(good_file, "r+") as f:
        del f.attrs["sim"]
    assert "attrs['sim']" in _error(good_file)


def _replace(path, key, data):
    with h5py.File(path, "r+") as f:
        del f[key]
        f.create_dataset(key, data=data)


def test_wrong_dtype(good_file):
    _replace(good_file, "/observations/qvel", np.zeros((T, 14), dtype=np.int32))
    message = _error(good_file)
    assert "'/observations/qvel'" in message and "int32" in message


def test_wrong_image_dtype(good_file):
    _replace(good_file, "/observations/images/top", np.zeros((T, 12, 16, 3), dtype=np.float32))
    assert "'/observations/images/top' must be a uint8 dataset" in _error(good_file)


def test_wrong_shape(good_file):
    _replace(good_file, "/action", np.zeros((T, 16), dtype=np.float32))
    assert "'/action' must be (T, 14)" in _error(good_file)
    _replace(good_file, "/action", np.zeros((T, 14), dtype=np.float32))
    _replace(good_file, "/observations/images/top", np.zeros((T, 12, 16), dtype=np.uint8))
    assert "'/observations/images/top' must be (T, H, W, 3)" in _error(good_file)


@pytest.mark.parametrize(
    "key,data",
    [
        ("/action", np.zeros((T - 1, 14), dtype=np.float32)),
        ("/observations/env_state", np.zeros((T + 1, 7), dtype=np.float32)),
        ("/observations/images/angle", np.zeros((T - 2, 8, 10, 3), dtype=np.uint8)),
    ],
)
def test_mismatched_lengths(good_file, key, data):
    _replace(good_file, key, data)
    message = _error(good_file)
    assert f"{key!r} has {len(data)} steps" in message and "same length" in message


# -- act-plus-plus compressed layout ------------------------------------------------------


def write_compressed_like_act_plus_plus(path, episode: Episode) -> None:
    """What act-plus-plus does: cv2.imencode on the RGB arrays (quality 50), zero-pad to the
    longest frame, store (T, padded_len) and /compress_len (n_cams, T) (MarkFzp/act-plus-plus utils.py reads it)."""
    with h5py.File(path, "w") as root:
        root.attrs["sim"] = episode.sim
        root.attrs["compress"] = True
        root.create_dataset("/observations/qpos", data=episode.qpos)
        root.create_dataset("/observations/qvel", data=episode.qvel)
        root.create_dataset("/action", data=episode.action)
        lengths = []
        for cam, frames in episode.images.items():
            encoded = [cv2.imencode(".jpg", img, [int(cv2.IMWRITE_JPEG_QUALITY), 50])[1] for img in frames]
            lengths.append([len(e) for e in encoded])
            padded = root.create_dataset(f"/observations/images/{cam}", (T, max(lengths[-1])), dtype="uint8")
            for t, e in enumerate(encoded):
                padded[t, : len(e)] = e.ravel()
        root.create_dataset("compress_len", data=np.array(lengths, dtype=np.float32))


def smooth_episode() -> Episode:
    """Images JPEG keeps close: flat colour fields (a red top half, a blue bottom half)."""
    ep = make_episode(np.random.default_rng(2))
    for frames in ep.images.values():
        h = frames.shape[1]
        frames[:] = 0
        frames[:, : h // 2, :, 0] = 200  # red
        frames[:, h // 2 :, :, 2] = 200  # blue
        frames[3] //= 2
    return ep


def test_reads_act_plus_plus_compressed_layout(tmp_path):
    ep = smooth_episode()
    path = tmp_path / "episode_0.hdf5"
    write_compressed_like_act_plus_plus(path, ep)
    with EpisodeFile(path) as ef:
        assert ef.compressed and ef.length == T and ef.cameras == ("angle", "top")
        frame = ef.image("top", 3)
        assert frame.shape == (12, 16, 3) and frame.dtype == np.uint8
        # Colours come back in the recorded order: the red half is still red.
        assert frame[:6, :, 0].mean() > 80 and frame[:6, :, 2].mean() < 20
        assert np.abs(frame.astype(int) - ep.images["top"][3]).mean() < 12  # JPEG at quality 50 on tiny frames
        back = ef.to_episode()
    assert back.images["angle"].shape == (T, 8, 10, 3)
    assert np.abs(back.images["angle"].astype(int) - ep.images["angle"]).mean() < 12  # JPEG at quality 50 on tiny frames
    np.testing.assert_array_equal(back.qpos, ep.qpos)


def test_compressed_layout_errors(tmp_path):
    path = tmp_path / "episode_0.hdf5"
    write_compressed_like_act_plus_plus(path, smooth_episode())
    _replace(path, "/compress_len", np.zeros((2, T - 1), dtype=np.float32))
    assert f"'/compress_len' must be (n_cams, T) = (2, {T})" in _error(path)
    with h5py.File(path, "r+") as f:
        del f["/compress_len"]
        f["/observations/images/top"][1] = 0  # frame 1 of top: not a JPEG any more
    assert "missing dataset '/compress_len'" in _error(path)
    with h5py.File(path, "r+") as f:
        f.create_dataset("compress_len", data=np.zeros((2, T), dtype=np.float32))
    with EpisodeFile(path) as ef:
        ef.image("top", 0)
        with pytest.raises(EpisodeFormatError, match="frame 1 of '/observations/images/top' is not a decodable JPEG"):
            ef.image("top", 1)
