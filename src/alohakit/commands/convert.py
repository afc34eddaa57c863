"""``alohakit convert SRC OUT --to lerobot|act``: ACT HDF5 episodes to a LeRobot v3.0 dataset
and back (LeRobot v3.0 or v2.1 to ACT HDF5), one episode in memory at a time."""

from __future__ import annotations

import argparse
import time

from alohakit.data.hdf5 import COMPRESSIONS, DEFAULT_COMPRESSION


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("src", metavar="SRC", nargs="?",
                        help="a folder of ACT .hdf5 episodes, or a LeRobot dataset folder (or --from-hub)")
    parser.add_argument("out", metavar="OUT", help="the folder to write (must not exist, or be empty)")
    parser.add_argument("--to", required=True, choices=("lerobot", "act"),
                        help="lerobot: a LeRobot v3.0 dataset (parquet + AV1 mp4); act: episode_<i>.hdf5 files")
    parser.add_argument("--compression", choices=COMPRESSIONS, default=DEFAULT_COMPRESSION,
                        help=f"image filter of the HDF5 files written with --to act (default {DEFAULT_COMPRESSION})")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--from-hub", metavar="REPO_ID", help="instead of SRC: a LeRobot dataset on the Hugging "
                        "Face Hub, ORG/NAME[@REVISION], downloaded once into the hub cache (HF_HUB_OFFLINE=1: the "
                        "cache only)")


def run(args: argparse.Namespace) -> int:
    from alohakit.data.lerobot import convert
    from alohakit.hub import snapshot

    if (args.src is None) == (args.from_hub is None):
        raise ValueError("give SRC or --from-hub REPO_ID, not both" if args.src else "give SRC or --from-hub REPO_ID")
    src = args.src if args.from_hub is None else snapshot(args.from_hub, "dataset")
    start = time.perf_counter()
    n = convert(src, args.out, args.to, progress=not args.no_progress, compression=args.compression)
    elapsed = time.perf_counter() - start
    print(f"{args.out}: {n} episodes written as {args.to} in {elapsed:.1f} s ({n / elapsed:.2f} episodes/s)")
    return 0
