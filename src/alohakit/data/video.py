"""Tiling the cameras of an episode into one frame and writing it as an mp4."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import numpy as np

from alohakit.data.hdf5 import EpisodeFile
from alohakit.robot import FPS


def grid_shape(n: int) -> tuple[int, int]:
    """(rows, cols) of the most square grid holding ``n`` tiles, filled row by row."""
    if n < 1:
        raise ValueError(f"need at least one camera to tile, got {n}")
    cols = math.ceil(math.sqrt(n))
    return math.ceil(n / cols), cols


def tile(frames: Sequence[np.ndarray]) -> np.ndarray:
    """Tile (H, W, 3) uint8 frames row by row into one image, black where the grid has no
    camera. Frames of another size are resized to the first one's; the result is padded
    to even sides (H.264 with 4:2:0 chroma needs them)."""
    import cv2

    h, w = frames[0].shape[:2]
    rows, cols = grid_shape(len(frames))
    out = np.zeros((_even(rows * h), _even(cols * w), 3), dtype=np.uint8)
    for i, frame in enumerate(frames):
        if frame.shape[:2] != (h, w):
            frame = cv2.resize(frame, (w, h), interpolation=cv2.INTER_AREA)
        r, c = divmod(i, cols)
        out[r * h:(r + 1) * h, c * w:(c + 1) * w] = frame
    return out


def _even(n: int) -> int:
    return n + n % 2


def episode_fps(ef: EpisodeFile) -> float:
    """The recording's frame rate: its ``fps`` attribute, else the control rate (50 Hz)."""
    return float(ef.attrs.get("fps", FPS))


def write_episode_video(ef: EpisodeFile, path: str | os.PathLike, fps: float | None = None) -> int:
    """Write all cameras of ``ef``, tiled, to an mp4 at the recording's fps (attribute
    ``fps``, else 50 Hz), one frame read at a time. Returns the number of frames written.

    Raises:
        ValueError: the episode has no cameras.
    """
    import imageio.v2 as imageio

    cameras = ef.cameras
    if not cameras:
        raise ValueError(f"{ef.path} has no images under /observations/images; nothing to put in a video")
    fps = float(fps or episode_fps(ef))
    # macro_block_size=1: keep the exact size (tile() already made it even).
    with imageio.get_writer(os.fspath(path), fps=fps, codec="libx264", quality=8, macro_block_size=1,
                            pixelformat="yuv420p") as writer:
        for t in range(ef.length):
            writer.append_data(tile([ef.image(cam, t) for cam in cameras]))
    return ef.length
