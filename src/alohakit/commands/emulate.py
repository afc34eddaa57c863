"""``alohakit emulate``: a rig's motor chains as emulated motors on pseudo-terminals.

    alohakit emulate [--rig FILE] [--out emulated_rig.toml] [--leader-trajectory EP.hdf5]

Starts one emulated chain per arm of the rig (every motor ID and model, shadows following
their masters), writes a rig file whose ports point at the pseudo-terminals and whose
cameras are synthetic, prints it, and serves until Ctrl-C. In another terminal,
``alohakit teleop --rig emulated_rig.toml`` (or record, or eval --rig) then runs as on the
robot. The emulated leaders are moved by a puppeteer: it makes the start and keep
gestures with the grippers and, once the leaders are released, plays a scripted motion or
the actions of a recorded episode (``--leader-trajectory``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from alohakit.hardware.emulated import emulated_rig, recorded_trajectory, scripted_trajectory
from alohakit.hardware.rig import load_rig, save_rig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rig", default=None,
                        help="rig file to emulate (default: the shipped original ALOHA build)")
    parser.add_argument("--out", default="emulated_rig.toml",
                        help="where to write the rig file pointing at the emulators (default %(default)s)")
    parser.add_argument("--leader-trajectory", default=None, metavar="EPISODE.hdf5",
                        help="play this episode's actions into the leaders (default: a scripted motion)")
    parser.add_argument("--period", type=float, default=4.0,
                        help="period of the scripted leader motion in seconds (default 4)")
    parser.add_argument("--time-constant", type=float, default=0.05,
                        help="emulated motors' position lag in seconds (default 0.05)")
    parser.add_argument("--seconds", type=float, default=None,
                        help="stop after this long (default: until Ctrl-C)")


def run(args: argparse.Namespace) -> int:
    rig = load_rig(args.rig)
    if args.leader_trajectory:
        from alohakit.data.hdf5 import EpisodeFile

        trajectory = recorded_trajectory(EpisodeFile(args.leader_trajectory).action)
    else:
        trajectory = scripted_trajectory(period_s=args.period)
    with emulated_rig(rig, trajectory, time_constant_s=args.time_constant) as (emulated, emulators):
        path = save_rig(emulated, Path(args.out))
        print(f"emulating {len(emulators)} arms of {rig.name}:")
        for name, emu in emulators.items():
            print(f"  {name:<15} {emu.port}  ({len(emulated.arms[name].motor_models)} motors)")
        print(f"wrote {path}; try: alohakit teleop --rig {path}")
        print(path.read_text(), flush=True)
        print("serving; Ctrl-C stops", flush=True)
        try:
            start = time.monotonic()
            while args.seconds is None or time.monotonic() - start < args.seconds:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
    print("emulators stopped")
    return 0
