"""The CPU inference compiler of ACTPolicy: a frozen, eval-mode copy of a trained ACT
built once for fast batch-1 calls.

Frozen batch norm is folded into the convolutions once (training folds on the fly because
the weights change), the backbone runs on oneDNN tensors with its weights reordered once,
the CVAE encoder is dropped (z = 0 at inference, Zhao et al. 2023, Section IV-B), and with
precision "bf16" the weights are stored in bf16 so no call re-casts them; on a CPU the bf16
linear layers keep oneDNN-packed weights. The copy gives the training model's numbers up
to rounding (tests/policies/test_act_policy.py, test_backbone.py).
"""

from __future__ import annotations

import copy
import logging
import warnings

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from alohakit.policies.act import ACT
from alohakit.policies.backbone import Backbone

with warnings.catch_warnings():
    # torch.utils.mkldnn defines its modules with torch.jit.script_method, deprecated in
    # recent torch (a FutureWarning at import), but it is still the only eager way to
    # keep oneDNN-reordered conv weights
    warnings.simplefilter("ignore", FutureWarning)
    from torch.utils.mkldnn import to_mkldnn

log = logging.getLogger(__name__)


def fold_backbone(backbone: Backbone) -> Backbone:
    """Inference copy of a backbone: each conv+frozen-bn pair replaced by one conv with bias."""
    folded = copy.deepcopy(backbone).eval()  # fuse_conv_bn_eval insists on eval mode
    body = folded.body
    body.conv1, body.bn1 = fuse_conv_bn_eval(body.conv1, body.bn1), nn.Identity()
    for layer in (body.layer1, body.layer2, body.layer3, body.layer4):
        for block in layer:
            block.conv1, block.bn1 = fuse_conv_bn_eval(block.conv1, block.bn1), nn.Identity()
            block.conv2, block.bn2 = fuse_conv_bn_eval(block.conv2, block.bn2), nn.Identity()
            if block.downsample is not None:
                block.downsample[0] = fuse_conv_bn_eval(block.downsample[0], block.downsample[1])
                block.downsample[1] = nn.Identity()
    folded.fold_batch_norm = False  # the modules themselves now hold the folded weights
    return folded


class OneDNNBackbone(nn.Module):
    """Inference-only backbone on oneDNN tensors with weights reordered once.

    In eager mode each CPU convolution reorders its weights to oneDNN's blocked layout on
    every call; converted modules keep them in that layout, so a batch-1 call skips the
    reorders (benchmarks/bench_act_speed.py measures the difference).
    """

    def __init__(self, folded: Backbone, dtype: torch.dtype) -> None:
        super().__init__()
        folded.body = to_mkldnn(folded.body, dtype)
        self.inner = folded
        self.dtype = dtype

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) uint8 -> (B, 512, h, w) dense features in `dtype`."""
        x = self.inner.normalize(images).to_mkldnn(self.dtype)
        return self.inner.features(x).to_dense()


class PackedLinear(nn.Module):
    """Inference-only bf16 linear layer with its weight reordered once for oneDNN.

    F.linear repacks the weight matrix on every call; at ACT's batch-1 sizes the packed
    kernel gives the same numbers in less CPU time (benchmarks/bench_act_speed.py). It uses
    torch.ops.mkldnn, the ops torch's own inductor freezing emits; `pack_linears` checks
    they exist and agree with F.linear.
    """

    def __init__(self, linear: nn.Linear) -> None:
        super().__init__()
        self.register_buffer("weight", torch.ops.mkldnn._reorder_linear_weight(linear.weight.detach()))
        self.register_buffer("bias", None if linear.bias is None else linear.bias.detach())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.ops.mkldnn._linear_pointwise(x, self.weight, self.bias, "none", [], "")


def pack_linears(model: nn.Module) -> None:
    """Replace every bf16 nn.Linear of `model` by a PackedLinear, in place, when torch can."""
    probe = nn.Linear(64, 32).to(torch.bfloat16)
    x = torch.randn(3, 64, dtype=torch.bfloat16)
    try:
        agrees = torch.equal(PackedLinear(probe)(x), F.linear(x, probe.weight, probe.bias))
    except (AttributeError, RuntimeError) as err:  # a torch build without these oneDNN ops
        log.info("keeping unpacked linear layers: %s", err)
        return
    if not agrees:
        log.info("keeping unpacked linear layers: packed results differ on this torch build")
        return
    for parent in list(model.modules()):
        for name, child in parent.named_children():
            if type(child) is nn.Linear and child.weight.dtype == torch.bfloat16:
                setattr(parent, name, PackedLinear(child))


def inference_model(model: ACT, device: str, precision: str) -> ACT:
    """A frozen eval-mode copy of `model` for fast batch-1 inference on `device`."""
    model = copy.deepcopy(model).eval()
    dtype = torch.bfloat16 if precision == "bf16" else torch.float32
    if model.vae_encoder is not None:
        model.vae_encoder = None  # z = 0 at inference: the CVAE encoder is never run
    foldable = model.backbone is not None and model.backbone.norm != "group"  # GroupNorm has no fixed affine map
    if foldable:
        model.backbone = fold_backbone(model.backbone)  # in fp32, before any cast
    model = model.to(dtype)
    for p in model.parameters():
        p.requires_grad_(False)
    if model.backbone is not None:
        # the uint8 -> float normalization runs in fp32; the body casts its input
        model.backbone.pixel_scale = model.backbone.pixel_scale.float()
        model.backbone.pixel_shift = model.backbone.pixel_shift.float()
        model.backbone.channels_last = False  # oneDNN tensors carry their own layout
        if foldable and torch.device(device).type == "cpu" and onednn_supports(dtype):
            model.backbone = OneDNNBackbone(model.backbone, dtype)
    model = model.to(device)
    if precision == "bf16" and torch.device(device).type == "cpu" and onednn_supports(dtype):
        pack_linears(model)
    return model


def onednn_supports(dtype: torch.dtype) -> bool:
    """Whether oneDNN's kernels run `dtype` on this CPU: its bf16 path needs AVX512 (BW, VL,
    DQ) or AVX-NE-CONVERT, and on an AVX2-only CPU its bf16 weight reorder raises; there the
    model stays in plain PyTorch modules, which compute bf16 without it."""
    if not torch.backends.mkldnn.is_available():
        return False
    return dtype != torch.bfloat16 or bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
