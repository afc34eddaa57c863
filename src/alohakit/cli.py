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
    "plot": ("plot", "plot qpos against action for all 14 dimensions of an episode"),
    "train": ("train", "train a policy (ACT) on a folder of episodes"),
    "eval": ("evaluate", "roll out a trained policy in the sim or on the robot"),
    "teleop": ("teleop", "leader-to-follower teleoperation at 50 Hz (real or sim followers)"),
    "record": ("record", "record human demonstrations on the real robot"),
    "calibrate": ("calibrate", "record a rig's gripper constants and joint offsets"),
    "motors": ("motors", "scan a bus, read or write motor registers by name"),
    "emulate": ("emulate", "start emulated motor chains of a rig on pseudo-terminals"),
}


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
        return int(_load(args.verb).run(args) or 0)
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, FileExistsError, ConnectionError) as exc:
        # Bad input and unreachable devices are the user's to fix: one line naming what and
        # where (our errors say how to fix), not a traceback. Set ALOHAKIT_DEBUG=1 for it.
        if os.environ.get("ALOHAKIT_DEBUG"):
            raise
        print(f"alohakit {args.verb}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
