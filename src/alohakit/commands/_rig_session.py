"""What ``alohakit teleop`` and ``alohakit record`` share: the motor-bus and sim-follower
options, the operator's key source, and the sim session in which the leader arms drive the
simulated followers.

A safe stop reaches the CLI's one error path (cli.py): a fault stays a RuntimeError (exit
1); Ctrl-C, which the safety layer turns into a ``SafeStop(interrupted=True)`` after
holding the robot, is raised again as KeyboardInterrupt (exit 130) unless the command
treats Ctrl-C as its normal end.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

from alohakit.hardware.rig import RigConfig
from alohakit.hardware.safety import SafeStop
from alohakit.hardware.session.episodes import RecordResult, RecordSettings, StdinKeys
from alohakit.hardware.session.sim_teleop import VIEWS


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The motor-bus options."""
    parser.add_argument("--timeout-ms", type=float, default=10.0,
                        help="motor reply timeout beyond the wire time, per attempt (default 10)")
    parser.add_argument("--retries", type=int, default=2,
                        help="retries of a failed motor transaction before the safe stop (default 2)")
    parser.add_argument("--fix", action="store_true",
                        help="write the motors' stored registers that differ from the rig's table "
                             "(torque off one joint at a time: support the arms) instead of refusing")
    parser.add_argument("--reboot-faulted", action="store_true",
                        help="reboot motors that report a hardware error at open (an overload) instead of refusing")


def bus_options(args: argparse.Namespace) -> dict:
    """The bus options as ``open_arms`` keywords; ValueError names a bad option."""
    if args.timeout_ms <= 0:
        raise ValueError(f"--timeout-ms must be > 0, got {args.timeout_ms:g}")
    if args.retries < 0:
        raise ValueError(f"--retries must be >= 0, got {args.retries}")
    return {"timeout_ms": args.timeout_ms, "retries": args.retries, "fix": getattr(args, "fix", False),
            "reboot_faulted": getattr(args, "reboot_faulted", False)}


def add_sim_arguments(parser: argparse.ArgumentParser) -> None:
    """The sim-follower options (``--sim TASK`` and its view and camera)."""
    parser.add_argument("--sim", default=None, metavar="TASK",
                        help="drive the simulated followers of this task (transfer_cube, insertion) "
                             "instead of real ones")
    parser.add_argument("--view", choices=VIEWS, default="file",
                        help="live view of the sim camera (default file: works headless)")
    parser.add_argument("--view-file", default="sim_view.jpg",
                        help="the JPEG that --view file refreshes (default %(default)s)")
    parser.add_argument("--camera", default="top", help="sim camera to show and record (default top)")
    parser.add_argument("--height", type=int, default=480,
                        help="image height: the sim camera, or the real frames of record (default 480)")
    parser.add_argument("--width", type=int, default=640, help="image width (default 640)")


def sim_spec(args: argparse.Namespace):
    """The SimSpec of ``--sim``, ``--camera``, ``--height``, ``--width`` and ``--steps``;
    ValueError (naming the valid tasks or cameras) before anything is opened."""
    from alohakit.sim import SimSpec

    return SimSpec(args.sim, cameras=(args.camera,), height=args.height, width=args.width,
                   episode_len=args.steps)


def keys_if_terminal() -> StdinKeys | None:
    """Operator keys from stdin when it is a terminal (else gestures only)."""
    return StdinKeys() if sys.stdin.isatty() else None


@contextlib.contextmanager
def ctrl_c_as_interrupt(note: str = ""):
    """A Ctrl-C safe stop goes on as KeyboardInterrupt (exit 130) after printing what was
    held and ``note``; a faulted safe stop goes on as itself with ``note`` appended."""
    try:
        yield
    except SafeStop as e:
        if not e.interrupted:
            raise SafeStop(f"{e}{'; ' + note if note else ''}") from e
        print(f"\n{e}" + (f"; {note}" if note else ""), file=sys.stderr)
        raise KeyboardInterrupt from e


def run_sim_session(args: argparse.Namespace, rig: RigConfig, settings: RecordSettings, keys,
                    record: bool, first_seed: int = 0) -> RecordResult:
    """The leaders of ``rig`` drive the sim of ``args`` (see ``sim_spec``), with the live
    view of ``--view``; ``record`` keeps episodes in ``settings.out_dir``, else it only
    teleoperates until Ctrl-C. Raises SafeStop like ``sim_teleop_session``."""
    spec = sim_spec(args)
    options = bus_options(args)
    from alohakit.hardware.arm import open_arms
    from alohakit.hardware.safety import GuardedArm
    from alohakit.hardware.session.sim_teleop import make_view, sim_teleop_session
    from alohakit.sim import make_env

    env = make_env(spec)
    with open_arms(list(rig.pair("leader")), safety=rig.safety, **options) as arms:
        leaders = [GuardedArm(a, rig.safety) for a in arms]
        view = make_view(args.view, env, args.view_file)
        if args.view == "file":
            print(f"live view: {Path(args.view_file).resolve()} (refreshed 5 times a second)")
        try:
            return sim_teleop_session(leaders, env, settings, first_seed, view, keys, record=record, say=print)
        finally:
            view.close()
