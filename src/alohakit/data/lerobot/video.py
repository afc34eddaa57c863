"""Decoding one episode's rows and video frames out of LeRobot's shared files.

``read_rows`` reads one episode's rows of a data parquet (the file's row groups are one
episode each in v3.0, so the ``episode_index`` filter skips the others by their
statistics). ``EpisodeVideo`` decodes one episode's time range of one camera's mp4: the
frame at step t has timestamp ``from_timestamp + t / fps`` (LeRobot's
``LeRobotDataset._query_videos`` adds the episode's ``from_timestamp`` to the frame's
``timestamp``); seeking goes to the keyframe at or before it and decodes forward, as
``video_utils.decode_video_frames_pyav`` does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from alohakit.data.lerobot import format as fmt
from alohakit.data.hdf5 import EpisodeFormatError


def read_rows(episode) -> dict[str, np.ndarray | None]:
    """The float arrays (qpos, qvel, action, effort, env_state) of one ``LeRobotEpisode``."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    from alohakit.data.lerobot.reader import _io_errors

    path, index, length = episode.path, episode.row["episode_index"], episode.length
    present = [k for k in fmt.ARRAY_FEATURES if k in episode.folder.features]
    if not path.is_file():
        raise EpisodeFormatError(f"{path}: missing data file of episode {index}")
    try:
        table = pq.read_table(path, columns=[*present, "episode_index", "frame_index"],
                              filters=[("episode_index", "==", index)])
        table = table.take(pc.sort_indices(table, [("frame_index", "ascending")]))
        frame_index = table.column("frame_index").to_numpy()
        arrays = {name: None for name in fmt.ARRAY_FEATURES.values()}
        for key in present:
            arrays[fmt.ARRAY_FEATURES[key]] = _matrix(table.column(key), key, episode)
    except EpisodeFormatError:
        raise
    except _io_errors() as e:
        raise EpisodeFormatError(f"{episode.where}: cannot read its rows: {e}") from e
    if len(frame_index) != length or not np.array_equal(frame_index, np.arange(length)):
        raise EpisodeFormatError(
            f"{episode.where}: {len(frame_index)} rows with frame_index 0..{length - 1} expected {length}; "
            "the data file and the episode table disagree"
        )
    return arrays


def _matrix(column, key: str, episode) -> np.ndarray:
    """A list column -> (T, D) float32; float32 values come through bit-exact."""
    values = column.combine_chunks()
    flat = values.flatten().to_numpy(zero_copy_only=False)
    width = int(episode.folder.features[key]["shape"][0])
    if flat.size != len(values) * width or not np.isfinite(flat).all():
        raise EpisodeFormatError(
            f"{episode.where}: column {key!r} is not {len(values)} finite rows of {width} values"
        )
    return flat.astype(np.float32, copy=False).reshape(len(values), width)


class EpisodeVideo:
    """Frames ``from_timestamp + t / fps``, t in [0, length), of one mp4."""

    def __init__(self, path: Path, start: float, fps: int, length: int, key: str) -> None:
        self.path, self.start, self.fps, self.length, self.key = Path(path), start, fps, length, key
        self._container = None

    @property
    def where(self) -> str:
        return f"{self.path} ({self.key}, from {self.start:g} s)"

    def _open(self):
        import av

        if self._container is None:
            if not self.path.is_file():
                raise EpisodeFormatError(f"{self.path}: missing video of {self.key!r}")
            self._container = av.open(str(self.path))
            stream = self._container.streams.video[0]
            if stream.codec_context.name not in ("av1", "libdav1d", "libaom-av1", "h264", "hevc"):
                raise EpisodeFormatError(f"{self.path}: unknown video codec {stream.codec_context.name!r}")
        return self._container

    def frames(self, t0: int, n: int) -> np.ndarray:
        """(n, H, W, 3) uint8 frames from step t0 on."""
        from alohakit.data.lerobot.reader import _io_errors

        try:
            return self._decode(t0, n)
        except EpisodeFormatError:
            raise
        except _io_errors() as e:
            self.close()
            raise EpisodeFormatError(f"{self.where}: cannot decode frame {t0}: {e}") from e

    def _decode(self, t0: int, n: int) -> np.ndarray:
        container = self._open()
        stream = container.streams.video[0]
        first = self.start + t0 / self.fps
        tolerance = 0.5 / self.fps
        container.seek(max(0, int((first - tolerance) / stream.time_base)), stream=stream, backward=True, any_frame=False)
        out = []
        for frame in container.decode(stream):
            if frame.pts is None:
                continue
            ts = float(frame.pts * stream.time_base)
            if ts < first - tolerance:
                continue
            expected = first + len(out) / self.fps
            if abs(ts - expected) > tolerance:
                raise EpisodeFormatError(
                    f"{self.where}: frame at {ts:.4f} s where {expected:.4f} s was expected (step {t0 + len(out)})"
                )
            out.append(frame.to_ndarray(format="rgb24"))
            if len(out) == n:
                return np.stack(out)
        raise EpisodeFormatError(
            f"{self.where}: the video ends after {t0 + len(out)} of the episode's {self.length} frames"
        )

    def close(self) -> None:
        if self._container is not None:
            self._container.close()
            self._container = None
