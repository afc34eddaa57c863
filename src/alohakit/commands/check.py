"""``alohakit check DIR``: read every dataset of every episode (images included) of an ACT
HDF5 folder or a LeRobot dataset, and print one line per damaged episode.

Exit 0 if all are sound, 1 if any is damaged, 2 if DIR holds no dataset at all.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("folder", metavar="DIR", help="a folder of ACT .hdf5 episodes, or a LeRobot dataset folder")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from alohakit.data.integrity import check_folder

    n, problems = check_folder(args.folder, progress=not args.no_progress)
    for problem in problems:
        print(problem.message)
    if problems:
        raise RuntimeError(f"{len(problems)} of {n} episodes in {args.folder} are damaged (listed above)")
    print(f"{args.folder}: all {n} episodes read fully, no damage found")
    return 0
