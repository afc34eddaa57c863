"""Configs of the paper's four baselines (BC-ConvMLP, VINN, BeT, RT-1) and of BYOL, their presets,
and saving/loading a baseline model as a safetensors state dict plus a JSON config.

As with `ACTConfig`, only the `build_*` functions read these dataclasses. Each has a `paper`
preset (the paper, Appendix, Tables IV-VII; ConvMLP has no table and follows ACT's
original CNNMLP) and a `cpu` preset sized to train in 15-30 minutes on a 2-core CPU.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from alohakit.policies.config import config_from_dict
from alohakit.robot import ACTION_DIM, STATE_DIM


@dataclass
class BaselineConfig:
    """Fields every baseline shares.

    Attributes:
        cameras: Camera names, in this order (all of one image size). Empty: no images.
        image_size: (H, W) every camera image is resized to.
        state_dim: Size of qpos (14).
        action_dim: Size of one action (14).
        lr: Learning rate (AdamW, Adam for BYOL).
        weight_decay: Weight decay.
        batch_size: Training batch size.
    """

    cameras: tuple[str, ...] = ("top",)
    image_size: tuple[int, int] = (480, 640)
    state_dim: int = STATE_DIM
    action_dim: int = ACTION_DIM
    lr: float = 1e-4
    weight_decay: float = 0.0
    batch_size: int = 8

    POSITIVE_INTS: ClassVar[tuple[str, ...]] = ()  # subclass fields that must be ints >= 1
    FRACTIONS: ClassVar[tuple[str, ...]] = ()  # subclass fields in [0, 1)
    MIN_CAMERAS: ClassVar[int] = 0

    def __post_init__(self) -> None:
        self.cameras = tuple(self.cameras)
        self.image_size = tuple(self.image_size)
        name = type(self).__name__
        if any(not isinstance(c, str) or not c for c in self.cameras) or len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"{name}.cameras must be distinct non-empty names, got {self.cameras!r}")
        if len(self.cameras) < self.MIN_CAMERAS:
            raise ValueError(f"{name} needs at least {self.MIN_CAMERAS} camera(s), got {self.cameras!r}")
        if len(self.image_size) != 2 or any(int(s) != s or s < 32 for s in self.image_size):
            raise ValueError(f"{name}.image_size must be (H, W), both >= 32, got {self.image_size!r}")
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))
        for field in ("state_dim", "action_dim", "batch_size", *self.POSITIVE_INTS):
            value = getattr(self, field)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name}.{field} must be a positive integer, got {value!r}")
        for field in self.FRACTIONS:
            if not 0.0 <= getattr(self, field) < 1.0:
                raise ValueError(f"{name}.{field} must be in [0, 1), got {getattr(self, field)!r}")
        if not self.lr > 0 or self.weight_decay < 0:
            raise ValueError(f"{name}: lr must be > 0 and weight_decay >= 0, got {self.lr!r}, {self.weight_decay!r}")
        self.validate()

    def validate(self) -> None:
        """Checks of one baseline's own fields (raise ValueError)."""

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> BaselineConfig:
        """Inverse of `to_dict`; unknown keys are an error (a typo must not pass silently)."""
        return config_from_dict(cls, data)


def _check_divides(cfg: BaselineConfig, field: str, by: str) -> None:
    if getattr(cfg, field) % getattr(cfg, by):
        raise ValueError(f"{type(cfg).__name__}.{by}={getattr(cfg, by)} must divide {field}={getattr(cfg, field)}")


@dataclass
class ConvMLPConfig(BaselineConfig):
    """BC-ConvMLP (paper Sec. VI baselines; Figure 8a for its chunked variant).

    Attributes:
        chunk_size: Actions predicted per query (1: the plain baseline; k: k*14 outputs).
        reduce_channels: Channels of the conv stack 512 -> ... that shrinks each camera's
            ResNet18 feature map before it is flattened (ACT's CNNMLP: 128, 64, 32).
        hidden_dim: Width of the MLP's hidden layers (ACT's CNNMLP: 1024).
        mlp_layers: Hidden layers of the MLP (ACT's CNNMLP: 2).
        lr_backbone: Learning rate of the ResNet18.
        backbone_weights: Optional local torchvision resnet18 state dict.
    """

    lr: float = 1e-5
    weight_decay: float = 1e-4
    chunk_size: int = 1
    reduce_channels: tuple[int, ...] = (128, 64, 32)
    hidden_dim: int = 1024
    mlp_layers: int = 2
    lr_backbone: float = 1e-5
    backbone_weights: str | None = None

    POSITIVE_INTS: ClassVar[tuple[str, ...]] = ("chunk_size", "hidden_dim", "mlp_layers")

    def validate(self) -> None:
        self.reduce_channels = tuple(self.reduce_channels)
        if not self.reduce_channels or any(not isinstance(c, int) or c < 1 for c in self.reduce_channels):
            raise ValueError(f"ConvMLPConfig.reduce_channels must be positive ints, got {self.reduce_channels!r}")
        if not self.lr_backbone > 0:
            raise ValueError(f"ConvMLPConfig.lr_backbone must be > 0, got {self.lr_backbone!r}")


@dataclass
class BYOLConfig(BaselineConfig):
    """BYOL fine-tuning of the ResNet18 that VINN and BeT use (the paper, Appendix, Table IV).

    Every camera image is one BYOL sample. Attributes:
        epochs: Passes over the training frames (paper: 100).
        momentum: The table's "momentum 0.9", read as the decay of the target network's
            moving average (byol-pytorch's moving_average_decay).
        projection_size: Size of the projector output (byol-pytorch default 256).
        projection_hidden_size: Hidden width of projector and predictor (default 4096).
        backbone_weights: Optional local torchvision resnet18 state dict to start from.
    """

    lr: float = 3e-4
    weight_decay: float = 1.5e-6
    batch_size: int = 128
    epochs: int = 100
    momentum: float = 0.9
    projection_size: int = 256
    projection_hidden_size: int = 4096
    backbone_weights: str | None = None

    POSITIVE_INTS: ClassVar[tuple[str, ...]] = ("epochs", "projection_size", "projection_hidden_size")
    FRACTIONS: ClassVar[tuple[str, ...]] = ("momentum",)
    MIN_CAMERAS: ClassVar[int] = 1


@dataclass
class VINNConfig(BaselineConfig):
    """VINN (the paper, Appendix, Table VI): k nearest training frames by BYOL features.

    Attributes:
        chunk_size: 1 averages the neighbours' actions; k averages their next k actions.
        state_weight: Weight of the normalized qpos beside the visual features in the
            retrieval distance; None: the appendix's choice, 10 without chunking, 0 with.
        k_candidates: The k values tried; `choose_k` keeps the one with the lowest
            validation loss (the appendix: "adaptively chosen").
        k: The k in use (set by `choose_k`; must be one of k_candidates).
    """

    chunk_size: int = 1
    state_weight: float | None = None
    k_candidates: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64)
    k: int = 8

    POSITIVE_INTS: ClassVar[tuple[str, ...]] = ("chunk_size", "k")
    MIN_CAMERAS: ClassVar[int] = 1

    def validate(self) -> None:
        self.k_candidates = tuple(self.k_candidates)
        if not self.k_candidates or any(not isinstance(k, int) or k < 1 for k in self.k_candidates):
            raise ValueError(f"VINNConfig.k_candidates must be positive ints, got {self.k_candidates!r}")
        if self.k not in self.k_candidates:
            raise ValueError(f"VINNConfig.k={self.k} must be one of k_candidates {self.k_candidates}")
        if self.state_weight is None:
            self.state_weight = 10.0 if self.chunk_size == 1 else 0.0
        if self.state_weight < 0:
            raise ValueError(f"VINNConfig.state_weight must be >= 0, got {self.state_weight!r}")


@dataclass
class BeTConfig(BaselineConfig):
    """Behavior Transformer (the paper, Appendix, Table V) on frozen BYOL features.

    Attributes:
        history: Observations the GPT sees (paper: 100; the original BeT 10).
        n_layers, n_heads, d_model: GPT depth, heads and width (paper: 6, 6, 768).
        dropout: GPT dropout (paper: 0.1).
        n_bins: k-means action bins (paper: 64).
        offset_loss_scale: Weight of the offset loss (paper: 1000).
        focal_gamma: Focal-loss gamma of the bin classifier (paper: 2).
        sample_bins: Sample the bin from the predicted distribution (BeT); False: argmax.
    """

    lr: float = 1e-4
    weight_decay: float = 0.1
    batch_size: int = 64
    history: int = 100
    n_layers: int = 6
    n_heads: int = 6
    d_model: int = 768
    dropout: float = 0.1
    n_bins: int = 64
    offset_loss_scale: float = 1000.0
    focal_gamma: float = 2.0
    sample_bins: bool = True

    POSITIVE_INTS: ClassVar[tuple[str, ...]] = ("history", "n_layers", "n_heads", "d_model", "n_bins")
    FRACTIONS: ClassVar[tuple[str, ...]] = ("dropout",)

    def validate(self) -> None:
        _check_divides(self, "d_model", "n_heads")
        if self.offset_loss_scale < 0 or self.focal_gamma < 0:
            raise ValueError(f"BeTConfig offset_loss_scale and focal_gamma must be >= 0, got "
                             f"{self.offset_loss_scale!r}, {self.focal_gamma!r}")


@dataclass
class RT1Config(BaselineConfig):
    """RT-1 (the paper, Appendix, Table VII) on robotic-transformer-pytorch's blocks.

    Attributes:
        history: Frames in the window (paper: 6).
        vit_dim, vit_dim_conv_stem, vit_depth: MaxViT width of the first stage, stem width
            and blocks per stage (not in the table: the library's README, 96, 64, (2,2,5,2)).
        vit_dim_head, window_size, mbconv_expansion_rate, mbconv_shrinkage_rate,
        vit_dropout: MaxViT (paper: 32, 7, 4, 0.25, 0.1).
        depth, heads, dim_head: RT-1 transformer (paper: 6, 8, 64).
        action_bins: Uniform bins per action dimension (paper: 256).
        cond_drop_prob: Chance of replacing the instruction embedding by the null one in
            training (paper: 0.2).
        num_tokens: TokenLearner tokens per image (paper: 8).
        instruction_dim: Size of the fixed learned instruction embedding that stands in for
            the language embedding (768, T5-base's width, as the library's default).
        use_qpos: Add one qpos token per frame (the original RT-1 has no proprioception).
    """

    lr: float = 1e-5
    batch_size: int = 2
    image_size: tuple[int, int] = (224, 224)
    history: int = 6
    vit_dim: int = 96
    vit_dim_conv_stem: int = 64
    vit_depth: tuple[int, ...] = (2, 2, 5, 2)
    vit_dim_head: int = 32
    window_size: int = 7
    mbconv_expansion_rate: float = 4.0
    mbconv_shrinkage_rate: float = 0.25
    vit_dropout: float = 0.1
    depth: int = 6
    heads: int = 8
    dim_head: int = 64
    action_bins: int = 256
    cond_drop_prob: float = 0.2
    num_tokens: int = 8
    instruction_dim: int = 768
    use_qpos: bool = True

    POSITIVE_INTS: ClassVar[tuple[str, ...]] = ("history", "vit_dim", "vit_dim_conv_stem", "vit_dim_head",
                                                "window_size", "depth", "heads", "dim_head", "action_bins",
                                                "num_tokens", "instruction_dim")
    FRACTIONS: ClassVar[tuple[str, ...]] = ("vit_dropout", "cond_drop_prob", "mbconv_shrinkage_rate")
    MIN_CAMERAS: ClassVar[int] = 1

    def validate(self) -> None:
        self.vit_depth = tuple(self.vit_depth)
        if not self.vit_depth or any(not isinstance(d, int) or d < 1 for d in self.vit_depth):
            raise ValueError(f"RT1Config.vit_depth must be positive ints per stage, got {self.vit_depth!r}")
        _check_divides(self, "vit_dim", "vit_dim_head")
        # stem stride 2 and one stride-2 MBConv per stage; every stage's map must tile into windows
        multiple = self.window_size * 2 ** (len(self.vit_depth) + 1)
        if any(s % multiple for s in self.image_size):
            raise ValueError(f"RT1Config.image_size {self.image_size} must be multiples of window_size * "
                             f"2^(stages+1) = {multiple} for MaxViT's windows")


CONFIGS: dict[str, type[BaselineConfig]] = {
    "convmlp": ConvMLPConfig, "byol": BYOLConfig, "vinn": VINNConfig, "bet": BeTConfig, "rt1": RT1Config,
}

# Each preset lists only what differs from the dataclass defaults (the paper's values).
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "convmlp": {
        "paper": {},
        # ACT's cpu image size; from-scratch ResNet and a short run want ACT cpu's 1e-4.
        "cpu": {"image_size": (120, 160), "hidden_dim": 512, "lr": 1e-4, "lr_backbone": 1e-4},
    },
    "byol": {
        "paper": {},
        # ~1 s a step of 2 x 32 images at 120x160 on 2 cores: 5 epochs of 20k frames is too
        # many, so a cap of 2 epochs (the trainer may cut by time) and a smaller head.
        "cpu": {"image_size": (120, 160), "batch_size": 32, "epochs": 2, "projection_hidden_size": 1024},
    },
    "vinn": {"paper": {}, "cpu": {"image_size": (120, 160)}},
    "bet": {
        "paper": {},
        # Features are precomputed once (frozen encoder), so the GPT is the whole step.
        "cpu": {"image_size": (120, 160), "n_layers": 3, "n_heads": 4, "d_model": 128},
    },
    "rt1": {
        "paper": {},
        "cpu": {"image_size": (64, 64), "vit_dim": 32, "vit_dim_conv_stem": 32, "vit_depth": (1, 1, 1),
                "vit_dim_head": 16, "window_size": 4, "depth": 2, "heads": 4, "dim_head": 32,
                "instruction_dim": 64, "lr": 1e-4, "batch_size": 8},
    },
}


def make_baseline_config(name: str, preset: str, **overrides: Any) -> BaselineConfig:
    """The config of baseline `name` ("convmlp", "byol", "vinn", "bet", "rt1") at `preset`."""
    if name not in CONFIGS:
        raise ValueError(f"unknown baseline {name!r}; choose one of {sorted(CONFIGS)}")
    if preset not in PRESETS[name]:
        raise ValueError(f"unknown {name} preset {preset!r}; choose one of {sorted(PRESETS[name])}")
    return CONFIGS[name].from_dict({**PRESETS[name][preset], **overrides})


# name -> "module:builder"; imported lazily so that configs never import the models.
BUILDERS = {
    "convmlp": "alohakit.policies.baselines.convmlp:build_convmlp",
    "vinn": "alohakit.policies.baselines.vinn:build_vinn",
    "bet": "alohakit.policies.baselines.bet:build_bet",
    "rt1": "alohakit.policies.baselines.rt1:build_rt1",
    "byol": "alohakit.policies.baselines.byol:build_byol",
}


def save_baseline(directory: str | Path, name: str, model: Any, cfg: BaselineConfig) -> None:
    """Write `model.safetensors` (the state dict) and `config.json` ({"policy", "config"})."""
    from safetensors.torch import save_model

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    # save_model: one copy of tensors shared between submodules (BYOL's encoder and its net)
    save_model(model, str(directory / "model.safetensors"))
    (directory / "config.json").write_text(json.dumps({"policy": name, "config": cfg.to_dict()}, indent=2))


def load_baseline(directory: str | Path) -> tuple[Any, BaselineConfig]:
    """Rebuild a model saved by `save_baseline` from its own config and load its weights."""
    from safetensors.torch import load_model

    directory = Path(directory)
    meta = json.loads((directory / "config.json").read_text())
    name = meta["policy"]
    cfg = CONFIGS[name].from_dict(meta["config"])
    module, builder = BUILDERS[name].split(":")
    model = getattr(importlib.import_module(module), builder)(cfg)
    load_model(model, str(directory / "model.safetensors"))
    return model, cfg
