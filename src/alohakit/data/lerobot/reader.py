"""Read a LeRobot dataset folder (v3.0, or v2.1) episode by episode, without converting it.

``LeRobotFolder`` loads meta/ once; each ``LeRobotEpisode`` has the small interface of
``alohakit.data.hdf5.EpisodeFile`` (length, cameras, attrs, qpos, qvel, action, effort,
env_state, image(cam, t), images(cam), to_episode(), close()), reads its rows of the data
parquet on first use and decodes video frames on demand: ``image`` seeks to the keyframe at
or before the frame and decodes forward, as LeRobot's ``decode_video_frames_pyav`` does.

Every failure of pyarrow, PyAV or a missing file becomes ``EpisodeFormatError`` naming the
file (and the episode or feature).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from alohakit.data.lerobot import format as fmt
from alohakit.data.episode import Episode
from alohakit.data.hdf5 import EpisodeFormatError
from alohakit.robot import STATE_DIM


def _io_errors() -> tuple[type[BaseException], ...]:
    import av
    import pyarrow as pa

    return (OSError, ValueError, KeyError, IndexError, TypeError, pa.ArrowException, av.error.FFmpegError)


def _load_json(path: Path):
    if not path.is_file():
        raise EpisodeFormatError(f"{path}: missing (not a LeRobot dataset, or an incomplete copy)")
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise EpisodeFormatError(f"{path}: not readable JSON: {e}") from e


class LeRobotFolder:
    """The metadata of one LeRobot dataset folder.

    Raises:
        EpisodeFormatError: a meta file is missing or damaged, the version is not v3.0 or
            v2.1, a video feature uses an unknown codec, or the episode table is inconsistent.
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        info_path = self.root / fmt.INFO_PATH
        self.info = _load_json(info_path)
        self.version = self.info.get("codebase_version")
        if self.version not in (fmt.CODEBASE_VERSION, fmt.LEGACY_VERSION):
            raise EpisodeFormatError(
                f"{info_path}: codebase_version {self.version!r} is not {fmt.CODEBASE_VERSION} or {fmt.LEGACY_VERSION}"
            )
        try:
            self.fps = int(self.info["fps"])
            self.features: dict = self.info["features"]
        except (KeyError, TypeError, ValueError) as e:
            raise EpisodeFormatError(f"{info_path}: no valid 'fps' or 'features': {e}") from e
        for key in (fmt.STATE, fmt.ACTION):
            if key not in self.features:
                raise EpisodeFormatError(f"{info_path}: no {key!r} feature; ALOHA episodes need it")
        self.cameras = tuple(k[len(fmt.IMAGE_PREFIX):] for k, ft in self.features.items()
                             if k.startswith(fmt.IMAGE_PREFIX) and ft.get("dtype") == "video")
        for cam in self.cameras:
            codec = self.features[fmt.camera_key(cam)].get("info", {}).get("video.codec")
            if codec is not None and codec not in fmt.KNOWN_CODECS:
                raise EpisodeFormatError(f"{info_path}: feature {fmt.camera_key(cam)!r} uses unknown codec {codec!r}")
        self.episodes = self._load_v30() if self.version == fmt.CODEBASE_VERSION else self._load_v21()

    def _load_v30(self) -> list[dict]:
        import pyarrow.parquet as pq

        files = sorted((self.root / fmt.EPISODES_DIR).glob("*/*.parquet"))
        if not files:
            raise EpisodeFormatError(f"{self.root / fmt.EPISODES_DIR}: missing (no episode parquet files)")
        tasks = self._tasks_v30()
        rows = []
        for path in files:
            try:
                table = pq.read_table(path, columns=None)
                names = [n for n in table.column_names if not n.startswith("stats/")]
                rows += table.select(names).to_pylist()
            except _io_errors() as e:
                raise EpisodeFormatError(f"{path}: cannot read the episode table: {e}") from e
        rows.sort(key=lambda r: r.get("episode_index", -1))
        for i, row in enumerate(rows):
            self._check_row(row, i, files[0].parent.parent)
            row["_task"] = (row.get("tasks") or [tasks.get(0, "unknown")])[0]
        return rows

    def _tasks_v30(self) -> dict[int, str]:
        import pyarrow.parquet as pq

        path = self.root / fmt.TASKS_PATH
        if not path.is_file():
            raise EpisodeFormatError(f"{path}: missing (not a LeRobot v3.0 dataset, or an incomplete copy)")
        try:
            table = pq.read_table(path).to_pydict()
            return dict(zip(table["task_index"], table["task"]))
        except _io_errors() as e:
            raise EpisodeFormatError(f"{path}: cannot read the task table: {e}") from e

    def _check_row(self, row: dict, i: int, where: Path) -> None:
        needed = ["episode_index", "length", "data/chunk_index", "data/file_index",
                  "dataset_from_index", "dataset_to_index"]
        needed += [f"videos/{fmt.camera_key(c)}/{f}" for c in self.cameras
                   for f in ("chunk_index", "file_index", "from_timestamp", "to_timestamp")]
        missing = [k for k in needed if row.get(k) is None]
        if missing:
            raise EpisodeFormatError(f"{where}: episode row {i} lacks {missing}")
        if row["episode_index"] != i or row["dataset_to_index"] - row["dataset_from_index"] != row["length"]:
            raise EpisodeFormatError(
                f"{where}: episode {row['episode_index']} (row {i}) has length {row['length']} but index range "
                f"{row['dataset_from_index']}..{row['dataset_to_index']}; the episode table is inconsistent"
            )

    def _load_v21(self) -> list[dict]:
        path = self.root / fmt.LEGACY_EPISODES_PATH
        if not path.is_file():
            raise EpisodeFormatError(f"{path}: missing (not a LeRobot v2.1 dataset, or an incomplete copy)")
        try:
            rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        except (OSError, ValueError) as e:
            raise EpisodeFormatError(f"{path}: not readable JSON lines: {e}") from e
        rows.sort(key=lambda r: r.get("episode_index", -1))
        for row in rows:
            if "episode_index" not in row or "length" not in row:
                raise EpisodeFormatError(f"{path}: a line lacks 'episode_index' or 'length': {row}")
            row["_task"] = (row.get("tasks") or ["unknown"])[0]
        return rows

    # -- where an episode's frames are ----------------------------------------------------

    def data_path(self, row: dict) -> Path:
        if self.version == fmt.CODEBASE_VERSION:
            rel = self.info.get("data_path", fmt.DATA_PATH).format(
                chunk_index=row["data/chunk_index"], file_index=row["data/file_index"])
        else:
            rel = self.info["data_path"].format(episode_chunk=self._chunk(row), episode_index=row["episode_index"])
        return self.root / rel

    def video(self, row: dict, cam: str) -> tuple[Path, float]:
        """(mp4 path, timestamp of the episode's first frame in it)."""
        key = fmt.camera_key(cam)
        if self.version == fmt.CODEBASE_VERSION:
            rel = self.info.get("video_path", fmt.VIDEO_PATH).format(
                video_key=key, chunk_index=row[f"videos/{key}/chunk_index"], file_index=row[f"videos/{key}/file_index"])
            return self.root / rel, float(row[f"videos/{key}/from_timestamp"])
        rel = self.info["video_path"].format(episode_chunk=self._chunk(row), video_key=key,
                                             episode_index=row["episode_index"])
        return self.root / rel, 0.0

    def _chunk(self, row: dict) -> int:
        return row["episode_index"] // int(self.info.get("chunks_size", fmt.CHUNKS_SIZE))

    def episode(self, i: int) -> LeRobotEpisode:
        return LeRobotEpisode(self, i)

    def __len__(self) -> int:
        return len(self.episodes)


class LeRobotEpisode:
    """One episode of a LeRobot folder with ``EpisodeFile``'s interface (see the module doc)."""

    def __init__(self, folder: LeRobotFolder, index: int) -> None:
        self.folder = folder
        self.index = index
        self.row = folder.episodes[index]
        self.path = folder.data_path(self.row)
        self._arrays: dict[str, np.ndarray | None] | None = None
        self._decoders: dict[str, Any] = {}
        self._pid = os.getpid()

    def __repr__(self) -> str:
        return f"LeRobotEpisode({str(self.folder.root)!r}, {self.index})"

    def __getstate__(self) -> dict:  # decoders never cross a process boundary
        return {**self.__dict__, "_decoders": {}}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)

    @property
    def where(self) -> str:
        return f"{self.path} (episode {self.row['episode_index']})"

    @property
    def name(self) -> str:
        """The episode's key in a run's config.json (``episode_<episode_index>``)."""
        return f"episode_{self.row['episode_index']}"

    @property
    def length(self) -> int:
        return int(self.row["length"])

    @property
    def cameras(self) -> tuple[str, ...]:
        return self.folder.cameras

    @property
    def attrs(self) -> dict[str, Any]:
        raw = self.row.get(fmt.ATTRS_COLUMN)
        if raw:
            return json.loads(raw)
        return {"sim": fmt.EFFORT not in self.folder.features, "task": self.row["_task"], "fps": self.folder.fps}

    @property
    def sim(self) -> bool:
        return bool(self.attrs.get("sim", True))

    @property
    def qpos(self) -> np.ndarray:
        return self._load()["qpos"]

    @property
    def qvel(self) -> np.ndarray:
        """Joint velocities; zeros when the dataset has no observation.velocity (LeRobot's
        ALOHA datasets keep only state, action, effort and images)."""
        qvel = self._load()["qvel"]
        return np.zeros((self.length, STATE_DIM), np.float32) if qvel is None else qvel

    @property
    def action(self) -> np.ndarray:
        return self._load()["action"]

    @property
    def effort(self) -> np.ndarray | None:
        return self._load()["effort"]

    @property
    def env_state(self) -> np.ndarray | None:
        return self._load()["env_state"]

    def _load(self) -> dict[str, np.ndarray | None]:
        if self._arrays is None:
            from alohakit.data.lerobot.video import read_rows

            self._arrays = read_rows(self)
        return self._arrays

    def image(self, cam: str, t: int) -> np.ndarray:
        """Frame ``t`` of ``cam``, (H, W, 3) uint8 RGB, decoded from the video."""
        if cam not in self.cameras:
            raise ValueError(f"{self.where}: no camera {cam!r}; the dataset has {self.cameras}")
        if not -self.length <= t < self.length:
            raise IndexError(f"{self.where}: step {t} out of range for an episode of {self.length} steps")
        return self._decoder(cam).frames(int(t) % self.length, 1)[0]

    def image_block(self, cam: str, t0: int, n: int) -> np.ndarray:
        """Frames t0..t0+n-1 of ``cam``, (n, H, W, 3) uint8, decoded forward from one seek."""
        if cam not in self.cameras:
            raise ValueError(f"{self.where}: no camera {cam!r}; the dataset has {self.cameras}")
        if not (0 <= t0 and n >= 0 and t0 + n <= self.length):
            raise IndexError(f"{self.where}: steps {t0}..{t0 + n - 1} out of range for {self.length} steps")
        return self._decoder(cam).frames(int(t0), int(n))

    def images(self, cam: str) -> np.ndarray:
        """All frames of ``cam``, (T, H, W, 3) uint8, decoded in one pass."""
        if cam not in self.cameras:
            raise ValueError(f"{self.where}: no camera {cam!r}; the dataset has {self.cameras}")
        return self._decoder(cam).frames(0, self.length)

    def _decoder(self, cam: str):
        from alohakit.data.lerobot.video import EpisodeVideo

        if self._pid != os.getpid():
            self._decoders, self._pid = {}, os.getpid()
        if cam not in self._decoders:
            path, start = self.folder.video(self.row, cam)
            self._decoders[cam] = EpisodeVideo(path, start, self.folder.fps, self.length, fmt.camera_key(cam))
        return self._decoders[cam]

    def to_episode(self, cameras: tuple[str, ...] | list[str] | None = None) -> Episode:
        cams = self.cameras if cameras is None else tuple(cameras)
        attrs = {k: v for k, v in self.attrs.items() if k not in ("sim", "compress")}
        return Episode(qpos=self.qpos, qvel=self.qvel, action=self.action,
                       images={cam: self.images(cam) for cam in cams}, effort=self.effort,
                       env_state=self.env_state, sim=self.sim, attrs=attrs)

    def close(self) -> None:
        for decoder in self._decoders.values():
            decoder.close()
        self._decoders = {}

    def __enter__(self) -> LeRobotEpisode:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
