"""``alohakit <verb>``: the one front door.

Each verb lives in its own module under ``alohakit.commands`` with two functions,
``add_arguments(parser)`` and ``run(args) -> int``. The table below is data: the module is
imported only when its verb is used (or its ``--help`` asked for), so ``alohakit --help``
stays fast and does not import torch or MuJoCo.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

#: verb -> (module under alohakit.commands, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("demo", "the end-to-end demo on the embedded defaults (sim data, no hardware)"),
    "record-sim": ("record_sim", "record scripted sim demonstrations as ACT-format episodes"),
    "replay": ("replay", "replay an episode's actions in the sim and report success"),
    "video": ("video", "write an mp4 tiling all cameras of an episode"),
    "convert": ("convert", "convert ACT HDF5 episodes to a LeRobot v3.0 dataset and back"),
    "export": ("export", "write a run's ACT checkpoint as a LeRobot ACTPolicy folder"),
    "import-lerobot": ("import_lerobot", "turn a LeRobot ACT checkpoint into a run that eval rolls out"),
    "check": ("check", "read every episode of a folder fully and list the damaged ones"),
    "plot": ("plot", "plot qpos against action for all 14 dimensions of an episode"),
    "train": ("train", "train a policy (ACT) on a folder of episodes"),
    "eval": ("evaluate", "roll out a trained policy in the sim or on the robot"),
    "experiment": ("experiment", "train and evaluate a grid of cells from a TOML spec into the paper's tables"),
    "teleop": ("teleop", "leader-to-follower teleoperation at 50 Hz (real or sim followers)"),
    "record": ("record", "record human demonstrations on the real robot"),
    "calibrate": ("calibrate", "record a rig's gripper constants and joint offsets"),
    "motors": ("motors", "scan a bus, read or write motor registers by name"),
    "setup": ("setup", "print or write the udev rules naming a rig's motor ports and cameras"),
    "doctor": ("doctor", "check a rig: ports, latency, motors, stored registers, voltage, cameras"),
    "emulate": ("emulate", "start emulated motor chains of a rig on pseudo-terminals"),
}


#: Exit status of every verb; the README's table is this one. The first matching row wins.
#: Verbs raise, they never print errors or pick a status themselves: bad input is a
#: ValueError (or a missing/existing file), an unreachable device a ConnectionError or an
#: OSError of the port, a fault while working (a safe stop, too few successful episodes) a
#: RuntimeError. Every message says what, where and how to fix it.
EXIT_OK = 0
EXIT_FAILED = 1       # the work ran and did not succeed (device fault, safe stop, ...)
EXIT_BAD_INPUT = 2    # an option, a file or its content is wrong; nothing was started
EXIT_UNREACHABLE = 3  # a port, motor or camera does not answer
EXIT_INTERRUPTED = 130  # Ctrl-C or SIGTERM (128 + SIGINT, the shell's convention)
ERROR_EXITS: tuple[tuple[tuple[type[BaseException], ...], int], ...] = (
    ((ValueError, FileNotFoundError, FileExistsError, NotADirectoryError, IsADirectoryError), EXIT_BAD_INPUT),
    ((ConnectionError, OSError), EXIT_UNREACHABLE),
    ((RuntimeError,), EXIT_FAILED),
)


def _load(verb: str):
    module_name, _ = COMMANDS[verb]
    return importlib.import_module(f"alohakit.commands.{module_name}")


def build_parser(verb: str | None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="alohakit",
        description="ALOHA and ACT without ROS. Run `alohakit <verb> --help` for each verb.",
    )
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="verb", metavar="<verb>")
    for name, (_, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == verb:
            _load(name).add_arguments(p)
    return parser


def _version() -> str:
    from alohakit import __version__

    return f"alohakit {__version__}"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    verb = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(verb if verb in COMMANDS else None)
    args = parser.parse_args(argv)
    if args.verb is None:
        parser.print_help()
        return 2
    try:
        return int(_load(args.verb).run(args) or EXIT_OK)
    except KeyboardInterrupt as exc:
        # A verb that stopped cleanly says where it stopped and how to go on.
        print(f"\nalohakit {args.verb}: interrupted" + (f": {exc}" if str(exc) else ""), file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:
        # One line naming what and where (our errors say how to fix), not a traceback; set
        # ALOHAKIT_DEBUG=1 for the traceback. Anything else is a bug: its traceback shows.
        status = next((code for types, code in ERROR_EXITS if isinstance(exc, types)), None)
        if status is None or os.environ.get("ALOHAKIT_DEBUG"):
            raise
        print(error_line(args.verb, exc), file=sys.stderr)
        return status


def error_line(verb: str, exc: BaseException | str) -> str:
    """The one format of an error on the command line."""
    return f"alohakit {verb}: error: {exc}"


if __name__ == "__main__":
    sys.exit(main())
