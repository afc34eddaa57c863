"""``alohakit train``: train ACT (alohakit.train) or one of the paper's baselines
(``--policy``, alohakit.train_baselines) on a folder of episodes."""

from __future__ import annotations

import argparse
import dataclasses

from alohakit.devices import DEVICES, TRAIN_PRECISIONS
from alohakit.policies.baselines.configs import CONFIGS, PRESETS as BASELINE_PRESETS, make_baseline_config
from alohakit.policies.baselines.registry import BASELINES, BYOL_STAGE
from alohakit.policies.config import PRESETS, ACTConfig, make_config, parse_override, preset_warning
from alohakit.train_config import DEFAULT_MEMORY_FRACTION, SELECTIONS, TrainConfig


POLICIES = ("act", *BASELINES)


def _add_policy_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policy", default="act", choices=POLICIES,
                        help="act (default), or a baseline of the paper: convmlp (BC-ConvMLP), vinn, bet, rt1; "
                        "--set FIELD=VALUE then sets the baseline's config fields, and byol.FIELD=VALUE the "
                        "BYOL stage's (vinn, bet)")
    parser.add_argument("--byol-dir", metavar="DIR", help="vinn, bet: the BYOL stage's folder (default "
                        "OUT/byol). Runs whose stage is the same training (one data, split, seed and BYOL "
                        "config: VINN and BeT, VINN's chunk sizes) can share one: the first trains it, the "
                        "others reuse it, a folder of other settings is refused. Give it again with --resume")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    _add_policy_arguments(parser)
    parser.add_argument("--data", help="folder of ACT-format episode_*.hdf5 files (with --resume: "
                        "default the run's own)")
    parser.add_argument("--from-hub", metavar="REPO_ID", help="instead of --data: a LeRobot dataset on the Hugging "
                        "Face Hub, ORG/NAME[@REVISION], downloaded once into the hub cache (HF_HUB_OFFLINE=1: the "
                        "cache only)")
    parser.add_argument("--out", required=True, help="run directory for config, stats, checkpoints, logs")
    parser.add_argument("--steps", type=int, help="total gradient steps (with --resume: the total to reach, "
                        "counting the steps already done); required but for vinn, which takes none (its "
                        "BYOL stage runs byol.epochs)")
    parser.add_argument("--preset", choices=sorted(set(PRESETS) | {p for b in BASELINES for p in BASELINE_PRESETS[b]}),
                        help="hyperparameter preset, required (with --resume the run's config): ACT's "
                        "paper (the paper's table; meant with ImageNet --backbone-weights), paper-original "
                        "(the model the original code trains: one effective decoder layer), cpu (small, "
                        "from scratch, for a CPU), state (no images, privileged env_state); a baseline's "
                        "cpu, paper")
    parser.add_argument("--batch-size", type=int, help="global batch size (default: the preset's)")
    parser.add_argument("--lr", type=float, help="learning rate of the transformer (default: the preset's)")
    parser.add_argument("--backbone-weights", help="local torchvision resnet18 state dict to start the "
                        "backbone from (ImageNet weights cannot be downloaded here; vinn, bet: BYOL's)")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="override an ACTConfig field, e.g. --set chunk_size=50 --set cameras=top,angle "
                        "--set image_size=240,320 (repeatable)")
    parser.add_argument("--device", default="auto", choices=DEVICES,
                        help="where to train (auto: cuda, then mps, then cpu)")
    parser.add_argument("--precision", choices=TRAIN_PRECISIONS,
                        help="auto (default): bf16 autocast where the hardware has it (CPU AMX or AVX512-BF16, "
                        "CUDA bf16), else fp32; weights stay fp32; the run stores the resolved one (--resume: "
                        "the run's)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out exactly where its last checkpoint left off")
    parser.add_argument("--val-every", type=int, default=500,
                        help="steps between validations and saves of the last checkpoint (0: never)")
    parser.add_argument("--seed", type=int, help="training seed: init, data order, dropout, CVAE noise "
                        "(default 0)")
    parser.add_argument("--split-seed", type=int, help="seed of the train/validation split of the episodes "
                        "alone (default 0), so several training seeds share one split")
    parser.add_argument("--eval-every", type=int, default=0, metavar="N",
                        help="every N steps, roll the policy out on the validation seeds (TensorBoard "
                        "val/success, success.png; 0: never)")
    parser.add_argument("--eval-episodes", type=int, metavar="K",
                        help="validation rollouts per --eval-every measurement (default 10)")
    parser.add_argument("--select", choices=SELECTIONS,
                        help="the best checkpoint: lowest validation loss (default; the paper; computed "
                        "with the CVAE's posterior z) or highest validation success (needs --eval-every)")
    parser.add_argument("--action-offset", type=int, metavar="N",
                        help="train obs[t] against action[t+N...] (default 0; 1 for data recorded the "
                        "original ALOHA way, docs/ARCHITECTURE.md 'Episodes on disk')")
    parser.add_argument("--val-fraction", type=float,
                        help="share of episodes held out for validation (default 0.2; 0: none)")
    parser.add_argument("--grad-clip", type=float, help="clip the gradient norm to this (default: no clip)")
    parser.add_argument("--memory-fraction", type=float, default=DEFAULT_MEMORY_FRACTION,
                        help="share of the available RAM the decoded images may take before frames "
                        "are read from the files instead (default %(default)s)")
    parser.add_argument("--workers", type=int, help="DataLoader worker processes (default: 0 when the "
                        "images fit in memory, else up to 8)")


def _overrides(args: argparse.Namespace) -> tuple[dict, dict]:
    """--set, --batch-size, --lr and --backbone-weights as (policy fields, BYOL stage fields)."""
    policy_class = ACTConfig if args.policy == "act" else CONFIGS[args.policy]
    policy: dict = {}
    byol: dict = {}
    for text in args.set:
        if text.startswith("byol."):
            if args.policy not in BYOL_STAGE:
                raise ValueError(f"--set {text!r}: only {' and '.join(BYOL_STAGE)} have a BYOL stage")
            key, value = parse_override(text[len("byol."):], CONFIGS["byol"])
            byol[key] = value
        else:
            key, value = parse_override(text, policy_class)
            policy[key] = value
    for key, value in (("batch_size", args.batch_size), ("lr", args.lr)):
        if value is not None:
            policy[key] = value
    if args.backbone_weights is not None:
        if args.policy == "rt1":
            raise ValueError("--backbone-weights: rt1 has no ResNet18 (its MaxViT starts from scratch)")
        (byol if args.policy in BYOL_STAGE else policy)["backbone_weights"] = args.backbone_weights
    return policy, byol


def _act_config(args: argparse.Namespace, stored) -> ACTConfig:
    overrides, _ = _overrides(args)
    if stored is not None and args.preset is None:
        return dataclasses.replace(stored.config, **overrides)  # checked against the run in train()
    return make_config(args.preset, **overrides)


def _baseline_configs(args: argparse.Namespace, stored):
    """The baseline's config and its BYOL stage's (None without one): the preset's, or on
    resume the run's, with the overrides (checked against the run in train_baseline)."""
    overrides, byol_overrides = _overrides(args)
    if stored is not None and args.preset is None:
        byol = stored.stages.get("byol")
        return (dataclasses.replace(stored.config, **overrides),
                dataclasses.replace(byol, **byol_overrides) if byol is not None else None)
    preset = args.preset
    cfg = make_baseline_config(args.policy, preset, **overrides)
    if args.policy not in BYOL_STAGE:
        return cfg, None
    # BYOL sees the policy's cameras at its image size, unless byol.FIELD says otherwise
    return cfg, make_baseline_config("byol", preset, **{"cameras": cfg.cameras, "image_size": cfg.image_size,
                                                        **byol_overrides})


def _check(args: argparse.Namespace) -> None:
    """Reject bad options before torch is imported, naming the option."""
    checks = (
        ("--steps", args.steps, args.steps is None or args.steps >= 1, "a positive integer"),
        ("--val-every", args.val_every, args.val_every >= 0, "an integer >= 0 (0: never)"),
        ("--batch-size", args.batch_size, args.batch_size is None or args.batch_size >= 1, "a positive integer"),
        ("--lr", args.lr, args.lr is None or args.lr > 0, "> 0"),
        ("--val-fraction", args.val_fraction, args.val_fraction is None or 0 <= args.val_fraction < 1,
         "in [0, 1)"),
        ("--grad-clip", args.grad_clip, args.grad_clip is None or args.grad_clip > 0, "> 0"),
        ("--memory-fraction", args.memory_fraction, 0 < args.memory_fraction <= 1, "in (0, 1]"),
        ("--workers", args.workers, args.workers is None or args.workers >= 0, "an integer >= 0"),
        ("--eval-every", args.eval_every, args.eval_every >= 0, "an integer >= 0 (0: never)"),
        ("--eval-episodes", args.eval_episodes, args.eval_episodes is None or args.eval_episodes >= 1,
         "a positive integer"),
        ("--action-offset", args.action_offset, args.action_offset is None or args.action_offset >= 0,
         "an integer >= 0"),
    )
    for option, value, ok, what in checks:
        if not ok:
            raise ValueError(f"{option} must be {what}, got {value}")
    if args.select == "success" and not args.eval_every:
        raise ValueError("--select success needs --eval-every N (success on validation rollouts)")
    if args.byol_dir is not None and args.policy not in BYOL_STAGE:
        raise ValueError(f"--byol-dir: only {' and '.join(BYOL_STAGE)} have a BYOL stage, not {args.policy}")
    if args.eval_every and args.policy != "act":
        raise ValueError(f"--eval-every: success during training is measured for ACT only, not {args.policy}")
    if args.steps is None and args.policy != "vinn":
        raise ValueError("--steps is required (the total gradient steps; only vinn takes none)")
    if args.policy != "act" and args.preset is not None and args.preset not in BASELINE_PRESETS[args.policy]:
        raise ValueError(f"--preset {args.preset}: {args.policy} has the presets "
                         f"{', '.join(sorted(BASELINE_PRESETS[args.policy]))}")
    _overrides(args)
    if args.preset is None and not args.resume:
        raise ValueError("--preset is required: paper (the paper's table, meant with ImageNet --backbone-weights), "
                         "paper-original (the original code's effective model), cpu (small, from scratch), "
                         "state (no images); a baseline: cpu or paper")
    if args.policy != "act" and (args.preset is not None or not args.resume):
        _baseline_configs(args, None)  # the values, checked by the config


def _train_config(args: argparse.Namespace, stored) -> TrainConfig:
    """The training settings: the options, on resume the run's where an option is not given."""
    from alohakit.checkpoint import CHECKPOINTS, checkpoint_path, stage_dir, train_state_path

    defaults = stored.train if stored is not None else {}

    def pick(value, key, fallback):
        return value if value is not None else defaults.get(key, fallback)

    data = pick(args.data, "data_dir", None)
    if data is None:
        raise ValueError("--data is required (the folder of episodes to train on)")
    saved = [train_state_path(args.out), *(checkpoint_path(args.out, c) for c in CHECKPOINTS),
             stage_dir(args.out, "byol")]
    if not args.resume and any(p.exists() for p in saved):
        raise ValueError(f"{args.out} already holds a run; pass --resume to continue it or choose a new --out")
    return TrainConfig(
        data_dir=data,
        steps=args.steps or 1,  # vinn takes no gradient step
        seed=pick(args.seed, "seed", 0),
        split_seed=pick(args.split_seed, "split_seed", defaults.get("seed", 0)),
        val_fraction=pick(args.val_fraction, "val_fraction", 0.2),
        val_every=args.val_every,
        val_samples=defaults.get("val_samples", TrainConfig.val_samples),
        grad_clip=pick(args.grad_clip, "grad_clip", None),
        device=args.device,
        precision=pick(args.precision, "precision", "auto" if stored is None else "fp32"),
        num_workers=args.workers,
        memory_fraction=args.memory_fraction,
        eval_every=args.eval_every,
        eval_episodes=pick(args.eval_episodes, "eval_episodes", 10),
        select=pick(args.select, "select", "loss"),
        action_offset=pick(args.action_offset, "action_offset", 0),
    )


def _data_from_hub(args: argparse.Namespace) -> None:
    """--from-hub REPO_ID: --data becomes the repository's folder in the hub cache."""
    if args.from_hub is not None:
        if args.data is not None:
            raise ValueError("give --data or --from-hub REPO_ID, not both")
        from alohakit.hub import snapshot

        args.data = str(snapshot(args.from_hub, "dataset"))


def run(args: argparse.Namespace) -> int:
    import logging

    _check(args)
    _data_from_hub(args)
    from alohakit.checkpoint import load_run

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    stored = load_run(args.out) if args.resume else None
    if stored is not None and stored.name != args.policy:
        raise ValueError(f"--resume of {args.out}: the run trained --policy {stored.name}; pass --policy "
                         f"{stored.name}")
    cfg = _train_config(args, stored)
    # Ctrl-C: training saves the last checkpoint and train state, then raises
    # KeyboardInterrupt("stopped at step N; continue with --resume") for the CLI (exit 130).
    if args.policy == "act":
        from alohakit.train import train

        act = _act_config(args, stored)
        warning = preset_warning(args.preset, act) if args.preset else None
        if warning:
            logging.getLogger("alohakit.train").warning(warning)
        probe = None
        if cfg.eval_every:
            from alohakit.protocol import success_probe

            probe = success_probe(args.out, cfg.eval_episodes)
        result = train(act, cfg, args.out, resume=args.resume, probe=probe)
    else:
        from alohakit.train_baselines import train_baseline

        policy, byol = _baseline_configs(args, stored)
        result = train_baseline(args.policy, policy, cfg, args.out, resume=args.resume, byol=byol,
                                byol_dir=args.byol_dir)
    if args.policy == "vinn":
        print(f"fitted vinn (BYOL stage, memory, k) into {args.out}: validation L1 {result.best_val:.4f}")
    else:
        print(f"trained {result.step} steps into {args.out}: {result.summary()}")
    return 0
