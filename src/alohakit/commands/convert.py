"""``alohakit convert SRC OUT --to lerobot|act``: ACT HDF5 episodes to a LeRobot v3.0 dataset
and back (LeRobot v3.0 or v2.1 to ACT HDF5), one episode in memory at a time."""

from __future__ import annotations

import argparse
import time

from alohakit.data.hdf5 import COMPRESSIONS, DEFAULT_COMPRESSION


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("src", metavar="SRC", help="a folder of ACT .hdf5 episodes, or a LeRobot dataset folder")
    parser.add_argument("out", metavar="OUT", help="the folder to write (must not exist, or be empty)")
    parser.add_argument("--to", required=True, choices=("lerobot", "act"),
                        help="lerobot: a LeRobot v3.0 dataset (parquet + AV1 mp4); act: episode_<i>.hdf5 files")
    parser.add_argument("--compression", choices=COMPRESSIONS, default=DEFAULT_COMPRESSION,
                        help=f"image filter of the HDF5 files written with --to act (default {DEFAULT_COMPRESSION})")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from alohakit.data.lerobot import convert

    start = time.perf_counter()
    n = convert(args.src, args.out, args.to, progress=not args.no_progress, compression=args.compression)
    elapsed = time.perf_counter() - start
    print(f"{args.out}: {n} episodes written as {args.to} in {elapsed:.1f} s ({n / elapsed:.2f} episodes/s)")
    return 0
