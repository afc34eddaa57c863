"""Dropout with a cheaper mask, for CPU training speed.

Mask generation is a visible share of an ACT training step on a CPU: `bernoulli_` (what
nn.Dropout runs) draws one random number per element, and mixed-dtype multiplies by a
bool mask are not vectorized. Here one 64-bit draw of torch's default generator gives four
16-bit (or two 32-bit) lanes; a few in-place integer ops turn each lane into the bit
pattern of 1.0 or 0.0 in the activation's own dtype, so the mask multiply is a plain
same-dtype product. `random_()` on int64 fills bits 0..62 uniformly; each lane keeps its
low 15 (or 31) bits, uniform, and is kept when they are >= round(p * 2^15). So the drop
probability is p rounded to a multiple of 2^-15 (0.1 becomes 0.100006 in bf16, exact to
5e-10 in fp32), which no training run can tell apart. Seeding torch seeds it.
"""

from __future__ import annotations

import torch
from torch import nn

_LANE_TYPES = {2: torch.int16, 4: torch.int32, 8: torch.int64}  # float itemsize -> same-size int


def keep_mask(shape: torch.Size, p: float, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, float]:
    """Random 0/1 mask in `dtype` with P(0) = p rounded, and the matching 1 / P(1) scale."""
    n = shape.numel()
    itemsize = torch.finfo(dtype).bits // 8
    lane_type = _LANE_TYPES[itemsize]
    per_word = 8 // itemsize
    top = 8 * itemsize - 1  # random bits used per lane
    threshold = round(p * 2**top)
    words = torch.empty((n + per_word - 1) // per_word, dtype=torch.int64, device=device).random_()
    lanes = words.view(lane_type)[:n]
    lanes.bitwise_and_(2**top - 1)  # uniform on 0 .. 2^top - 1
    lanes.sub_(threshold)  # negative iff dropped
    lanes.bitwise_right_shift_(top)  # arithmetic shift: -1 dropped, 0 kept
    lanes.bitwise_not_()  # 0 dropped, all ones kept
    lanes.bitwise_and_(torch.ones((), dtype=dtype).view(lane_type).item())  # the bits of 1.0
    return lanes.view(dtype).view(shape), 1.0 / (1.0 - threshold / 2**top)


class _DropoutFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, p: float) -> torch.Tensor:
        mask, scale = keep_mask(x.shape, p, x.dtype, x.device)
        ctx.save_for_backward(mask)
        ctx.scale = scale
        return (x * mask).mul_(scale)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        (mask,) = ctx.saved_tensors
        return (grad * mask).mul_(ctx.scale), None


class _ReluDropoutFunction(torch.autograd.Function):
    """dropout(relu(x)) as one op. The output is the backward's whole mask: it is > 0
    exactly where x > 0 and the element was kept (scale > 0), so no mask is stored and
    the backward is one pass instead of ReLU's and dropout's two."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, p: float) -> torch.Tensor:
        mask, scale = keep_mask(x.shape, p, x.dtype, x.device)
        out = torch.relu(x).mul_(mask).mul_(scale)
        ctx.save_for_backward(out)  # the next linear layer keeps it anyway: no extra memory
        ctx.scale = scale
        return out

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        (out,) = ctx.saved_tensors
        return torch.ops.aten.threshold_backward(grad, out, 0).mul_(ctx.scale), None


def relu_dropout(x: torch.Tensor, p: float, training: bool) -> torch.Tensor:
    """`dropout(relu(x), p, training)`, the same numbers for the same random state, cheaper.

    `x` must be a fresh intermediate (a linear layer's output): with gradients off it is
    overwritten, to save a buffer per call at inference."""
    if not torch.is_grad_enabled():
        return dropout(x.relu_(), p, training)  # inference: nothing reads x again
    if not training or p == 0.0:
        return torch.relu(x)
    return _ReluDropoutFunction.apply(x, p)


def dropout(x: torch.Tensor, p: float, training: bool) -> torch.Tensor:
    """Inverted dropout: zero each element with probability p, scale the rest by 1/(1-p)."""
    if not training or p == 0.0:
        return x
    return _DropoutFunction.apply(x, p)


class Dropout(nn.Module):
    """Drop-in for nn.Dropout using `dropout` (no parameters, same state_dict)."""

    def __init__(self, p: float) -> None:
        super().__init__()
        self.p = p

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return dropout(x, self.p, self.training)
