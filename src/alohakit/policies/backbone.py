"""ResNet18 image backbone with frozen batch norm folded into the convolutions.

ACT uses torchvision's ResNet18 up to layer4 (stride 32) with frozen batch-norm statistics
(tonyzhaozh/act detr/models/backbone.py, ``FrozenBatchNorm2d``). A frozen batch norm is a
fixed per-channel affine map y = s*x + t, so conv followed by it equals one convolution
with weight W*s and bias t. We compute W*s on the fly (the conv weight still trains, so
the fold cannot be done once), which replaces a pass of multiply/add over every
activation map, the largest tensors of a step at 480x640, by a multiply over the 11M
weights. The module tree and
state_dict keys stay torchvision's, so a torchvision resnet18 state dict loads directly.
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.models import resnet18
from torchvision.models.resnet import BasicBlock
from torchvision.ops import FrozenBatchNorm2d

log = logging.getLogger(__name__)

# ImageNet statistics the torchvision weights were trained with (tonyzhaozh/act policy.py
# normalizes with the same ``transforms.Normalize``).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
BACKBONE_CHANNELS = 512  # layer4 output channels of ResNet18


def feature_size(pixels: int, dilation: bool = False) -> int:
    """Feature-map size along one axis: conv1, maxpool and layers 2-4 each halve, rounding up
    (layer4 does not with `dilation`, Backbone's stride 16)."""
    for _ in range(4 if dilation else 5):
        pixels = (pixels + 1) // 2
    return pixels


def _dilate_last_stage(layer4: nn.Sequential) -> None:
    """layer4 at stride 1 with its later 3x3 convolutions dilated by 2: DETR's DC5 (the
    ``--dilation`` of facebookresearch/detr models/backbone.py, which ACT's code keeps),
    written out for ResNet18 because torchvision's BasicBlock refuses dilation. The strided
    convolution keeps dilation 1 and every convolution after it sees the same input pixels as
    with the stride (the a trous rule), so the weights and their keys are torchvision's."""
    first = layer4[0]
    first.conv1.stride = (1, 1)
    first.downsample[0].stride = (1, 1)
    for conv in (first.conv2, *(c for block in layer4[1:] for c in (block.conv1, block.conv2))):
        conv.dilation, conv.padding = (2, 2), (2, 2)


def _conv_bn(x: torch.Tensor, conv: nn.Conv2d, bn: FrozenBatchNorm2d) -> torch.Tensor:
    """bn(conv(x)) as one convolution: weight W * s, bias t (s, t the frozen affine map)."""
    scale = bn.weight * (bn.running_var + bn.eps).rsqrt()  # (C_out,)
    shift = bn.bias - bn.running_mean * scale  # (C_out,)
    weight = conv.weight * scale[:, None, None, None]  # (C_out, C_in, kh, kw)
    return F.conv2d(x, weight, shift, conv.stride, conv.padding, conv.dilation, conv.groups)


def _block(x: torch.Tensor, block: BasicBlock) -> torch.Tensor:
    """torchvision BasicBlock.forward with each conv+bn pair folded."""
    # in-place ReLU/add: a convolution's backward never reads its output, and fresh
    # activation buffers are what costs at 480x640 (page faults on every new allocation)
    out = _conv_bn(x, block.conv1, block.bn1).relu_()
    out = _conv_bn(out, block.conv2, block.bn2)
    identity = x if block.downsample is None else _conv_bn(x, block.downsample[0], block.downsample[1])
    return out.add_(identity).relu_()


def _norm_layer(norm: str):
    """The torchvision norm_layer of a backbone_norm (ACTConfig.backbone_norm)."""
    if norm == "frozen":
        return FrozenBatchNorm2d
    if norm == "group":
        return lambda channels: nn.GroupNorm(32, channels)  # every ResNet18 width is a multiple of 32
    if norm == "batch":
        return nn.BatchNorm2d
    raise ValueError(f"backbone norm must be 'frozen', 'group' or 'batch', got {norm!r}")


class Backbone(nn.Module):
    """ResNet18 conv1..layer4 of torchvision with frozen batch norm (or, `norm`, GroupNorm or
    trainable batch norm for a backbone trained from scratch).

    Args:
        norm: "frozen" (the original), "group" or "batch" (ACTConfig.backbone_norm).
        fold_batch_norm: Run each conv+bn pair as one folded convolution (exactly the same
            function; False runs torchvision's modules as they are, kept for the equivalence
            test and for debugging). Only frozen batch norm folds: a trainable norm runs as
            torchvision's modules.
        channels_last: Run the convolutions in channels-last memory layout (faster with
            oneDNN on CPU; the same numbers up to rounding).
        dilation: layer4 dilated instead of strided (ACTConfig.backbone_dilation): features
            at stride 16, four times the tokens.
    """

    def __init__(self, fold_batch_norm: bool = True, channels_last: bool = True, norm: str = "frozen",
                 dilation: bool = False) -> None:
        super().__init__()
        body = resnet18(weights=None, norm_layer=_norm_layer(norm))
        del body.avgpool, body.fc  # features only: stop after layer4
        if dilation:
            _dilate_last_stage(body.layer4)
        self.body = body
        self.norm = norm
        self.dilation = dilation
        self.fold_batch_norm = fold_batch_norm and norm == "frozen"
        self.channels_last = channels_last
        mean = torch.tensor(IMAGENET_MEAN, dtype=torch.float64).view(1, 3, 1, 1)
        std = torch.tensor(IMAGENET_STD, dtype=torch.float64).view(1, 3, 1, 1)
        # (x / 255 - mean) / std as one multiply-add: x * scale + shift
        self.register_buffer("pixel_scale", (1.0 / (255.0 * std)).float(), persistent=False)
        self.register_buffer("pixel_shift", (-mean / std).float(), persistent=False)

    def normalize(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 (B, 3, H, W) -> float (B, 3, H, W): /255 then ImageNet mean/std."""
        if self.channels_last:
            images = images.contiguous(memory_format=torch.channels_last)  # cheap on uint8
        x = torch.addcmul(self.pixel_shift, images.float(), self.pixel_scale)
        # to the weights' dtype: a bf16 inference copy takes bf16 input (autocast casts itself)
        return x.to(self.body.conv1.weight.dtype)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Features of a batch of images.

        Args:
            images: (B, 3, H, W) uint8 RGB.

        Returns:
            (B, 512, feature_size(H, dilation), feature_size(W, dilation)) feature maps
            (channels-last layout when enabled).
        """
        return self.features(self.normalize(images))

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """The ResNet body on normalized images (B, 3, H, W) (dense, or oneDNN for inference)."""
        b = self.body
        # The stem pools before its ReLU: relu(maxpool(x)) == maxpool(relu(x)) (ReLU is monotone;
        # the pool pads with -inf), gradients included, and the ReLU and its backward then run on
        # the pooled map, a quarter of the stem's (B, 64, H/2, W/2), the step's largest activation.
        if not self.fold_batch_norm:
            x = b.relu(b.maxpool(b.bn1(b.conv1(x))))
            return b.layer4(b.layer3(b.layer2(b.layer1(x))))
        x = b.maxpool(_conv_bn(x, b.conv1, b.bn1)).relu_()
        for layer in (b.layer1, b.layer2, b.layer3, b.layer4):
            for block in layer:
                x = _block(x, block)
        return x

    def load_torchvision_weights(self, path: str | Path) -> None:
        """Load a torchvision resnet18 state dict (e.g. the ImageNet weights) from a local file.

        Accepts `torch.save` files (.pth/.pt) and .safetensors. The classifier (`fc.*`) is
        ignored; batch-norm `num_batches_tracked` entries are dropped by FrozenBatchNorm2d.

        Raises:
            ValueError: the file is missing or is not a resnet18 state dict.
        """
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"backbone weights file {path} does not exist; pass a local torchvision "
                             f"resnet18 state dict (e.g. resnet18-f37072fd.pth) or leave backbone_weights unset")
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            state = load_file(str(path))
        else:
            state = torch.load(path, map_location="cpu", weights_only=True)
        if not isinstance(state, dict):
            raise ValueError(f"{path} holds a {type(state).__name__}, not a resnet18 state dict")
        state = {k: v for k, v in state.items() if not k.startswith("fc.")}
        if self.norm == "group":  # GroupNorm keeps the affine weights, has no running statistics
            state = {k: v for k, v in state.items() if not k.endswith(("running_mean", "running_var",
                                                                       "num_batches_tracked"))}
        result = self.body.load_state_dict(state, strict=False)
        if result.missing_keys or result.unexpected_keys:
            raise ValueError(
                f"{path} is not a torchvision resnet18 state dict: missing {result.missing_keys[:5]}, "
                f"unexpected {result.unexpected_keys[:5]}"
            )
        log.info("loaded backbone weights from %s", path)


def build_backbone(weights_path: str | None, norm: str = "frozen", dilation: bool = False) -> Backbone:
    """The ACT backbone; `weights_path` (ACTConfig.backbone_weights) loads a local file;
    `norm` and `dilation` are ACTConfig.backbone_norm and backbone_dilation."""
    backbone = Backbone(norm=norm, dilation=dilation)
    if weights_path is not None:
        backbone.load_torchvision_weights(weights_path)
    return backbone
