"""``alohakit teleop``: leader-to-follower teleoperation at robot.FPS (50 Hz).

    alohakit teleop [--rig FILE] [--seconds S]
    alohakit teleop --rig FILE --sim transfer_cube [--view file]

The opening ceremony moves all arms to the start pose; close both leader grippers (or
press Enter) to start. Leader joints go to the followers one to one, the gripper through
the rig's calibration, every goal through the safety clamps, on a deadline timer. A line
of loop statistics (rate, p99 period, missed deadlines) is printed every second. Ctrl-C,
a motor error or a stale sensor holds the followers and says what happened.

With ``--sim TASK`` the leaders drive the simulated followers instead (no follower arms
needed), with a live view of a sim camera (``--view``: ``window`` needs a display; ``file``
rewrites a JPEG a few times a second).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from alohakit.commands._rig_session import (
    add_bus_arguments, add_sim_arguments, bus_options, keys_if_terminal, run_sim_session, sim_spec,
)
from alohakit.hardware.arm import open_arms
from alohakit.hardware.loop import LoopSummary
from alohakit.hardware.rig import load_rig
from alohakit.hardware.safety import GuardedArm, SafeStop, stop_safely, terminate_as_interrupt
from alohakit.hardware.session import ceremony
from alohakit.hardware.session.episodes import RecordSettings
from alohakit.hardware.session.teleop import Teleop, run_teleop
from alohakit.robot import FPS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rig", default=None,
                        help="rig file (default: the shipped original ALOHA build); "
                             "`alohakit emulate` writes one for emulated arms")
    parser.add_argument("--seconds", type=float, default=None,
                        help="real followers: teleoperate this long, then close (default: until Ctrl-C)")
    parser.add_argument("--steps", type=int, default=400,
                        help="with --sim: steps per sim episode before the scene resets (default 400)")
    add_bus_arguments(parser)
    add_sim_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Teleoperate until --seconds or Ctrl-C (the normal end: exit 0); a fault raises."""
    if args.seconds is not None and args.seconds <= 0:
        raise ValueError(f"--seconds must be > 0, got {args.seconds:g}")
    options = bus_options(args)
    if args.sim:
        sim_spec(args)  # a bad task, camera or size fails before the rig is read
    rig = load_rig(args.rig)
    try:
        with terminate_as_interrupt():  # `kill` holds the followers like Ctrl-C
            if args.sim:
                settings = RecordSettings(task=args.sim, episodes=1, steps=args.steps, out_dir=Path("."))
                run_sim_session(args, rig, settings, keys_if_terminal(), record=False)
            else:
                _run_real(args, rig, options)
    except SafeStop as e:
        if not e.interrupted:
            raise
        print(f"\n{e}", file=sys.stderr)
    return 0


def _run_real(args: argparse.Namespace, rig, options: dict) -> None:
    specs = [*rig.pair("leader"), *rig.pair("follower")]
    with open_arms(specs, safety=rig.safety, **options) as arms:
        guards = [GuardedArm(a, rig.safety) for a in arms]
        leaders, followers = guards[:2], guards[2:]
        print("opening: arms to the start pose; then close both leader grippers (or press Enter)")
        teleop = None
        try:
            with stop_safely(guards):
                ceremony.opening(leaders, followers, rig.safety.gripper_current_limit, _start_key())
                for g in followers:
                    g.set_watchdog(True)
                teleop = Teleop(leaders, followers)  # counts the clamps from here, not the opening's
                cycles = None if args.seconds is None else round(args.seconds * FPS)
                summary = run_teleop(teleop, cycles=cycles, on_second=_print_second)
                print(f"\nteleop: {summary.line()}")
                ceremony.closing(leaders, followers)
        finally:
            if teleop is not None and teleop.clamp_report():
                print(f"goals clamped: {teleop.clamp_report()}")


def _start_key():
    keys = keys_if_terminal()
    return None if keys is None else (lambda: keys.poll() is not None)


def _print_second(s: LoopSummary) -> None:
    print(f"\r{s.rate_hz:6.2f} Hz  p99 {s.p99_period_ms:5.1f} ms  missed {s.missed}", end="", flush=True)
