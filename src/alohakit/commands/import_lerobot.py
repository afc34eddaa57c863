"""``alohakit import-lerobot DIR --out RUN``: a LeRobot ACT checkpoint (config.json,
model.safetensors, policy_preprocessor.json and its stats) as a run that ``alohakit eval``
rolls out."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("src", metavar="DIR", nargs="?",
                        help="a LeRobot ACTPolicy folder (save_pretrained's output), or --from-hub")
    parser.add_argument("--from-hub", metavar="REPO_ID", help="instead of DIR: a LeRobot ACT checkpoint on the "
                        "Hugging Face Hub, ORG/NAME[@REVISION], downloaded once into the hub cache "
                        "(HF_HUB_OFFLINE=1: the cache only)")
    parser.add_argument("--out", required=True, help="the run directory to write (must not exist, or be empty)")


def run(args: argparse.Namespace) -> int:
    from alohakit.hub import snapshot
    from alohakit.lerobot_policy import import_lerobot

    if (args.src is None) == (args.from_hub is None):
        raise ValueError("give DIR or --from-hub REPO_ID, not both" if args.src else "give DIR or --from-hub REPO_ID")
    out = import_lerobot(args.src if args.from_hub is None else snapshot(args.from_hub, "checkpoint"), args.out)
    print(f"{out}: run written; roll it out with `alohakit eval --run {out} --task TASK`")
    return 0
