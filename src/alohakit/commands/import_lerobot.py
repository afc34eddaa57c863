"""``alohakit import-lerobot DIR --out RUN``: a LeRobot ACT checkpoint (config.json,
model.safetensors, policy_preprocessor.json and its stats) as a run that ``alohakit eval``
rolls out."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("src", metavar="DIR", help="a LeRobot ACTPolicy folder (save_pretrained's output)")
    parser.add_argument("--out", required=True, help="the run directory to write (must not exist, or be empty)")


def run(args: argparse.Namespace) -> int:
    from alohakit.lerobot_policy import import_lerobot

    out = import_lerobot(args.src, args.out)
    print(f"{out}: run written; roll it out with `alohakit eval --run {out} --task TASK`")
    return 0
