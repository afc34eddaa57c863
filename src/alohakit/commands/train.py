"""``alohakit train``: train ACT on a folder of episodes (see alohakit.train)."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from alohakit.data.dataset import DEFAULT_MEMORY_FRACTION
from alohakit.policies.config import PRESETS, ACTConfig, make_config

_TRUE, _FALSE = {"true", "1", "yes", "on"}, {"false", "0", "no", "off"}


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
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda", "mps"),
                        help="where to train (auto: cuda, then mps, then cpu)")
    parser.add_argument("--precision", default="fp32", choices=("fp32", "bf16"),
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


def parse_override(text: str) -> tuple[str, Any]:
    """``FIELD=VALUE`` -> (field, value typed as the ACTConfig field).

    Raises:
        ValueError: unknown field (listing the valid ones) or a value of the wrong type.
    """
    fields = {f.name: f for f in dataclasses.fields(ACTConfig)}
    name, sep, raw = text.partition("=")
    name = name.strip()
    if not sep or name not in fields:
        raise ValueError(f"--set {text!r}: expected FIELD=VALUE with FIELD one of {sorted(fields)}")
    kind = str(fields[name].type)
    try:
        if kind.startswith("tuple[str"):
            return name, tuple(x.strip() for x in raw.split(",") if x.strip())
        if kind.startswith("tuple[int"):
            return name, tuple(int(x) for x in raw.replace("x", ",").split(","))
        if kind == "bool":
            if raw.lower() not in _TRUE | _FALSE:
                raise ValueError(f"{raw!r} is not true/false")
            return name, raw.lower() in _TRUE
        if kind == "int":
            return name, int(raw)
        if kind == "float":
            return name, float(raw)
        if "None" in kind and raw.lower() in ("", "none"):
            return name, None
        return name, raw
    except ValueError as e:
        raise ValueError(f"--set {text!r}: {name} is {kind}: {e}") from e


def _policy_config(args: argparse.Namespace, stored) -> ACTConfig:
    overrides = dict(parse_override(t) for t in args.set)
    for key, value in (("batch_size", args.batch_size), ("lr", args.lr),
                       ("backbone_weights", args.backbone_weights)):
        if value is not None:
            overrides[key] = value
    if stored is not None and args.preset is None:
        return dataclasses.replace(stored.policy, **overrides)  # checked against the run in train()
    return make_config(args.preset or "cpu", **overrides)


def run(args: argparse.Namespace) -> int:
    import logging

    from alohakit.train import TrainConfig, load_run, train

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    stored = load_run(args.out) if args.resume else None
    defaults = stored.train if stored is not None else {}

    def pick(value, key, fallback):
        return value if value is not None else defaults.get(key, fallback)

    data = pick(args.data, "data_dir", None)
    if data is None:
        raise ValueError("--data is required (the folder of episodes to train on)")
    if not args.resume and (Path(args.out) / "train_state.pt").exists():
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
    policy = _policy_config(args, stored)
    try:
        result = train(policy, cfg, args.out, resume=args.resume)
    except KeyboardInterrupt as stop:
        print(f"\n{stop or 'interrupted'}; the last checkpoint and train state are in {args.out}")
        return 130
    print(f"trained {result.step} steps into {args.out}: best validation loss {result.best_val:.4f}")
    return 0
