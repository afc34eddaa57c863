"""A streaming LeRobot v3.0 dataset writer: episodes go in one at a time, memory holds one.

Frames are appended to ``data/chunk-XXX/file-YYY.parquet`` (one row group per episode, as
LeRobot's ``write_table_one_row_group_per_episode``) and to one open mp4 per camera under
``videos/<key>/chunk-XXX/file-YYY.mp4``, each episode a time range of it; a file rolls over
to the next index when it passes the size LeRobot uses (``data_files_size_in_mb``,
``video_files_size_in_mb``). ``close`` writes meta/: info.json, stats.json, tasks.parquet
and the episodes parquet.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from alohakit.data.lerobot import format as fmt
from alohakit.robot import FPS


def _next_index(chunk: int, file: int) -> tuple[int, int]:
    """The next (chunk, file) pair: CHUNKS_SIZE files per chunk folder (utils.update_chunk_file_indices)."""
    return (chunk + 1, 0) if file == fmt.CHUNKS_SIZE - 1 else (chunk, file + 1)


class _VideoFile:
    """One camera's open mp4: frames get consecutive pts in units of 1/fps."""

    def __init__(self, path: Path, height: int, width: int, fps: int) -> None:
        import av

        os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its banner unless told errors only
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.container = av.open(str(path), "w")
        self.stream = self.container.add_stream(fmt.VIDEO_CODEC, rate=fps, options=dict(fmt.VIDEO_OPTIONS))
        self.stream.width, self.stream.height, self.stream.pix_fmt = width, height, fmt.VIDEO_PIX_FMT
        self.frames = 0

    def add(self, image: np.ndarray) -> None:
        import av

        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
        frame.pts = self.frames
        for packet in self.stream.encode(frame):
            self.container.mux(packet)
        self.frames += 1

    def size_mb(self) -> float:
        return self.path.stat().st_size / 1e6 if self.path.exists() else 0.0

    def close(self) -> None:
        for packet in self.stream.encode():
            self.container.mux(packet)
        self.container.close()


class LeRobotWriter:
    """Write episodes (``alohakit.data.episode.Episode``-like readers) as a v3.0 dataset.

    Args:
        root: the dataset folder; must not exist or be empty.
        fps: frame rate of every episode.
        robot_type: info.json's ``robot_type``.
    """

    def __init__(self, root: str | os.PathLike, fps: int = FPS, robot_type: str = "aloha") -> None:
        self.root = Path(root)
        if self.root.exists() and any(self.root.iterdir()):
            raise FileExistsError(f"{self.root} exists and is not empty; choose a new output folder")
        self.fps = int(fps)
        self.robot_type = robot_type
        self.features: dict | None = None
        self.tasks: list[str] = []
        self.episodes: list[dict] = []
        self.stats = fmt.RunningStats()
        self.frames = 0
        self._data = None  # (pq.ParquetWriter, path, chunk, file)
        self._data_index = (0, 0)
        self._videos: dict[str, _VideoFile] = {}
        self._video_index: dict[str, tuple[int, int]] = {}

    # -- one episode ---------------------------------------------------------------------

    def add(self, reader) -> None:
        """Append one episode; ``reader`` has the EpisodeFile interface (qpos, images(cam)...)."""
        features = self._features_of(reader)
        if self.features is None:
            self.features = features
        elif features != self.features:
            raise ValueError(
                f"{reader.path}: its features {sorted(features)} or shapes differ from the first episode's "
                f"{sorted(self.features)}; a LeRobot dataset has one schema"
            )
        index = len(self.episodes)
        length = reader.length
        task = str(reader.attrs.get("task", "unknown"))
        if task not in self.tasks:
            self.tasks.append(task)
        row = {"episode_index": index, "tasks": [task], "length": length,
               "dataset_from_index": self.frames, "dataset_to_index": self.frames + length}
        row.update(self._write_frames(reader, index, self.tasks.index(task)))
        for cam in reader.cameras:
            row.update(self._write_video(reader, cam))
        attrs = {"sim": bool(reader.attrs.get("sim", True)), **reader.attrs}
        row[fmt.ATTRS_COLUMN] = json.dumps(attrs, sort_keys=True, default=_json_scalar)
        row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = 0, 0
        self.episodes.append(row)
        self.frames += length

    def _features_of(self, reader) -> dict:
        features = {}
        for key, name in fmt.ARRAY_FEATURES.items():
            array = getattr(reader, name)
            if array is not None:
                features[key] = fmt.array_feature(array.shape[1], key)
        for cam in reader.cameras:
            h, w, _ = reader.image(cam, 0).shape
            features[fmt.camera_key(cam)] = fmt.video_feature(h, w, self.fps)
        return features

    def _write_frames(self, reader, index: int, task_index: int) -> dict:
        import pyarrow as pa

        length = reader.length
        columns, row_stats = {}, {}
        for key, name in fmt.ARRAY_FEATURES.items():
            array = getattr(reader, name)
            if array is None:
                continue
            array = np.ascontiguousarray(array, dtype=np.float32)
            columns[key] = pa.FixedSizeListArray.from_arrays(pa.array(array.reshape(-1)), array.shape[1])
            self._add_stats(key, fmt.feature_stats(array), row_stats)
        frame_index = np.arange(length, dtype=np.int64)
        columns["timestamp"] = pa.array((frame_index / self.fps).astype(np.float32))
        columns["frame_index"] = pa.array(frame_index)
        columns["episode_index"] = pa.array(np.full(length, index, dtype=np.int64))
        columns["index"] = pa.array(frame_index + self.frames)
        columns["task_index"] = pa.array(np.full(length, task_index, dtype=np.int64))
        for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
            self._add_stats(key, fmt.feature_stats(columns[key].to_numpy().reshape(-1, 1)), row_stats)
        chunk, file = self._data_file(pa.table(columns).schema)
        self._data[0].write_table(pa.table(columns))
        return {"data/chunk_index": chunk, "data/file_index": file, **row_stats}

    def _add_stats(self, key: str, stats: dict, row: dict) -> None:
        self.stats.add(key, stats)
        for name, value in stats.items():
            row[f"stats/{key}/{name}"] = np.asarray(value).tolist()

    def _data_file(self, schema) -> tuple[int, int]:
        import pyarrow.parquet as pq

        if self._data is not None and self._data[1].stat().st_size / 1e6 >= fmt.DATA_FILES_SIZE_MB:
            self._data[0].close()
            self._data_index = _next_index(*self._data_index)
            self._data = None
        if self._data is None:
            chunk, file = self._data_index
            path = self.root / fmt.DATA_PATH.format(chunk_index=chunk, file_index=file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._data = (pq.ParquetWriter(path, schema), path)
        return self._data_index

    def _write_video(self, reader, cam: str) -> dict:
        key = fmt.camera_key(cam)
        video = self._videos.get(key)
        if video is not None and video.size_mb() >= fmt.VIDEO_FILES_SIZE_MB:
            video.close()
            self._video_index[key] = _next_index(*self._video_index[key])
            video = None
        chunk, file = self._video_index.setdefault(key, (0, 0))
        if video is None:
            h, w, _ = self.features[key]["shape"]
            path = self.root / fmt.VIDEO_PATH.format(video_key=key, chunk_index=chunk, file_index=file)
            video = self._videos[key] = _VideoFile(path, h, w, self.fps)
        start = video.frames
        stride = max(1, reader.length // 20)  # stats on a sample of frames, as LeRobot samples images
        sampled = []
        for t in range(reader.length):  # frame by frame: one frame in memory per camera
            image = reader.image(cam, t)
            video.add(image)
            if t % stride == 0:
                sampled.append(image[::4, ::4])
        row: dict = {}
        self._add_stats(key, fmt.feature_stats(np.stack(sampled), image=True), row)
        row.update({f"videos/{key}/chunk_index": chunk, f"videos/{key}/file_index": file,
                    f"videos/{key}/from_timestamp": start / self.fps,
                    f"videos/{key}/to_timestamp": video.frames / self.fps})
        return row

    # -- the end -------------------------------------------------------------------------

    def close(self) -> None:
        """Finish the open files and write meta/."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        if self._data is not None:
            self._data[0].close()
        for video in self._videos.values():
            video.close()
        if not self.episodes:
            raise ValueError(f"no episode was written to {self.root}")
        totals = {"total_episodes": len(self.episodes), "total_frames": self.frames, "total_tasks": len(self.tasks)}
        fmt.write_json(self.root / fmt.INFO_PATH, fmt.make_info(
            {**self.features, **fmt.DEFAULT_FEATURES}, self.fps, self.robot_type, totals))
        fmt.write_json(self.root / fmt.STATS_PATH, self.stats.result())
        pq.write_table(fmt.tasks_table(self.tasks), self.root / fmt.TASKS_PATH)
        path = self.root / fmt.EPISODES_PATH.format(chunk_index=0, file_index=0)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(self.episodes), path)

    def __enter__(self) -> LeRobotWriter:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is None:
            self.close()
        else:  # leave no half-written container open; the folder stays for inspection
            for video in self._videos.values():
                try:
                    video.container.close()
                except Exception:  # noqa: BLE001 - best effort on the error path
                    pass
            if self._data is not None:
                self._data[0].close()


def _json_scalar(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"attribute value {value!r} is not a JSON scalar")
