"""``alohakit record``: human demonstrations on the real robot (or, with ``--sim``, in
the sim driven by the leader arms), as ACT-format episodes.

    alohakit record --rig FILE --task NAME --episodes N --steps T --out DIR
    alohakit record --rig FILE --sim transfer_cube --episodes N --steps T --out DIR

Per step: follower qpos, qvel and effort, the leader action and the newest frame of every
camera. After each episode: the loop-rate diagnosis, then keep (Enter / k, or open and
close both leader grippers), redo (r, or the left leader gripper closed for a second) or
keep-and-stop (q, or the right one). An episode whose mean rate fell below --min-rate
(default: the rig's min_rate_hz, 42 Hz) is offered for a redo. Files are numbered after
the highest episode already in DIR and never overwritten; Ctrl-C holds the robot and
loses at most the episode in progress.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from alohakit.data.hdf5 import COMPRESSIONS, DEFAULT_COMPRESSION
from alohakit.hardware.arm import open_arms
from alohakit.hardware.cameras import rig_cameras
from alohakit.hardware.recording import RecordSettings, record_session
from alohakit.hardware.rig import load_rig
from alohakit.hardware.safety import GuardedArm, SafeStop
from alohakit.commands.teleop import add_bus_arguments, add_sim_arguments, bus_options, keys_if_terminal


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rig", default=None, help="rig file (default: the shipped original ALOHA build)")
    parser.add_argument("--task", default=None,
                        help="task name stored in each episode (default: the --sim task, else required)")
    parser.add_argument("--episodes", type=int, required=True, help="episodes to keep")
    parser.add_argument("--steps", type=int, required=True,
                        help="steps per episode at 50 Hz (real ALOHA episodes are 400-1000)")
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
    rig = load_rig(args.rig)
    task = args.task or args.sim
    if task is None:
        raise ValueError("alohakit record needs --task NAME (or --sim TASK)")
    settings = RecordSettings(
        task=task, episodes=args.episodes, steps=args.steps, out_dir=Path(args.out),
        min_rate_hz=rig.safety.min_rate_hz if args.min_rate is None else args.min_rate,
        compression=args.compression,
    )
    keys = keys_if_terminal()
    try:
        result = _record_sim(args, rig, settings, keys) if args.sim else _record_real(args, rig, settings, keys)
    except SafeStop as e:
        print(f"\n{e}", file=sys.stderr)
        print(f"episodes written before the stop are complete in {settings.out_dir}")
        return 130 if e.interrupted else 1
    print(f"kept {len(result.paths)} episodes in {settings.out_dir} ({result.redone} redone)")
    return 0


def _record_real(args, rig, settings, keys):
    height, width = args.height, args.width
    cameras = rig_cameras(rig.cameras, tuple(args.cameras) if args.cameras else None,
                          rig.safety.camera_stale_ms / 1e3, height, width)
    specs = [*rig.pair("leader"), *rig.pair("follower")]
    with open_arms(specs, **bus_options(args)) as arms, cameras:
        guards = [GuardedArm(a, rig.safety) for a in arms]
        return record_session(guards[:2], guards[2:], cameras, settings,
                              rig.safety.gripper_current_limit, keys, say=print)


def _record_sim(args, rig, settings, keys):
    from alohakit.hardware.sim_teleop import make_view, sim_teleop_session
    from alohakit.sim import make_env

    env = make_env(args.sim, cameras=(args.camera,), height=args.height, width=args.width,
                   episode_len=args.steps)
    with open_arms(list(rig.pair("leader")), **bus_options(args)) as arms:
        leaders = [GuardedArm(a, rig.safety) for a in arms]
        view = make_view(args.view, env, args.view_file)
        try:
            return sim_teleop_session(leaders, env, settings, args.seed, view, keys, say=print)
        finally:
            view.close()
