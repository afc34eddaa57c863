"""ACT configuration: one typed dataclass, its presets, and JSON round trips.

Only builders (`build_act`, `build_backbone`, ...) read an `ACTConfig`; the modules they
build take plain arguments. A run directory stores `ACTConfig.to_dict()` in its
config.json, so a checkpoint is always rebuilt with its own architecture (nanoGPT habit).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass
from typing import Any

from alohakit.robot import ACTION_DIM, STATE_DIM

DECODER_OUTPUT_LAYERS = ("last", "first")

#: Normalization layers of the ResNet18 backbone (ACTConfig.backbone_norm).
BACKBONE_NORMS = ("frozen", "group", "batch")

#: Arithmetic precisions of training (bf16 autocast) and inference (bf16 weights).
PRECISIONS = ("fp32", "bf16")


@dataclass
class ACTConfig:
    """Hyperparameters of the ACT policy (Zhao et al. 2023, Section IV and the appendix's
    hyperparameter table; tonyzhaozh/act imitate_episodes.py for the values the paper
    leaves out).

    The defaults are the paper's table (the `paper` preset) with the sim's `top` camera.

    Attributes:
        cameras: Camera names fed to the backbone, in this order. Empty for a state-only
            policy. All cameras must have the same image size.
        image_size: (H, W) of every camera image, pixels.
        state_dim: Size of qpos (14 for ALOHA: 2 arms x (6 joints + gripper)).
        action_dim: Size of one action (14, the same layout as qpos).
        env_state_dim: Size of the privileged env_state vector given to the model as one
            extra encoder token (the `state` preset); 0 disables it. Sim object poses:
            7 for transfer cube, 14 for insertion (tonyzhaozh/act sim_env.py,
            ``get_env_state``).
        chunk_size: k, the number of future actions predicted per query (paper: 100).
        d_model: Transformer hidden size (paper: 512).
        n_heads: Attention heads (paper: 8); must divide d_model.
        dim_feedforward: Hidden size of the feed-forward blocks (paper: 3200).
        enc_layers: Layers of the policy's transformer encoder (paper: 4).
        dec_layers: Layers of the transformer decoder (paper: 7).
        vae_enc_layers: Layers of the CVAE encoder (the original code: 4, as enc_layers).
        pre_norm: LayerNorm before each sub-block (True) or after (False, the original).
        dropout: Dropout probability in every transformer layer (paper: 0.1).
        latent_dim: Size of the CVAE latent z (paper: 32).
        use_vae: Train with the CVAE encoder and the KL term. False is the paper's
            "no CVAE" ablation: z is always 0 and the loss is L1 only.
        kl_weight: beta, the weight of the KL term (paper: 10).
        decoder_output_layer: Which decoder layer feeds the action head. "last" is the
            correct model; "first" reproduces the original code, which builds dec_layers
            layers but reads the first one's output, so layers 2.. get no gradient
            (tonyzhaozh/act detr/models/detr_vae.py takes ``hs[0]`` of the decoder's
            stacked outputs; LeRobot's lerobot/policies/act/configuration_act.py documents
            it at ``n_decoder_layers``).
        backbone_norm: The backbone's normalization layers. "frozen" (the original's
            FrozenBatchNorm2d: fixed statistics, meant for ImageNet weights; from scratch
            they stay at mean 0, std 1); "group" (GroupNorm, 32 groups, trainable affine,
            no batch statistics); "batch" (trainable BatchNorm2d with running statistics,
            which DDP then broadcasts). From scratch, trainable batch norm trained better
            than frozen on both sim tasks (experiments/backbone_norm_cpu.toml and
            insertion_push_cpu.toml, results in the README), so the cpu preset uses it;
            the paper presets keep frozen for ImageNet weights.
        backbone_dilation: layer4 dilated instead of strided, so the image features come at
            stride 16 instead of 32 (DETR's DC5, its ``--dilation``; LeRobot's
            ``replace_final_stride_with_dilation``): four times the image tokens, for small
            images (the cpu preset's 120x160 gives 4x5 tokens, 8x10 with it). The original
            keeps the stride.
        backbone_weights: Optional path to a local torchvision resnet18 state dict
            (.pth/.pt or .safetensors). None trains the backbone from scratch (the
            original starts from torchvision's ImageNet weights, which cannot be
            downloaded here).
        lr: AdamW learning rate of the transformer and heads (paper: 1e-5).
        lr_backbone: AdamW learning rate of the ResNet18 backbone (original: 1e-5).
        weight_decay: AdamW weight decay (original: 1e-4).
        batch_size: Training batch size (paper: 8).
    """

    cameras: tuple[str, ...] = ("top",)
    image_size: tuple[int, int] = (480, 640)
    state_dim: int = STATE_DIM
    action_dim: int = ACTION_DIM
    env_state_dim: int = 0
    chunk_size: int = 100
    d_model: int = 512
    n_heads: int = 8
    dim_feedforward: int = 3200
    enc_layers: int = 4
    dec_layers: int = 7
    vae_enc_layers: int = 4
    pre_norm: bool = False
    dropout: float = 0.1
    latent_dim: int = 32
    use_vae: bool = True
    kl_weight: float = 10.0
    decoder_output_layer: str = "last"
    backbone_norm: str = "frozen"
    backbone_dilation: bool = False
    backbone_weights: str | None = None
    lr: float = 1e-5
    lr_backbone: float = 1e-5
    weight_decay: float = 1e-4
    batch_size: int = 8

    def __post_init__(self) -> None:
        # JSON gives lists; keep the tuple types so configs compare equal after a round trip.
        self.cameras = tuple(self.cameras)
        self.image_size = tuple(self.image_size)
        for name in self.cameras:
            if not isinstance(name, str) or not name:
                raise ValueError(f"ACTConfig.cameras must be non-empty strings, got {self.cameras!r}")
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"ACTConfig.cameras has duplicates: {self.cameras!r}; list each camera once")
        if len(self.image_size) != 2 or any(int(s) != s or s < 32 for s in self.image_size):
            raise ValueError(
                f"ACTConfig.image_size must be (H, W) with both >= 32 (the backbone has stride 32), "
                f"got {self.image_size!r}"
            )
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))
        positive = ("state_dim", "action_dim", "chunk_size", "d_model", "n_heads", "dim_feedforward",
                    "enc_layers", "dec_layers", "vae_enc_layers", "latent_dim", "batch_size")
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"ACTConfig.{name} must be a positive integer, got {value!r}")
        if not isinstance(self.env_state_dim, int) or self.env_state_dim < 0:
            raise ValueError(f"ACTConfig.env_state_dim must be an integer >= 0, got {self.env_state_dim!r}")
        if self.d_model % self.n_heads:
            raise ValueError(
                f"ACTConfig.n_heads={self.n_heads} must divide d_model={self.d_model}; "
                f"pick e.g. n_heads=8 with d_model a multiple of 8"
            )
        if self.d_model % 2:
            raise ValueError(
                f"ACTConfig.d_model must be even for the 2-D sine position embedding, got {self.d_model}"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"ACTConfig.dropout must be in [0, 1), got {self.dropout!r}")
        if self.kl_weight < 0:
            raise ValueError(f"ACTConfig.kl_weight must be >= 0, got {self.kl_weight!r}")
        if self.decoder_output_layer not in DECODER_OUTPUT_LAYERS:
            raise ValueError(
                f"ACTConfig.decoder_output_layer must be one of {DECODER_OUTPUT_LAYERS}, "
                f"got {self.decoder_output_layer!r}"
            )
        if self.backbone_norm not in BACKBONE_NORMS:
            raise ValueError(f"ACTConfig.backbone_norm must be one of {BACKBONE_NORMS}, got {self.backbone_norm!r}")
        for name in ("lr", "lr_backbone"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ACTConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if self.weight_decay < 0:
            raise ValueError(f"ACTConfig.weight_decay must be >= 0, got {self.weight_decay!r}")
        for name in ("pre_norm", "use_vae"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"ACTConfig.{name} must be true or false, got {getattr(self, name)!r}")
        if self.backbone_weights is not None and not isinstance(self.backbone_weights, str):
            raise ValueError(f"ACTConfig.backbone_weights must be a file path or None, got {self.backbone_weights!r}")
        if self.backbone_weights is not None and not self.cameras:
            raise ValueError(
                f"ACTConfig.backbone_weights={self.backbone_weights!r} given but cameras is empty; "
                f"a state-only policy has no backbone"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict (tuples become lists)."""
        out = dataclasses.asdict(self)
        out["cameras"] = list(self.cameras)
        out["image_size"] = list(self.image_size)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ACTConfig:
        """Inverse of `to_dict`; rejects unknown keys (a typo must not pass silently)."""
        return config_from_dict(cls, data)


def config_from_dict(cls: type, data: dict[str, Any]):
    """A config dataclass from its JSON dict; unknown keys are an error, so a typo in a run's
    config.json cannot pass silently (the dataclass's own checks run as usual)."""
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields {unknown}; valid fields: {sorted(known)}")
    return cls(**data)


# Each preset lists only what differs from the dataclass defaults (the paper's table).
PRESETS: dict[str, dict[str, Any]] = {
    # The paper's hyperparameter table; the paper's real rig has 4 cameras, the sim uses top.
    # Meant with ImageNet backbone weights (--backbone-weights): without them the frozen
    # batch norm never normalizes (preset_warning).
    "paper": {},
    # The model the original code actually trains: it builds 7 decoder layers but reads the
    # first one's output (decoder_output_layer, tonyzhaozh/act detr/models/detr_vae.py
    # ``hs[0]``), so one layer is the same function (LeRobot's n_decoder_layers=1 default);
    # --set dec_layers=7 --set decoder_output_layer=first keeps the original's state-dict
    # layout. The paper's lr 1e-5 and frozen batch norm, meant with ImageNet weights.
    "paper-original": {"dec_layers": 1},
    # Small enough to train on a 2-core CPU in minutes rather than days: quarter-size
    # images, half the width, fewer layers. benchmarks/bench_act_speed.py measures its step
    # time and benchmarks/bench_learning.py (preset cpu) the success it reaches.
    "cpu": {
        "image_size": (120, 160),
        "d_model": 256,
        "dim_feedforward": 1024,
        "enc_layers": 2,
        "dec_layers": 1,
        "vae_enc_layers": 2,
        # The paper's 1e-5 fine-tunes an ImageNet backbone; here the ResNet starts from
        # scratch (no weights can be downloaded) and has an hour, not a day: 1e-4 for both
        # groups, the rate the state preset and the bf16 loss-curve check train at.
        "lr": 1e-4,
        "lr_backbone": 1e-4,
        # From scratch the frozen batch norm is the identity; trainable batch norm learned
        # better on Transfer Cube and Insertion (README: backbone_norm_cpu.toml, the Insertion cells).
        "backbone_norm": "batch",
    },
    # No images: qpos plus the privileged env_state as tokens, for fast checks of the
    # chunking, CVAE and ensembling machinery. env_state_dim 7 is the transfer-cube box
    # pose; the trainer overrides it from the dataset (insertion: 14).
    "state": {
        "cameras": (),
        "env_state_dim": 7,
        "d_model": 256,
        "dim_feedforward": 1024,
        "enc_layers": 2,
        "dec_layers": 2,
        "vae_enc_layers": 2,
        # No image backbone to protect and a small model: 1e-4 makes the few-minute
        # machinery checks converge; the paper's 1e-5 is kept for the image presets.
        "lr": 1e-4,
        "batch_size": 32,
    },
}


#: Presets meant to start from ImageNet backbone weights (preset_warning).
IMAGENET_PRESETS = ("paper", "paper-original")


def preset_warning(preset: str, cfg: ACTConfig) -> str | None:
    """A warning for a preset used in a way it was not meant for, else None: the paper's
    presets without backbone weights train a from-scratch ResNet at the fine-tuning rate
    1e-5 behind frozen batch norm that normalizes nothing."""
    if preset in IMAGENET_PRESETS and cfg.cameras and cfg.backbone_weights is None:
        return (f"preset {preset} is meant to start from ImageNet weights (--backbone-weights FILE, "
                f"torchvision's resnet18-f37072fd.pth); without them the ResNet trains from scratch at "
                f"lr_backbone {cfg.lr_backbone:g} with backbone_norm={cfg.backbone_norm}: expect far "
                f"lower success than the paper (for a from-scratch backbone consider --set "
                f"backbone_norm=batch or the cpu preset)")
    return None


def make_config(preset: str, **overrides: Any) -> ACTConfig:
    """Build the config of a preset, with field overrides (e.g. from the command line).

    Args:
        preset: One of `PRESETS` ("paper", "paper-original", "cpu", "state").
        **overrides: ACTConfig fields to replace.

    Raises:
        ValueError: unknown preset or field, or an invalid value.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown ACT preset {preset!r}; choose one of {sorted(PRESETS)}")
    return ACTConfig.from_dict({**PRESETS[preset], **overrides})


_TRUE, _FALSE = {"true", "1", "yes", "on"}, {"false", "0", "no", "off"}


def parse_override(text: str, cls: type = ACTConfig) -> tuple[str, Any]:
    """The text of a ``--set FIELD=VALUE`` option -> (field, value of the field's type).

    `cls` is the config dataclass whose fields are meant (ACTConfig; a baseline's config).

    The value is coerced from the field's annotation: ``tuple[str, ...]`` from a
    comma-separated list, ``tuple[int, int]`` from ``240,320`` or ``240x320``, ``bool`` from
    true/false (1/0, yes/no, on/off), ``X | None`` from ``none`` or nothing.

    Raises:
        ValueError: unknown field (listing the valid ones) or a value of the wrong type,
            naming the field and its type.
    """
    fields = {f.name for f in dataclasses.fields(cls)}
    hints = {k: v for k, v in typing.get_type_hints(cls).items() if k in fields}
    name, sep, raw = text.partition("=")
    name = name.strip()
    if not sep or name not in hints:
        raise ValueError(f"--set {text!r}: expected FIELD=VALUE with FIELD one of {sorted(hints)}")
    hint = hints[name]
    try:
        return name, _coerce(hint, raw)
    except ValueError as e:
        raise ValueError(f"--set {text!r}: {name} is {_type_name(hint)}: {e}") from e


def _type_name(hint: Any) -> str:
    return hint.__name__ if isinstance(hint, type) else str(hint)


def _coerce(hint: Any, raw: str) -> Any:
    """``raw`` as a value of the type ``hint`` (one of the types ACTConfig's fields have)."""
    args = typing.get_args(hint)
    if typing.get_origin(hint) is tuple:
        if args[0] is int:
            return tuple(int(x) for x in raw.replace("x", ",").split(","))
        return tuple(x.strip() for x in raw.split(",") if x.strip())
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in args:
        if raw.lower() in ("", "none"):
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _coerce(inner, raw)
    if hint is bool:
        if raw.lower() not in _TRUE | _FALSE:
            raise ValueError(f"{raw!r} is not true/false")
        return raw.lower() in _TRUE
    if hint in (int, float):
        return hint(raw)
    return raw
