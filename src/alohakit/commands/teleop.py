"""``alohakit teleop``: leader-to-follower teleoperation at 50 Hz.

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

from alohakit.hardware import ceremony
from alohakit.hardware.arm import open_arms
from alohakit.hardware.loop import LoopSummary
from alohakit.hardware.recording import RecordSettings, StdinKeys
from alohakit.hardware.rig import load_rig
from alohakit.hardware.safety import GuardedArm, SafeStop, stop_safely
from alohakit.hardware.teleop import Teleop, run_teleop


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The motor-bus options shared with ``alohakit record``."""
    parser.add_argument("--timeout-ms", type=float, default=10.0,
                        help="motor reply timeout beyond the wire time, per attempt (default 10)")
    parser.add_argument("--retries", type=int, default=2,
                        help="retries of a failed motor transaction before the safe stop (default 2)")


def bus_options(args: argparse.Namespace) -> dict:
    return {"timeout_ms": args.timeout_ms, "retries": args.retries}


def add_sim_arguments(parser: argparse.ArgumentParser) -> None:
    """The sim-follower options shared with ``alohakit record --sim``."""
    parser.add_argument("--sim", default=None, metavar="TASK",
                        help="drive the simulated followers of this task (transfer_cube, insertion) "
                             "instead of real ones")
    parser.add_argument("--view", choices=("window", "file", "none"), default="file",
                        help="live view of the sim camera (default file: works headless)")
    parser.add_argument("--view-file", default="sim_view.jpg",
                        help="the JPEG that --view file refreshes (default %(default)s)")
    parser.add_argument("--camera", default="top", help="sim camera to show and record (default top)")
    parser.add_argument("--height", type=int, default=480,
                        help="image height: the sim camera, or the real frames of record (default 480)")
    parser.add_argument("--width", type=int, default=640, help="image width (default 640)")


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


def keys_if_terminal():
    return StdinKeys() if sys.stdin.isatty() else None


def run(args: argparse.Namespace) -> int:
    rig = load_rig(args.rig)
    if args.sim:
        return _run_sim(args, rig)
    specs = [*rig.pair("leader"), *rig.pair("follower")]
    with open_arms(specs, **bus_options(args)) as arms:
        guards = [GuardedArm(a, rig.safety) for a in arms]
        leaders, followers = guards[:2], guards[2:]
        print("opening: arms to the start pose; then close both leader grippers (or press Enter)")
        teleop = None
        try:
            with stop_safely(guards):
                ceremony.opening(leaders, followers, rig.safety.gripper_current_limit, _start_key())
                for g in followers:
                    g.set_watchdog(True)
                teleop = Teleop(leaders, followers)
                cycles = None if args.seconds is None else round(args.seconds * 50)
                summary = run_teleop(teleop, cycles=cycles, on_second=_print_second)
                print(f"\nteleop: {summary.line()}")
                ceremony.closing(leaders, followers)
        except SafeStop as e:
            print(f"\n{e}", file=sys.stderr)
            if teleop is not None and teleop.clamp_report():
                print(f"goals clamped: {teleop.clamp_report()}")
            return 0 if e.interrupted else 1
        if teleop.clamp_report():
            print(f"goals clamped: {teleop.clamp_report()}")
    return 0


def _start_key():
    keys = keys_if_terminal()
    return None if keys is None else (lambda: keys.poll() is not None)


def _print_second(s: LoopSummary) -> None:
    print(f"\r{s.rate_hz:6.2f} Hz  p99 {s.p99_period_ms:5.1f} ms  missed {s.missed}", end="", flush=True)


def _run_sim(args, rig) -> int:
    from pathlib import Path

    from alohakit.hardware.sim_teleop import make_view, sim_teleop_session
    from alohakit.sim import make_env

    env = make_env(args.sim, cameras=(args.camera,), height=args.height, width=args.width,
                   episode_len=args.steps)
    with open_arms(list(rig.pair("leader")), **bus_options(args)) as arms:
        leaders = [GuardedArm(a, rig.safety) for a in arms]
        view = make_view(args.view, env, args.view_file)
        if args.view == "file":
            print(f"live view: {Path(args.view_file).resolve()} (refreshed 5 times a second)")
        settings = RecordSettings(task=args.sim, episodes=1, steps=args.steps, out_dir=Path("."))
        try:
            sim_teleop_session(leaders, env, settings, view=view, keys=keys_if_terminal(),
                               record=False, say=print)
        except SafeStop as e:
            print(f"\n{e}", file=sys.stderr)
            return 0 if e.interrupted else 1
        finally:
            view.close()
    return 0
