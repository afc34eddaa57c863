"""Whole-file integrity checks: read every dataset of every episode, images included.

A reader built on ``EpisodeFile`` (or the LeRobot reader, which has the same interface)
only reads what it is asked for, so damage in a frame that training never samples, or in a
file that is only listed, goes unseen until it is read. ``check_episode`` reads all of it,
so that every checksum (HDF5 Fletcher-32) and every decoder (gzip, JPEG, video) runs once;
``check_folder`` does so for every episode of a folder.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from alohakit.data.hdf5 import EpisodeFormatError


@dataclass(frozen=True)
class Problem:
    """One bad episode: where it is and the reader's one-line message."""

    path: Path
    message: str


def read_fully(reader) -> None:
    """Read every array and every frame of one episode reader, discarding them.

    Raises:
        EpisodeFormatError: the first damage found (the message names file and dataset).
    """
    _ = reader.length, reader.attrs, reader.qpos, reader.qvel, reader.action, reader.effort, reader.env_state
    for cam in reader.cameras:
        # One camera at a time keeps memory at one camera's frames of one episode.
        reader.images(cam)


def check_episode(reader) -> Problem | None:
    """None if ``reader`` reads fully, else the Problem."""
    try:
        read_fully(reader)
    except EpisodeFormatError as e:
        return Problem(Path(reader.path), str(e))
    finally:
        close = getattr(reader, "close", None)
        if close is not None:
            close()
    return None


def check_folder(folder: str | os.PathLike, progress: bool = True) -> tuple[int, list[Problem]]:
    """Check every episode of an ACT HDF5 folder or a LeRobot dataset folder.

    Returns:
        (number of episodes checked, the problems found).

    Raises:
        FileNotFoundError: ``folder`` does not exist.
        ValueError: it holds neither episode files nor a LeRobot dataset, or the LeRobot
            metadata itself is damaged (then no episode can be listed).
    """
    from alohakit.data.lerobot import open_episodes

    readers = open_episodes(folder)
    problems = [p for p in _each(readers, progress) if p is not None]
    return len(readers), problems


def _each(readers: list, progress: bool) -> Iterable[Problem | None]:
    from tqdm import tqdm

    for reader in tqdm(readers, desc="checking episodes", unit="episode", disable=not progress):
        yield check_episode(reader)
