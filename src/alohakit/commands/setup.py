"""``alohakit setup``: the udev rules that give a rig's USB devices its names.

    alohakit setup --rig FILE            # print the rules
    alohakit setup --rig FILE --write    # write /etc/udev/rules.d/99-alohakit.rules, reload udev

Each motor port of the rig (e.g. /dev/ttyDXL_puppet_left) becomes a link to its U2D2 picked by
USB serial, with the latency timer at 1 ms and ModemManager kept off it; each camera path
(e.g. /dev/CAM_HIGH) a link to that camera's capture node (hardware/udev.py). Serials come
from the rig file (``serial`` under each arm, ``[camera_serials]``); missing ones print as
placeholders with how to read them, and ``--write`` refuses until they are filled in.
"""

from __future__ import annotations

import argparse
import sys

from alohakit.hardware.rig import load_rig
from alohakit.hardware.udev import RULES_FILE, placeholders, udev_rules, write_rules


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rig", default=None, help="rig file (default: the shipped original ALOHA build)")
    parser.add_argument("--write", action="store_true",
                        help="write the rules to --rules-file and reload udev (needs root) instead of printing them")
    parser.add_argument("--rules-file", default=str(RULES_FILE), help="where --write puts them (default %(default)s)")
    parser.add_argument("--no-reload", action="store_true",
                        help="with --write: do not run `udevadm control --reload && udevadm trigger`")


def run(args: argparse.Namespace) -> int:
    rig = load_rig(args.rig)
    if not args.write:
        print(udev_rules(rig), end="")
        missing = placeholders(rig)
        if missing:  # stderr, so `| sudo tee` gets only the rules
            print(f"alohakit setup: placeholder serials for {', '.join(missing)}; fill them in the rig file "
                  f"(see the comments above) before --write", file=sys.stderr)
        return 0
    path = write_rules(rig, args.rules_file, reload=not args.no_reload)
    print(f"wrote {path}" + ("" if args.no_reload else "; udev reloaded: unplug and replug the USB devices "
                             "if their links do not appear") + f"\nthen: alohakit doctor --rig {rig.source}")
    return 0
