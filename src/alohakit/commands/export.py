"""``alohakit export --run RUN --to lerobot OUT``: a run's ACT checkpoint as a LeRobot 0.4.4
``ACTPolicy`` folder (config.json, model.safetensors, pre/post-processors with the stats)."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", required=True, help="run directory written by `alohakit train --out`")
    parser.add_argument("--to", required=True, choices=("lerobot",), help="lerobot: LeRobot's ACTPolicy layout")
    parser.add_argument("out", metavar="OUT", help="the folder to write (must not exist, or be empty)")
    parser.add_argument("--checkpoint", choices=("best", "last"), default="best", help="which weights (default best)")


def run(args: argparse.Namespace) -> int:
    from alohakit.lerobot_policy import export_lerobot

    out = export_lerobot(args.run, args.out, args.checkpoint)
    print(f"{out}: LeRobot ACTPolicy (load with ACTPolicy.from_pretrained({str(out)!r}) and its "
          "policy_preprocessor.json / policy_postprocessor.json)")
    return 0
