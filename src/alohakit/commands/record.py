"""``alohakit record``: human demonstrations on the real robot (or, with ``--sim``, in
the sim driven by the leader arms), as ACT-format episodes.

    alohakit record --rig FILE --task NAME --episodes N --steps T --out DIR
    alohakit record --rig FILE --sim transfer_cube --episodes N --steps T --out DIR

Per step: follower qpos, qvel and effort, the leader action and the newest frame of every
camera. After each episode: the loop-rate diagnosis, then keep (Enter / k, or open and
close both leader grippers), redo (r, or the left leader gripper closed for a second) or
keep-and-stop (q, or the right one). An episode whose mean rate fell below --min-rate
(default: the rig's min_rate_hz, 42 Hz) is offered for a redo. Files are numbered after
the highest episode already in DIR and never overwritten; Ctrl-C (or SIGTERM) holds the
robot and loses at most the episode in progress.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from alohakit.commands._rig_session import (
    add_bus_arguments, add_sim_arguments, bus_options, ctrl_c_as_interrupt, keys_if_terminal, run_sim_session,
    sim_spec,
)
from alohakit.data.hdf5 import COMPRESSIONS, DEFAULT_COMPRESSION
from alohakit.hardware.arm import open_arms
from alohakit.hardware.cameras import rig_cameras
from alohakit.hardware.rig import load_rig
from alohakit.hardware.safety import GuardedArm, terminate_as_interrupt
from alohakit.hardware.session.episodes import RecordSettings
from alohakit.hardware.session.recording import record_session


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rig", default=None, help="rig file (default: the shipped original ALOHA build)")
    parser.add_argument("--task", default=None,
                        help="task name stored in each episode (default: the --sim task, else required)")
    parser.add_argument("--episodes", type=int, required=True, help="episodes to keep")
    parser.add_argument("--steps", type=int, required=True,
                        help="steps per episode at robot.FPS, 50 Hz (real ALOHA episodes are 400-1000)")
    parser.add_argument("--out", required=True, help="folder of episode_<i>.hdf5 files")
    parser.add_argument("--min-rate", type=float, default=None,
                        help="offer a redo below this mean loop rate in Hz (default: the rig's, 42)")
    parser.add_argument("--cameras", nargs="+", default=None,
                        help="real cameras to record (default: all in the rig's [cameras])")
    parser.add_argument("--compression", choices=COMPRESSIONS, default=DEFAULT_COMPRESSION,
                        help=f"image filter in the HDF5 files (default {DEFAULT_COMPRESSION})")
    parser.add_argument("--seed", type=int, default=0, help="with --sim: seed of the first episode")
    add_bus_arguments(parser)
    add_sim_arguments(parser)


def run(args: argparse.Namespace) -> int:
    task = args.task or args.sim
    if task is None:
        raise ValueError("alohakit record needs --task NAME (or --sim TASK)")
    if args.episodes < 1 or args.steps < 1:
        raise ValueError(f"--episodes and --steps must be >= 1, got {args.episodes} and {args.steps}")
    if args.min_rate is not None and args.min_rate <= 0:
        raise ValueError(f"--min-rate must be > 0 Hz, got {args.min_rate:g}")
    bus_options(args)
    if args.sim:
        sim_spec(args)  # a bad task, camera or size fails before anything is opened
    rig = load_rig(args.rig)
    settings = RecordSettings(
        task=task, episodes=args.episodes, steps=args.steps, out_dir=Path(args.out),
        min_rate_hz=rig.safety.min_rate_hz if args.min_rate is None else args.min_rate,
        compression=args.compression,
    )
    keys = keys_if_terminal()
    # `kill` (SIGTERM) holds the robot like Ctrl-C, as in teleop.
    with terminate_as_interrupt(), ctrl_c_as_interrupt(f"episodes written before the stop are complete in {settings.out_dir}"):
        if args.sim:
            result = run_sim_session(args, rig, settings, keys, record=True, first_seed=args.seed)
        else:
            result = _record_real(args, rig, settings, keys)
    print(f"kept {len(result.paths)} episodes in {settings.out_dir} ({result.redone} redone)")
    return 0


def _record_real(args, rig, settings, keys):
    cameras = rig_cameras(rig.cameras, tuple(args.cameras) if args.cameras else None,
                          rig.safety.camera_stale_ms / 1e3, args.height, args.width, rig.camera_settings)
    specs = [*rig.pair("leader"), *rig.pair("follower")]
    with open_arms(specs, safety=rig.safety, **bus_options(args)) as arms, cameras:
        guards = [GuardedArm(a, rig.safety) for a in arms]
        return record_session(guards[:2], guards[2:], cameras, settings,
                              rig.safety.gripper_current_limit, keys, say=print)
