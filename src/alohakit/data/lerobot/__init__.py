"""One door to episode folders of either format: ``open_episodes(dir)`` recognises an ACT
HDF5 folder (``*.hdf5`` files) or a LeRobot dataset folder (``meta/info.json``, v3.0 or
v2.1) and returns one reader per episode, each with ``EpisodeFile``'s interface; and
``convert`` turns one format into the other, streaming one episode at a time.

Modules: ``format`` (the v3.0/v2.1 schema: paths, features, info.json), ``reader``
(``LeRobotFolder``, ``LeRobotEpisode``), ``video`` (frame decoding), ``writer``
(``LeRobotWriter``, v3.0).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from alohakit.data.hdf5 import EpisodeFile, write_episode
from alohakit.data.lerobot import format as fmt

__all__ = ["convert", "hdf5_files", "is_lerobot_dir", "open_episodes"]


def is_lerobot_dir(folder: str | os.PathLike) -> bool:
    return (Path(folder) / fmt.INFO_PATH).is_file()


def hdf5_files(folder: str | os.PathLike) -> list[Path]:
    """The ``*.hdf5`` files of a folder in natural order (episode_2 before episode_10)."""
    def natural(p: Path):
        return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name)]

    return sorted(Path(folder).glob("*.hdf5"), key=natural)


def open_episodes(folder: str | os.PathLike) -> list:
    """Per-episode readers of an ACT HDF5 folder or a LeRobot folder, in episode order.

    Raises:
        FileNotFoundError: ``folder`` does not exist.
        ValueError: (EpisodeFormatError for damaged LeRobot metadata) it is neither format,
            or a LeRobot meta file is missing or damaged.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder")
    if is_lerobot_dir(folder):
        from alohakit.data.lerobot.reader import LeRobotFolder

        dataset = LeRobotFolder(folder)
        return [dataset.episode(i) for i in range(len(dataset))]
    files = hdf5_files(folder)
    if not files:
        raise ValueError(
            f"{folder} holds neither .hdf5 episodes nor a LeRobot dataset ({fmt.INFO_PATH}); "
            "record some with `alohakit record-sim --out DIR`"
        )
    return [EpisodeFile(p) for p in files]


def convert(src: str | os.PathLike, out: str | os.PathLike, to: str, progress: bool = True,
            compression: str = "gzip") -> int:
    """Convert the episode folder ``src`` into ``out`` in format ``to`` ("lerobot" or "act").

    Memory holds one episode (the LeRobot writer even only one frame per camera). Returns
    the number of episodes written.

    Raises:
        ValueError: unknown ``to``, ``src`` already in that format, a damaged episode
            (EpisodeFormatError naming it), episodes of different schemas.
        FileExistsError: ``out`` exists and is not empty.
    """
    from tqdm import tqdm

    if to not in ("lerobot", "act"):
        raise ValueError(f"--to must be 'lerobot' or 'act', got {to!r}")
    readers = open_episodes(src)
    if (to == "lerobot") == is_lerobot_dir(src):
        raise ValueError(f"{src} is already {'a LeRobot dataset' if to == 'lerobot' else 'an ACT HDF5 folder'}")
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out} exists and is not empty; choose a new output folder")
    bar = tqdm(readers, desc=f"converting to {to}", unit="episode", disable=not progress)
    if to == "lerobot":
        from alohakit.data.lerobot.writer import LeRobotWriter

        with LeRobotWriter(out) as writer:
            for reader in bar:
                with reader:
                    writer.add(reader)
    else:
        out.mkdir(parents=True, exist_ok=True)
        for i, reader in enumerate(bar):
            with reader:
                write_episode(out / f"episode_{i}.hdf5", reader.to_episode(), compression=compression)
    return len(readers)
