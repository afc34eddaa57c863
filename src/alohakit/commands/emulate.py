"""``alohakit emulate``: a rig's motor chains as emulated motors on pseudo-terminals.

    alohakit emulate [--rig FILE] [--out emulated_rig.toml] [--leader-trajectory EP.hdf5]

Starts one emulated chain per arm of the rig (every motor ID and model, shadows following
their masters), writes a rig file whose ports point at the pseudo-terminals and whose
cameras are synthetic, prints the ports and then, last, the rig file's path with the
command to try, and serves until Ctrl-C. In another terminal,
``alohakit teleop --rig emulated_rig.toml`` (or record, or eval --rig) then runs as on the
robot. The emulated leaders are moved by a puppeteer: it makes the start and keep
gestures with the grippers and, once the leaders are released, plays a scripted motion or
the actions of a recorded episode (``--leader-trajectory``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from alohakit.hardware.emulation.rig import PRESETS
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
    parser.add_argument("--preset", choices=PRESETS, default="aloha",
                        help="the motors' stored registers: aloha, a configured kit (default), or "
                             "factory, new motors (teleop --fix or alohakit doctor then have work to do)")


def run(args: argparse.Namespace) -> int:
    """Serve until --seconds or Ctrl-C (the normal end: exit 0)."""
    out = _check_options(args)
    rig = load_rig(args.rig)
    from alohakit.hardware.emulation.rig import emulated_rig, recorded_trajectory, scripted_trajectory

    if args.leader_trajectory:
        from alohakit.data.hdf5 import EpisodeFile

        trajectory = recorded_trajectory(EpisodeFile(args.leader_trajectory).action)
    else:
        trajectory = scripted_trajectory(period_s=args.period)
    with emulated_rig(rig, trajectory, time_constant_s=args.time_constant, preset=args.preset) as (emulated, emulators):
        path = save_rig(emulated, out)
        print(f"emulating {len(emulators)} arms of {rig.name}:")
        for name, emu in emulators.items():
            print(f"  {name:<15} {emu.port}  ({len(emulated.arms[name].motor_models)} motors)")
        print("serving; Ctrl-C stops", flush=True)
        print(f"rig file: {path}\nin another terminal: alohakit teleop --rig {path}", flush=True)
        try:
            start = time.monotonic()
            while args.seconds is None or time.monotonic() - start < args.seconds:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
    print("emulators stopped")
    return 0


def _check_options(args: argparse.Namespace) -> Path:
    """ValueError/FileNotFoundError naming the option, before anything is started.
    Returns the --out path."""
    for flag, value in (("--period", args.period), ("--time-constant", args.time_constant),
                        ("--seconds", args.seconds)):
        if value is not None and value <= 0:
            raise ValueError(f"{flag} must be > 0 seconds, got {value:g}")
    if args.leader_trajectory and not Path(args.leader_trajectory).is_file():
        raise FileNotFoundError(f"--leader-trajectory {args.leader_trajectory}: no such episode file")
    out = Path(args.out)
    if out.is_dir():
        raise IsADirectoryError(f"--out {out} is a folder; give the rig file's path, e.g. {out / 'emulated_rig.toml'}")
    if not out.parent.is_dir():
        raise FileNotFoundError(f"--out {out}: the folder {out.parent} does not exist")
    return out
