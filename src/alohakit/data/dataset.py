"""The training dataset: (episode, t) samples of a folder of episodes, ACT HDF5 files or a
LeRobot dataset folder, read through the per-episode readers of
``alohakit.data.lerobot.open_episodes`` (``EpisodeFile``'s interface) without converting.

A sample is the observation at step t (qpos, the configured cameras, env_state) and the
action chunk a_t..a_{t+k-1}, padded to k past the episode end with ``is_pad`` set
(paper Sec. IV: the policy predicts k future actions). Samples are drawn uniformly over
all timesteps of all episodes, so a long episode is drawn more often than a short one.

Images are resized to the config's image size once, when decoded. When all frames fit in
the memory budget they are decoded up front and held as uint8 (the original ACT re-reads
every frame from HDF5 at every step, which starves the model); otherwise each sample reads
its frames from the files (a LeRobot video: seek to the keyframe and decode forward), in
DataLoader worker processes.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from alohakit.data.frames import decode_frame
from alohakit.data.hdf5 import EpisodeFile
from alohakit.data.lerobot import open_episodes
from alohakit.data.stats import Stats, compute_stats, stats_arrays

logger = logging.getLogger(__name__)

#: Above this many frames the in-memory decode runs in worker processes.
PARALLEL_DECODE_FRAMES = 2000

_EPISODE_NUMBER = re.compile(r"(\d+)")


def list_episodes(data_dir: str | os.PathLike) -> list[Path]:
    """The ``*.hdf5`` files of a folder, in natural order (episode_2 before episode_10).

    Raises:
        ValueError: the folder does not exist or holds no .hdf5 file.
    """
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise ValueError(f"data folder {data_dir} does not exist; record episodes into it first")
    paths = sorted(
        data_dir.glob("*.hdf5"),
        key=lambda p: [int(s) if s.isdigit() else s for s in _EPISODE_NUMBER.split(p.name)],
    )
    if not paths:
        raise ValueError(
            f"no .hdf5 episodes in {data_dir}; record some with `alohakit record-sim --out {data_dir}`"
        )
    return paths


def open_readers(data_dir: str | os.PathLike) -> list:
    """One reader per episode of an ACT HDF5 folder or a LeRobot dataset folder, in order.

    Raises:
        ValueError: the folder does not exist or holds neither format (EpisodeFormatError
            for damaged LeRobot metadata).
    """
    if not Path(data_dir).is_dir():
        raise ValueError(f"data folder {data_dir} does not exist; record episodes into it first")
    return open_episodes(data_dir)


def as_reader(episode: Any) -> Any:
    """An episode reader: a path becomes an ``EpisodeFile``; a reader passes through."""
    return EpisodeFile(episode) if isinstance(episode, (str, os.PathLike)) else episode


def where(reader: Any) -> str:
    """The reader's place for messages: the file, and for LeRobot the episode in it (its
    ``.path`` is the data file that several episodes share)."""
    return str(getattr(reader, "where", reader.path))


@dataclass(frozen=True)
class EpisodeInfo:
    """What the trainer needs to know about one episode before reading its data."""

    reader: Any  # EpisodeFile or LeRobotEpisode
    name: str  # the episode's key in config.json: the file name or LeRobot's episode_<index>
    length: int
    cameras: tuple[str, ...]
    env_state_dim: int  # 0 when the file has no env_state
    seed: int | None  # attrs['seed'] of sim recordings, else None

    @property
    def path(self) -> Path:
        return Path(self.reader.path)

    @property
    def where(self) -> str:
        return where(self.reader)


def scan_episodes(episodes: Sequence[Any]) -> list[EpisodeInfo]:
    """Length, cameras, env_state size and seed of each episode (paths or readers; no image
    is read)."""
    infos = []
    for episode in episodes:
        reader = as_reader(episode)
        with reader as ep:
            env_state = ep.env_state
            seed = ep.attrs.get("seed")
            length, cameras, name = ep.length, ep.cameras, ep.name
        infos.append(
            EpisodeInfo(
                reader=reader,
                name=str(name),
                length=int(length),
                cameras=tuple(cameras),
                env_state_dim=0 if env_state is None else int(env_state.shape[1]),
                seed=None if seed is None else int(seed),
            )
        )
    return infos


def check_episodes(infos: Sequence[EpisodeInfo], cameras: Sequence[str], env_state_dim: int) -> None:
    """Check that every episode has the cameras and env_state the config asks for.

    Raises:
        ValueError: naming the first file that lacks a camera or has the wrong env_state.
    """
    for info in infos:
        _check_cameras(info.where, info.cameras, cameras)
        if env_state_dim and info.env_state_dim != env_state_dim:
            raise ValueError(
                f"{info.where}: env_state has size {info.env_state_dim} (0 = absent) but the config "
                f"needs {env_state_dim}; the state preset needs sim episodes with env_state"
            )


def _check_cameras(path: Path | str, have: Sequence[str], want: Sequence[str]) -> None:
    missing = [c for c in want if c not in have]
    if missing:
        raise ValueError(
            f"{path}: has no camera {missing} (it has {list(have)}); choose cameras it has "
            f"with --set cameras=... or record them"
        )


def compute_dataset_stats(episodes: Sequence[Any], use_env_state: bool) -> Stats:
    """Normalization stats (mean/std per dimension over all frames) of the episodes (paths
    or readers)."""
    keys = ("qpos", "action", "env_state") if use_env_state else ("qpos", "action")
    arrays: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    for episode in episodes:
        with as_reader(episode) as ep:
            for key in keys:
                arrays[key].append(getattr(ep, key))
    return compute_stats(arrays)


def available_memory_bytes() -> int:
    """Available RAM (Linux MemAvailable; elsewhere the physical RAM)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def image_bytes(n_frames: int, n_cameras: int, image_size: tuple[int, int]) -> int:
    """Bytes that `n_frames` decoded uint8 frames of `n_cameras` cameras take."""
    return n_frames * n_cameras * image_size[0] * image_size[1] * 3


class ChunkDataset(Dataset):
    """Samples of a set of episodes, indexed by a flat timestep index over all of them.

    ``dataset[i]`` gives one sample, ``dataset.__getitems__(indices)`` a whole batch at once
    (what the DataLoader calls with a batch sampler; see `collate_batch`):

    * ``"qpos"`` (B, 14) float32, normalized;
    * ``"images"`` (B, N, 3, H, W) uint8, only with cameras;
    * ``"env_state"`` (B, S) float32, normalized, only with ``use_env_state``;
    * ``"action"`` (B, k, 14) float32, normalized, zero where padded;
    * ``"is_pad"`` (B, k) bool, True past the episode end.

    Args:
        paths: Episodes: files or readers (``open_readers``).
        cameras: Camera names to return, in this order.
        image_size: (H, W) the images are resized to.
        chunk_size: k.
        stats: Normalization stats (`alohakit.data.stats`).
        use_env_state: Return env_state (the files must have it).
        in_memory: Decode all frames now and keep them; False reads frames per sample.
        decode_workers: Processes decoding the episodes in parallel when in memory; None:
            up to 8 for more than `PARALLEL_DECODE_FRAMES` frames, else 0 (this process).
        action_offset: Sample t pairs obs[t] with action[t + action_offset ...]; an episode
            then gives length - action_offset samples (docs/ARCHITECTURE.md, "Episodes on
            disk": 1 for data recorded the original ALOHA way).
    """

    def __init__(
        self,
        paths: Sequence[Any],
        *,
        cameras: Sequence[str],
        image_size: tuple[int, int],
        chunk_size: int,
        stats: Stats,
        use_env_state: bool,
        in_memory: bool,
        decode_workers: int | None = None,
        action_offset: int = 0,
    ) -> None:
        self.cameras = tuple(cameras)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.chunk_size = int(chunk_size)
        self.use_env_state = use_env_state
        self.in_memory = in_memory
        self.action_offset = int(action_offset)
        keys = ("qpos", "action", "env_state") if use_env_state else ("qpos", "action")
        norm = stats_arrays(stats, keys)

        # The readers reopen themselves in a DataLoader worker, so these can be shared.
        self._files = [as_reader(p) for p in paths]
        lengths = []
        low_dim: dict[str, list[np.ndarray]] = {k: [] for k in keys}
        for ep in self._files:
            path = where(ep)
            _check_cameras(path, ep.cameras, self.cameras)
            for key in keys:
                arr = getattr(ep, key)
                if arr is None:
                    raise ValueError(f"{path}: has no {key}; the state preset needs sim episodes with env_state")
                mean, std = norm[key]
                if arr.shape[1] != len(mean):
                    raise ValueError(
                        f"{path}: {key} has {arr.shape[1]} dimensions but the normalization stats "
                        f"have {len(mean)}; the run was trained on other data"
                    )
                # obs rows 0..T-1-offset, action rows offset..T-1: row t of both is sample t
                rows = arr[self.action_offset:] if key == "action" else arr[:len(arr) - self.action_offset]
                low_dim[key].append(((rows - mean) / std).astype(np.float32))
            if ep.length <= self.action_offset:
                raise ValueError(f"{path}: {ep.length} steps, not more than action_offset {self.action_offset}")
            lengths.append(int(ep.length) - self.action_offset)
            ep.close()
        self.lengths = np.asarray(lengths, dtype=np.int64)
        self.starts = np.concatenate([[0], np.cumsum(self.lengths)[:-1]]).astype(np.int64)
        ends = self.starts + self.lengths
        # Flat index -> exclusive end of its episode, so a chunk is idx..min(idx+k, end).
        self._end = np.repeat(ends, self.lengths)  # (N,)
        self._low_dim = {k: np.concatenate(v) for k, v in low_dim.items()}  # key -> (N, D)
        self._images: np.ndarray | None = None
        if in_memory and self.cameras:
            self._images = self._decode_all(decode_workers)  # (N, n_cam, 3, H, W)

    def __len__(self) -> int:
        return int(self.lengths.sum())

    def locate(self, index: int) -> tuple[int, int]:
        """Flat index -> (episode number, t)."""
        episode = int(np.searchsorted(self.starts, index, side="right") - 1)
        return episode, int(index - self.starts[episode])

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return {k: v[0] for k, v in self.__getitems__([index]).items()}

    def __getitems__(self, indices: Sequence[int]) -> dict[str, torch.Tensor]:
        idx = np.asarray(indices, dtype=np.int64)  # (B,)
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            raise IndexError(f"sample index out of range [0, {len(self)}): {indices}")
        steps = idx[:, None] + np.arange(self.chunk_size)[None, :]  # (B, k)
        end = self._end[idx][:, None]  # (B, 1)
        is_pad = steps >= end  # (B, k)
        action = self._low_dim["action"][np.minimum(steps, end - 1)]  # (B, k, 14)
        action[is_pad] = 0.0
        batch = {
            "qpos": torch.from_numpy(self._low_dim["qpos"][idx]),
            "action": torch.from_numpy(action),
            "is_pad": torch.from_numpy(is_pad),
        }
        if self.use_env_state:
            batch["env_state"] = torch.from_numpy(self._low_dim["env_state"][idx])
        if self.cameras:
            images = self._images[idx] if self._images is not None else self._read_images(idx)
            batch["images"] = torch.from_numpy(images)  # (B, n_cam, 3, H, W) uint8
        return batch

    def _read_images(self, idx: np.ndarray) -> np.ndarray:
        height, width = self.image_size
        out = np.empty((len(idx), len(self.cameras), 3, height, width), dtype=np.uint8)
        for b, index in enumerate(idx):
            episode, t = self.locate(int(index))
            ep = self._files[episode]
            for c, cam in enumerate(self.cameras):
                out[b, c] = decode_frame(ep.image(cam, t), self.image_size)
        return out

    def _decode_all(self, workers: int | None) -> np.ndarray:
        height, width = self.image_size
        n_bytes = image_bytes(len(self), len(self.cameras), self.image_size)
        if workers is None:
            workers = min(8, os.cpu_count() or 1, len(self._files)) if len(self) > PARALLEL_DECODE_FRAMES else 0
        logger.info("decoding %d frames x %d cameras into memory (%.2f GB, %d worker processes)",
                    len(self), len(self.cameras), n_bytes / 1e9, workers)
        out = np.empty((len(self), len(self.cameras), 3, height, width), dtype=np.uint8)
        # HDF5 decompression holds h5py's global lock, so threads would not help: one
        # episode per worker process, returned through shared memory.
        episodes = _EpisodeFrames(self._files, self.cameras, self.image_size)
        loader = DataLoader(episodes, batch_size=None, num_workers=workers)
        for episode, frames in enumerate(loader):
            start = self.starts[episode]
            out[start:start + self.lengths[episode]] = frames[:self.lengths[episode]].numpy()
        return out


class _EpisodeFrames(Dataset):
    """All frames of one episode per item, decoded and resized: (T, n_cam, 3, H, W) uint8."""

    def __init__(self, files: Sequence[Any], cameras: tuple[str, ...], image_size: tuple[int, int]):
        self.files, self.cameras, self.image_size = files, cameras, image_size

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, episode: int) -> torch.Tensor:
        ep = self.files[episode]
        height, width = self.image_size
        out = np.empty((ep.length, len(self.cameras), 3, height, width), dtype=np.uint8)
        with ep:
            for c, cam in enumerate(self.cameras):
                for t0 in range(0, ep.length, DECODE_BLOCK):
                    for t, frame in enumerate(_frames(ep, cam, t0, min(DECODE_BLOCK, ep.length - t0)), t0):
                        out[t, c] = decode_frame(frame, self.image_size)
        return torch.from_numpy(out)


#: Frames decoded in one pass when a whole episode goes into memory: a video decodes
#: forward from one seek instead of seeking back to a keyframe for every frame.
DECODE_BLOCK = 64


def _frames(ep: Any, cam: str, t0: int, n: int):
    block = getattr(ep, "image_block", None)  # LeRobotEpisode: one seek, n frames
    return block(cam, t0, n) if block is not None else (ep.image(cam, t) for t in range(t0, t0 + n))


def collate_batch(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """DataLoader collate_fn for `ChunkDataset`: its ``__getitems__`` already batches."""
    return batch
