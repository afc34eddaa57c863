"""The frozen visual encoder of VINN and BeT: our ResNet18, pooled, fine-tuned with BYOL.

The paper's VINN and BeT baselines (Sec. VI) use a ResNet fine-tuned on the demonstration
images with BYOL (the paper, Appendix, Table IV). BYOL itself comes from byol-pytorch;
this module only puts our `Backbone` (global-average-pooled, 512-d per image) into it,
feeds it every camera image of a training batch, and gives the trainer the usual
`build_byol(cfg)` / `byol_loss(model(batch), batch, cfg)` pair.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import torch
import torchvision.transforms as T
from torch import nn

from alohakit.policies.backbone import BACKBONE_CHANNELS, IMAGENET_MEAN, IMAGENET_STD, Backbone, build_backbone
from alohakit.policies.baselines.configs import BYOLConfig

FEATURE_DIM = BACKBONE_CHANNELS  # 512 features per camera image


class PooledResNet(nn.Module):
    """ImageNet-normalized float images (B, 3, H, W) -> (B, 512) pooled ResNet18 features."""

    def __init__(self, backbone: Backbone) -> None:
        super().__init__()
        self.backbone = backbone

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.backbone.features(x).mean(dim=(2, 3))  # (B, 512)


class ImageEncoder(nn.Module):
    """All cameras of a sample through the shared ResNet18 in one batch, pooled and concatenated.

    Args:
        n_cameras: N, images per sample (0: no images, features of size 0).
        weights_path: Optional local torchvision resnet18 state dict.
    """

    def __init__(self, n_cameras: int, weights_path: str | None = None) -> None:
        super().__init__()
        self.n_cameras = n_cameras
        self.net = PooledResNet(build_backbone(weights_path)) if n_cameras else None
        self.feature_dim = n_cameras * FEATURE_DIM

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """images (B, N, 3, H, W) uint8 -> (B, N*512) float."""
        b, n = images.shape[:2]
        if n != self.n_cameras:
            raise ValueError(f"the encoder was built for {self.n_cameras} cameras, got images {tuple(images.shape)}")
        if self.net is None:
            return images.new_zeros(b, 0, dtype=torch.float32)
        x = self.net.backbone.normalize(images.flatten(0, 1))  # (B*N, 3, H, W)
        return self.net(x).reshape(b, n * FEATURE_DIM)

    @torch.no_grad()
    def encode_dataset(self, dataset: Any, batch_size: int = 64) -> np.ndarray:
        """(len(dataset), N*512) float32 features of every frame of a `ChunkDataset`, in flat order."""
        was_training = self.training
        self.eval()
        out = [self(dataset.__getitems__(range(s, min(s + batch_size, len(dataset))))["images"]).numpy()
               for s in range(0, len(dataset), batch_size)]
        self.train(was_training)
        return np.concatenate(out).astype(np.float32)


def augmentation(image_size: tuple[int, int]) -> nn.Module:
    """byol-pytorch's default SimCLR augmentation, cropping to (H, W) instead of a square."""
    from byol_pytorch.byol_pytorch import RandomApply

    return nn.Sequential(
        RandomApply(T.ColorJitter(0.8, 0.8, 0.8, 0.2), p=0.3),
        T.RandomGrayscale(p=0.2),
        T.RandomHorizontalFlip(),
        RandomApply(T.GaussianBlur((3, 3), (1.0, 2.0)), p=0.2),
        T.RandomResizedCrop(image_size, antialias=True),
        T.Normalize(mean=torch.tensor(IMAGENET_MEAN), std=torch.tensor(IMAGENET_STD)),
    )


class BYOLPretrainer(nn.Module):
    """An `ImageEncoder` inside byol-pytorch's BYOL; `encoder` is what VINN and BeT load.

    Train with `byol_loss(model(batch), batch, cfg)` and call `model.update_moving_average()`
    after every optimizer step (the target network's EMA).
    """

    def __init__(self, encoder: ImageEncoder, image_size: tuple[int, int], projection_size: int,
                 projection_hidden_size: int, momentum: float) -> None:
        super().__init__()
        from byol_pytorch import BYOL

        self.encoder = encoder
        self.byol = BYOL(
            encoder.net,
            image_size=image_size[0],  # only the size of byol-pytorch's mock batch; the crop is (H, W)
            hidden_layer=-1,  # the pooled features are the representation
            projection_size=projection_size,
            projection_hidden_size=projection_hidden_size,
            augment_fn=augmentation(image_size),
            moving_average_decay=momentum,
            use_simplicial_embeddings=False,  # plain BYOL, as VINN
        )

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """batch["images"] (B, N, 3, H, W) uint8 -> {"loss": scalar}; each image is one sample.

        In eval mode (the trainer's validation loss) the loss is still BYOL's: its projector
        and predictor normalize by the batch's statistics, as in training. With their running
        statistics it is another quantity, far from the training loss on held-out frames of
        a trained stage; VINN and BeT use only the encoder, whose features do not depend on
        the mode."""
        images = batch["images"].flatten(0, 1).float() / 255.0  # (B*N, 3, H, W) in [0, 1]
        with contextlib.nullcontext() if self.training else batch_statistics(self.byol):
            return {"loss": self.byol(images)}

    def update_moving_average(self) -> None:
        """Move the target network towards the online one (after each optimizer step)."""
        self.byol.update_moving_average()

    def param_groups(self) -> list[dict[str, Any]]:
        """All trainable parameters (the target network has none) for Adam."""
        return [{"params": [p for p in self.parameters() if p.requires_grad]}]


@contextlib.contextmanager
def batch_statistics(module: nn.Module) -> Iterator[None]:
    """Within: `module`'s batch norm layers normalize by each batch's statistics, as in
    training, and leave their stored running statistics as they were."""
    norms = [m for m in module.modules()
             if isinstance(m, nn.modules.batchnorm._BatchNorm) and m.track_running_stats]
    saved = [(m.training, m.momentum, m.num_batches_tracked.clone()) for m in norms]
    for m in norms:
        m.train()
        m.momentum = 0.0  # running = (1 - 0) * running + 0 * batch: unchanged
    try:
        yield
    finally:
        for m, (training, momentum, tracked) in zip(norms, saved):
            m.train(training)
            m.momentum = momentum
            m.num_batches_tracked.copy_(tracked)


def build_byol(cfg: BYOLConfig) -> BYOLPretrainer:
    """The BYOL pretrainer of `cfg` (the only reader of BYOLConfig)."""
    encoder = ImageEncoder(len(cfg.cameras), cfg.backbone_weights)
    return BYOLPretrainer(encoder, cfg.image_size, cfg.projection_size, cfg.projection_hidden_size, cfg.momentum)


def byol_loss(out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor],
              cfg: BYOLConfig) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """BYOL's symmetric cosine loss (computed in the forward pass); logs {"loss"}."""
    return out["loss"], {"loss": out["loss"].detach()}


def byol_optimizer(model: BYOLPretrainer, cfg: BYOLConfig) -> torch.optim.Optimizer:
    """Adam with the table's learning rate and weight decay (the paper, Appendix, Table IV)."""
    return torch.optim.Adam(model.param_groups(), lr=cfg.lr, weight_decay=cfg.weight_decay)


def frozen(encoder: ImageEncoder) -> ImageEncoder:
    """Freeze an encoder in place (eval mode, no gradients) and return it."""
    encoder.eval()
    for p in encoder.parameters():
        p.requires_grad_(False)
    return encoder


def check_cameras(cameras: Sequence[str], images: torch.Tensor) -> None:
    """Raise when a batch's camera count differs from the config's."""
    if images.shape[1] != len(cameras):
        raise ValueError(f"the config has cameras {tuple(cameras)} but the batch holds {images.shape[1]} images")
