"""LeRobot v3.0 datasets: the schema LeRobot's loader reads, a bit-exact round trip of the
numbers, images within the video codec's error, the v2.1 layout, and clear errors."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from alohakit.data.lerobot import format as fmt
from alohakit.data.episode import Episode
from alohakit.data.hdf5 import EpisodeFormatError, read_episode, write_episode
from alohakit.data.lerobot import convert, open_episodes
from alohakit.data.lerobot.reader import LeRobotEpisode

T, H, W = 30, 48, 64


def smooth_episode(seed: int, real: bool = False) -> Episode:
    """Smooth gradients and a moving disc (what a video codec is made for)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W]
    frames = np.empty((T, H, W, 3), np.uint8)
    for t in range(T):
        frames[t, ..., 0] = (xx * 3 + 2 * t) % 256
        frames[t, ..., 1] = yy * 4
        frames[t, ..., 2] = 100 + seed
        disc = (xx - 10 - t) ** 2 + (yy - 24) ** 2 < 64
        frames[t][disc] = (40, 160, 220)

    def f32(*shape):
        return rng.uniform(-1, 1, size=shape).astype(np.float32)

    return Episode(qpos=f32(T, 14), qvel=f32(T, 14), action=f32(T, 14), images={"top": frames},
                   effort=f32(T, 14) if real else None, env_state=None if real else f32(T, 7), sim=not real,
                   attrs={"task": "transfer_cube", "seed": seed, "max_reward": 4, "success": True})


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot")
    act = root / "act"
    act.mkdir()
    for i in range(3):
        write_episode(act / f"episode_{i}.hdf5", smooth_episode(i))
    convert(act, root / "lr", "lerobot", progress=False)
    return act, root / "lr"


def test_v30_schema_is_what_lerobot_reads(folders):
    _, lr = folders
    info = json.loads((lr / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 50
    assert info["total_episodes"] == 3 and info["total_frames"] == 3 * T and info["total_tasks"] == 1
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    for key in ("chunks_size", "data_files_size_in_mb", "video_files_size_in_mb", "robot_type", "splits"):
        assert key in info
    ft = info["features"]
    assert ft["observation.state"]["dtype"] == "float32" and ft["observation.state"]["shape"] == [14]
    assert ft["action"]["shape"] == [14] and len(ft["action"]["names"]) == 14
    assert ft["observation.environment_state"]["shape"] == [7]
    video = ft["observation.images.top"]
    assert video["dtype"] == "video" and video["shape"] == [H, W, 3]
    assert video["names"] == ["height", "width", "channels"] and video["info"]["video.codec"] == "av1"
    for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert key in ft
    # One data file holding every frame, with LeRobot's per-frame columns.
    data = pq.read_table(lr / "data/chunk-000/file-000.parquet")
    assert set(data.column_names) == {k for k, v in ft.items() if v["dtype"] != "video"}
    assert data.schema.field("observation.state").type.value_type.bit_width == 32
    assert data.column("index").to_pylist() == list(range(3 * T))
    assert pq.ParquetFile(lr / "data/chunk-000/file-000.parquet").num_row_groups == 3  # one per episode
    # Per-episode rows with the columns LeRobotDatasetMetadata and the loader index by.
    episodes = pq.read_table(lr / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["episode_index"] for e in episodes] == [0, 1, 2]
    key = "videos/observation.images.top"
    for i, e in enumerate(episodes):
        assert e["length"] == T and e["tasks"] == ["transfer_cube"]
        assert (e["dataset_from_index"], e["dataset_to_index"]) == (i * T, (i + 1) * T)
        assert e["data/chunk_index"] == 0 and e["data/file_index"] == 0
        assert e[f"{key}/chunk_index"] == 0 and e[f"{key}/file_index"] == 0
        assert e[f"{key}/from_timestamp"] == pytest.approx(i * T / 50)
        assert e[f"{key}/to_timestamp"] == pytest.approx((i + 1) * T / 50)
        assert "stats/action/mean" in e and "meta/episodes/chunk_index" in e
    tasks = pq.read_table(lr / "meta/tasks.parquet")
    assert tasks.column("task").to_pylist() == ["transfer_cube"] and tasks.column("task_index").to_pylist() == [0]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]  # pandas reads task as index
    stats = json.loads((lr / "meta/stats.json").read_text())
    for stat in ("min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"):
        assert stat in stats["action"]
    assert np.array(stats["observation.images.top"]["mean"]).shape == (3, 1, 1)
    assert stats["action"]["count"] == [3 * T]
    assert list((lr / "videos/observation.images.top/chunk-000").iterdir())[0].name == "file-000.mp4"


def test_round_trip_numbers_exact_images_within_codec_error(folders, tmp_path):
    act, lr = folders
    back = tmp_path / "back"
    assert convert(lr, back, "act", progress=False) == 3
    for i in range(3):
        a, b = read_episode(act / f"episode_{i}.hdf5"), read_episode(back / f"episode_{i}.hdf5")
        for name in ("qpos", "qvel", "action", "env_state"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert b.effort is None and b.sim and a.attrs == b.attrs
        error = np.abs(a.images["top"].astype(int) - b.images["top"])
        assert error.mean() < 4, error.mean()


def test_reader_interface(folders):
    act, lr = folders
    episodes = open_episodes(lr)
    assert len(episodes) == 3 and all(isinstance(e, LeRobotEpisode) for e in episodes)
    ep = episodes[2]
    assert ep.length == T and ep.cameras == ("top",) and ep.attrs["seed"] == 2
    ref = read_episode(act / "episode_2.hdf5")
    np.testing.assert_array_equal(ep.qpos, ref.qpos)
    # Random access agrees with a sequential decode of the whole episode.
    allframes = ep.images("top")
    for t in (0, 7, T - 1):
        np.testing.assert_array_equal(ep.image("top", t), allframes[t])
    with pytest.raises(IndexError):
        ep.image("top", T)
    assert len(open_episodes(act)) == 3


def test_missing_meta_and_damaged_files_name_the_file(folders, tmp_path):
    _, lr = folders
    copy = tmp_path / "copy"
    shutil.copytree(lr, copy)
    (copy / "meta/tasks.parquet").unlink()
    with pytest.raises(EpisodeFormatError, match="tasks.parquet: missing"):
        open_episodes(copy)
    shutil.copy(lr / "meta/tasks.parquet", copy / "meta/tasks.parquet")
    info = json.loads((copy / "meta/info.json").read_text())
    info["features"]["observation.images.top"]["info"]["video.codec"] = "vp9"
    (copy / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(EpisodeFormatError, match="unknown codec 'vp9'"):
        open_episodes(copy)
    shutil.copy(lr / "meta/info.json", copy / "meta/info.json")
    video = copy / "videos/observation.images.top/chunk-000/file-000.mp4"
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 2])
    with pytest.raises(EpisodeFormatError, match="file-000.mp4"):
        open_episodes(copy)[2].images("top")


def test_mismatched_lengths(folders, tmp_path):
    _, lr = folders
    copy = tmp_path / "copy"
    shutil.copytree(lr, copy)
    path = copy / "meta/episodes/chunk-000/file-000.parquet"
    rows = pq.read_table(path).to_pylist()
    rows[1]["length"] = T + 1
    import pyarrow as pa

    pq.write_table(pa.Table.from_pylist(rows), path)
    with pytest.raises(EpisodeFormatError, match="episode 1 .* has length 31"):
        open_episodes(copy)


def test_reads_v21_layout(folders, tmp_path):
    """v2.1: one parquet and one mp4 per episode, meta/episodes.jsonl (convert_dataset_v21_to_v30.py)."""
    act, lr = folders
    import pyarrow.parquet as pq

    old = tmp_path / "v21"
    info = json.loads((lr / "meta/info.json").read_text())
    info.update(codebase_version="v2.1", data_path="data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
                video_path="videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4")
    fmt.write_json(old / "meta/info.json", info)
    lines = [json.dumps({"episode_index": i, "tasks": ["transfer_cube"], "length": T}) for i in range(3)]
    (old / "meta/episodes.jsonl").write_text("\n".join(lines) + "\n")
    data = pq.read_table(lr / "data/chunk-000/file-000.parquet")
    (old / "data/chunk-000").mkdir(parents=True)
    vdir = old / "videos/chunk-000/observation.images.top"
    vdir.mkdir(parents=True)
    from alohakit.data.lerobot.writer import _VideoFile

    for i in range(3):
        pq.write_table(data.slice(i * T, T), old / f"data/chunk-000/episode_{i:06d}.parquet")
        video = _VideoFile(vdir / f"episode_{i:06d}.mp4", H, W, 50)
        for frame in smooth_episode(i).images["top"]:
            video.add(frame)
        video.close()
    episodes = open_episodes(old)
    ref = read_episode(act / "episode_1.hdf5")
    np.testing.assert_array_equal(episodes[1].action, ref.action)
    assert episodes[1].sim and episodes[1].attrs["task"] == "transfer_cube"
    assert np.abs(episodes[1].images("top").astype(int) - ref.images["top"]).mean() < 4
