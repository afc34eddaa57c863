"""``alohakit record-sim``: scripted sim demonstrations as ACT-format episodes."""

from __future__ import annotations

import argparse
import os

from alohakit.data.hdf5 import COMPRESSIONS, DEFAULT_COMPRESSION
from alohakit.record_sim import RecordConfig, record
from alohakit.sim.human_operator import OPERATORS, human_episode_len
from alohakit.sim.render import RENDER_MODES
from alohakit.sim.spec import SIM_CAMERAS, FieldError, SimSpec
from alohakit.sim.suite import TASK_NAMES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", required=True, choices=TASK_NAMES, help="the sim task to demonstrate")
    parser.add_argument("--episodes", type=int, required=True, metavar="N",
                        help="episodes the folder should hold (a rerun resumes up to N)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="dataset folder: episode_<i>.hdf5 and manifest.json; resumed if it exists")
    parser.add_argument("--cameras", default="top", metavar="CAM[,CAM...]",
                        help=f"comma-separated cameras to record: {', '.join(SIM_CAMERAS)} (default: top)")
    parser.add_argument("--height", type=int, default=480, help="image height in pixels (default: 480)")
    parser.add_argument("--width", type=int, default=640, help="image width in pixels (default: 640)")
    parser.add_argument("--render", choices=RENDER_MODES, default="fast",
                        help="fast: no shadows, reflections or multisampling (much cheaper on a CPU; the "
                             "README has the timings); stock: as the model files set them (default: fast)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the first attempt; attempt i uses SEED + i (default: 0)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="worker processes; the files do not depend on it (default: all cores, here "
                             f"{os.cpu_count()})")
    parser.add_argument("--keep-failed", action="store_true",
                        help="also keep episodes that do not reach the final stage")
    parser.add_argument("--compression", choices=COMPRESSIONS, default=DEFAULT_COMPRESSION,
                        help="HDF5 filter for the images; every h5py reader decodes it transparently "
                             f"(default: {DEFAULT_COMPRESSION}; see the README for the measurements)")
    parser.add_argument("--episode-len", type=int, default=None,
                        help="steps per episode (default: the task's, from the registry alohakit.sim.suite)")
    parser.add_argument("--max-attempts", type=int, default=None,
                        help="give up after this many attempts in this run (default: 4 per missing "
                             "episode, plus 10)")
    parser.add_argument("--operator", choices=OPERATORS, default="scripted",
                        help="scripted: the paper's scripted policy (default); scripted-push (insertion "
                             "only): the same, the hands then pressed 15 mm further together, so the peg "
                             "stays on the pin to the end (the public plan stops where it meets the pin); "
                             "human: the stochastic operator model (per episode its own path, pace, pauses, "
                             "grasp point and hand-over or insertion mode, tremor; episodes as long as the "
                             "paper's human data: transfer 400, insertion 500 steps unless --episode-len)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def config_from_args(args: argparse.Namespace) -> RecordConfig:
    """The recording the options ask for; ValueError naming the option that is wrong. Runs
    before anything is created, so a bad option leaves no folder behind."""
    try:
        episode_len = args.episode_len
        if episode_len is None and args.operator == "human":
            episode_len = human_episode_len(args.task)
        spec = SimSpec(args.task, cameras=tuple(c.strip() for c in args.cameras.split(",") if c.strip()),
                       height=args.height, width=args.width, render=args.render, episode_len=episode_len)
        if args.workers < 1:
            raise FieldError("workers", f"must be at least 1, got {args.workers}")
        return RecordConfig(spec, episodes=args.episodes, seed=args.seed, keep_failed=args.keep_failed,
                            compression=args.compression, max_attempts=args.max_attempts,
                            operator=args.operator)
    except FieldError as error:  # the fields are the options' names
        raise error.renamed("--" + error.field.replace("_", "-")) from None


def run(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    manifest = record(args.out, config, workers=args.workers, progress=not args.no_progress)
    print(
        f"{args.out}: {manifest['kept']} episodes ({manifest['successes']} successes in "
        f"{manifest['attempts']} attempts, seeds {config.seed}..{config.seed + manifest['attempts'] - 1})"
    )
    return 0
