"""``alohakit train``: train ACT on a folder of episodes (see alohakit.train)."""

from __future__ import annotations

import argparse
import dataclasses

from alohakit.devices import DEVICES
from alohakit.policies.config import PRECISIONS, PRESETS, ACTConfig, make_config, parse_override
from alohakit.train_config import DEFAULT_MEMORY_FRACTION, TrainConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", help="folder of ACT-format episode_*.hdf5 files (with --resume: "
                        "default the run's own)")
    parser.add_argument("--out", required=True, help="run directory for config, stats, checkpoints, logs")
    parser.add_argument("--steps", type=int, required=True, help="total gradient steps (with --resume: "
                        "the total to reach, counting the steps already done)")
    parser.add_argument("--preset", choices=sorted(PRESETS),
                        help="ACT hyperparameter preset (default cpu; with --resume the run's config)")
    parser.add_argument("--batch-size", type=int, help="global batch size (default: the preset's)")
    parser.add_argument("--lr", type=float, help="learning rate of the transformer (default: the preset's)")
    parser.add_argument("--backbone-weights", help="local torchvision resnet18 state dict to start the "
                        "backbone from (ImageNet weights cannot be downloaded here)")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="override an ACTConfig field, e.g. --set chunk_size=50 --set cameras=top,angle "
                        "--set image_size=240,320 (repeatable)")
    parser.add_argument("--device", default="auto", choices=DEVICES,
                        help="where to train (auto: cuda, then mps, then cpu)")
    parser.add_argument("--precision", default="fp32", choices=PRECISIONS,
                        help="bf16 autocast or plain fp32 (weights stay fp32)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out exactly where its last checkpoint left off")
    parser.add_argument("--val-every", type=int, default=500,
                        help="steps between validations and saves of the last checkpoint (0: never)")
    parser.add_argument("--seed", type=int, help="seed of the split, init, data order, dropout (default 0)")
    parser.add_argument("--val-fraction", type=float,
                        help="share of episodes held out for validation (default 0.2; 0: none)")
    parser.add_argument("--grad-clip", type=float, help="clip the gradient norm to this (default: no clip)")
    parser.add_argument("--memory-fraction", type=float, default=DEFAULT_MEMORY_FRACTION,
                        help="share of the available RAM the decoded images may take before frames "
                        "are read from the files instead (default %(default)s)")
    parser.add_argument("--workers", type=int, help="DataLoader worker processes (default: 0 when the "
                        "images fit in memory, else up to 8)")


def _act_config(args: argparse.Namespace, stored) -> ACTConfig:
    overrides = dict(parse_override(t) for t in args.set)
    for key, value in (("batch_size", args.batch_size), ("lr", args.lr),
                       ("backbone_weights", args.backbone_weights)):
        if value is not None:
            overrides[key] = value
    if stored is not None and args.preset is None:
        return dataclasses.replace(stored.act, **overrides)  # checked against the run in train()
    return make_config(args.preset or "cpu", **overrides)


def _check(args: argparse.Namespace) -> None:
    """Reject bad options before torch is imported, naming the option."""
    checks = (
        ("--steps", args.steps, args.steps >= 1, "a positive integer"),
        ("--val-every", args.val_every, args.val_every >= 0, "an integer >= 0 (0: never)"),
        ("--batch-size", args.batch_size, args.batch_size is None or args.batch_size >= 1, "a positive integer"),
        ("--lr", args.lr, args.lr is None or args.lr > 0, "> 0"),
        ("--val-fraction", args.val_fraction, args.val_fraction is None or 0 <= args.val_fraction < 1,
         "in [0, 1)"),
        ("--grad-clip", args.grad_clip, args.grad_clip is None or args.grad_clip > 0, "> 0"),
        ("--memory-fraction", args.memory_fraction, 0 < args.memory_fraction <= 1, "in (0, 1]"),
        ("--workers", args.workers, args.workers is None or args.workers >= 0, "an integer >= 0"),
    )
    for option, value, ok, what in checks:
        if not ok:
            raise ValueError(f"{option} must be {what}, got {value}")
    for text in args.set:
        parse_override(text)


def run(args: argparse.Namespace) -> int:
    import logging

    _check(args)
    from alohakit.checkpoint import load_run, train_state_path
    from alohakit.train import train

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    stored = load_run(args.out) if args.resume else None
    defaults = stored.train if stored is not None else {}

    def pick(value, key, fallback):
        return value if value is not None else defaults.get(key, fallback)

    data = pick(args.data, "data_dir", None)
    if data is None:
        raise ValueError("--data is required (the folder of episodes to train on)")
    if not args.resume and train_state_path(args.out).exists():
        raise ValueError(f"{args.out} already holds a run; pass --resume to continue it or choose a new --out")
    cfg = TrainConfig(
        data_dir=data,
        steps=args.steps,
        seed=pick(args.seed, "seed", 0),
        val_fraction=pick(args.val_fraction, "val_fraction", 0.2),
        val_every=args.val_every,
        val_samples=defaults.get("val_samples", TrainConfig.val_samples),
        grad_clip=pick(args.grad_clip, "grad_clip", None),
        device=args.device,
        precision=args.precision,
        num_workers=args.workers,
        memory_fraction=args.memory_fraction,
    )
    # Ctrl-C: train() saves the last checkpoint and train state, then raises
    # KeyboardInterrupt("stopped at step N; continue with --resume") for the CLI (exit 130).
    result = train(_act_config(args, stored), cfg, args.out, resume=args.resume)
    print(f"trained {result.step} steps into {args.out}: best validation loss {result.best_val:.4f}")
    return 0
