"""BC-ConvMLP: ResNet18 features of the current images and qpos, an MLP to the action(s).

The paper's simplest baseline (Sec. VI): the current camera images go through the shared
ResNet18 (all cameras as one batch, as ACT), a small conv stack shrinks each feature map
(ACT's original CNNMLP: 512 -> 128 -> 64 -> 32 channels), the flattened maps of all cameras
are concatenated with qpos, and an MLP predicts chunk_size x 14 outputs (chunk_size 1: one
action; k: the chunked variant of the paper's Figure 8a).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from alohakit.policies.backbone import BACKBONE_CHANNELS, build_backbone, feature_size
from alohakit.policies.baselines.configs import ConvMLPConfig
from alohakit.policies.baselines.history import ChunkPolicy


def reducer(channels: tuple[int, ...]) -> nn.Sequential:
    """3x3 conv + ReLU stack 512 -> channels[0] -> ... -> channels[-1] (no ReLU after the last)."""
    layers: list[nn.Module] = []
    widths = (BACKBONE_CHANNELS, *channels)
    for c_in, c_out in zip(widths[:-1], widths[1:]):
        layers += [nn.Conv2d(c_in, c_out, 3, padding=1), nn.ReLU()]
    return nn.Sequential(*layers[:-1])


def mlp(d_in: int, hidden: int, layers: int, d_out: int) -> nn.Sequential:
    """Linear-ReLU x `layers`, then a linear output layer."""
    blocks: list[nn.Module] = []
    for i in range(layers):
        blocks += [nn.Linear(d_in if i == 0 else hidden, hidden), nn.ReLU()]
    return nn.Sequential(*blocks, nn.Linear(hidden, d_out))


class ConvMLP(nn.Module):
    """The BC-ConvMLP model; `build_convmlp(cfg)` is the way to make one.

    Args:
        backbone: The shared ResNet18, or None without cameras.
        reduce: Conv stack applied to each camera's feature map (None without cameras).
        head: MLP from [image features, qpos] to chunk_size * action_dim.
        n_cameras, image_size, chunk_size, action_dim: Shapes the inputs/outputs must have.
    """

    def __init__(self, backbone: nn.Module | None, reduce: nn.Module | None, head: nn.Module, n_cameras: int,
                 image_size: tuple[int, int], chunk_size: int, action_dim: int) -> None:
        super().__init__()
        self.backbone = backbone
        self.reduce = reduce
        self.head = head
        self.n_cameras = n_cameras
        self.image_size = image_size
        self.chunk_size = chunk_size
        self.action_dim = action_dim

    def image_features(self, images: torch.Tensor) -> torch.Tensor:
        """images (B, N, 3, H, W) uint8 -> (B, N*C*h*w), all cameras in one backbone pass."""
        b, n = images.shape[:2]
        if n != self.n_cameras or tuple(images.shape[2:]) != (3, *self.image_size):
            raise ValueError(f"ConvMLP expects images (B, {self.n_cameras}, 3, {self.image_size[0]}, "
                             f"{self.image_size[1]}), got {tuple(images.shape)}")
        maps = self.reduce(self.backbone(images.flatten(0, 1)))  # (B*N, C, h, w)
        return maps.reshape(b, -1)

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """batch "qpos" (B, S) normalized, "images" (B, N, 3, H, W) uint8 -> {"action": (B, k, A)}."""
        qpos = batch["qpos"]
        parts = [qpos]
        if self.backbone is not None:
            parts.insert(0, self.image_features(batch["images"]))
        out = self.head(torch.cat(parts, dim=1))  # (B, k*A)
        return {"action": out.reshape(qpos.shape[0], self.chunk_size, self.action_dim)}

    def param_groups(self, lr: float, lr_backbone: float, weight_decay: float) -> list[dict[str, Any]]:
        """AdamW groups: the backbone at its own rate, as ACT."""
        backbone = set() if self.backbone is None else {id(p) for p in self.backbone.parameters()}
        rest = [p for p in self.parameters() if id(p) not in backbone]
        groups = [{"params": rest, "lr": lr, "weight_decay": weight_decay}]
        if backbone:
            groups.append({"params": list(self.backbone.parameters()), "lr": lr_backbone,
                           "weight_decay": weight_decay})
        return groups


def build_convmlp(cfg: ConvMLPConfig) -> ConvMLP:
    """The BC-ConvMLP model of `cfg` (the only reader of ConvMLPConfig for it)."""
    n = len(cfg.cameras)
    backbone = build_backbone(cfg.backbone_weights) if n else None
    reduce = reducer(cfg.reduce_channels) if n else None
    fh, fw = feature_size(cfg.image_size[0]), feature_size(cfg.image_size[1])
    d_in = n * cfg.reduce_channels[-1] * fh * fw + cfg.state_dim
    head = mlp(d_in, cfg.hidden_dim, cfg.mlp_layers, cfg.chunk_size * cfg.action_dim)
    return ConvMLP(backbone, reduce, head, n, cfg.image_size, cfg.chunk_size, cfg.action_dim)


def masked_l1(pred: torch.Tensor, target: torch.Tensor, is_pad: torch.Tensor) -> torch.Tensor:
    """Mean |pred - target| over (B, k, A), padded steps counting as 0 (as ACT's L1)."""
    # where, not a product: a padded target holding inf/nan must not leak into the loss
    return torch.where(is_pad[..., None], 0.0, (pred.float() - target).abs()).mean()


def chunk_l1_loss(out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor],
                  cfg: Any) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """L1 between the k = cfg.chunk_size predicted actions and batch["action"][:, :k] (the
    batch's chunk may be longer); logs "l1", "loss". BC-ConvMLP's loss, and VINN's for choosing k."""
    k = cfg.chunk_size
    if batch["action"].shape[1] < k:
        raise ValueError(f"chunk_size {k} needs batches with at least {k} actions, got "
                         f"{batch['action'].shape[1]}")
    l1 = masked_l1(out["action"], batch["action"][:, :k], batch["is_pad"][:, :k])
    return l1, {"l1": l1.detach(), "loss": l1.detach()}


convmlp_loss = chunk_l1_loss  # the trainer's `<name>_loss`


class ConvMLPPolicy(ChunkPolicy):
    """BC-ConvMLP behind the `Policy` interface: one query a step (chunk_size 1), or chunks run
    open loop / temporally ensembled (`ChunkPolicy`'s arguments)."""
