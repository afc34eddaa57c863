"""``alohakit video EPISODE.hdf5 -o out.mp4``: all cameras of an episode, tiled, as an mp4."""

from __future__ import annotations

import argparse

from alohakit.data.hdf5 import EpisodeFile
from alohakit.data.video import episode_fps, grid_shape, write_episode_video


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("episode", metavar="EPISODE.hdf5", help="an ACT-format episode (original or compressed)")
    parser.add_argument("-o", "--output", required=True, metavar="OUT.mp4", help="the video to write")
    parser.add_argument("--fps", type=float, default=None,
                        help="frame rate (default: the recording's 'fps' attribute, else 50)")


def run(args: argparse.Namespace) -> int:
    with EpisodeFile(args.episode) as ef:
        n = write_episode_video(ef, args.output, args.fps)
        rows, cols = grid_shape(len(ef.cameras))
        fps = args.fps or episode_fps(ef)
        cams = ", ".join(ef.cameras)
    print(f"{args.output}: {n} frames at {fps:g} fps, cameras {cams} in a {rows}x{cols} grid")
    return 0
