"""Dropout made cheap on a CPU: a cheaper mask, and no pass for its scale.

On a CPU every elementwise pass over an activation costs its bytes of memory bandwidth, and
the transformer's dropouts are many such passes per step (ACT drops attention weights,
feed-forward activations and both residual branches of every layer). Two savings:

- The mask: `bernoulli_` (what nn.Dropout runs) draws one random number per element, and
  mixed-dtype multiplies by a bool mask are not vectorized. Here one 64-bit draw of torch's
  default generator gives four 16-bit (or two 32-bit) lanes; a few in-place integer ops turn
  each lane into the bit pattern of 1.0 or 0.0 in the activation's own dtype, so applying it
  is a plain same-dtype product. `random_()` on int64 fills bits 0..62 uniformly; a lane is
  dropped when its low 15 bits are below round(p * 2^15), in every dtype, so the drop
  probability is p rounded to a multiple of 2^-15 (0.1 becomes 0.100006), which no training
  run can tell apart, and the scale `keep_scale(p)` does not depend on the dtype.
- The scale: inverted dropout multiplies the kept elements by 1/(1-p). The functions here
  return the masked tensor unscaled, and the caller folds the scale into the weights of the
  linear layer that reads it next (`transformer.py`): a pass over a weight matrix instead of
  over a batch of activations, in the forward and in the backward.

Seeding torch seeds the masks.
"""

from __future__ import annotations

import torch

_LANE_TYPES = {2: torch.int16, 4: torch.int32, 8: torch.int64}  # float itemsize -> same-size int
_BITS = 15  # random bits compared per lane: the most a 16-bit lane has below its sign bit


def _threshold(p: float) -> int:
    """Lanes whose low _BITS bits fall below this are dropped."""
    return round(p * 2**_BITS)


def keep_scale(p: float) -> float:
    """1 / P(kept) for drop probability `p`: the inverted dropout's scale."""
    return 1.0 / (1.0 - _threshold(p) / 2**_BITS)


def keep_mask(shape: torch.Size, p: float, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """Random 0/1 mask in `dtype` with P(0) = p rounded to a multiple of 2^-15."""
    n = shape.numel()
    itemsize = torch.finfo(dtype).bits // 8
    lane_type = _LANE_TYPES[itemsize]
    per_word = 8 // itemsize
    top = 8 * itemsize - 1  # the lane's sign bit, used by the shift below
    words = torch.empty((n + per_word - 1) // per_word, dtype=torch.int64, device=device).random_()
    lanes = words.view(lane_type)[:n]
    lanes.bitwise_and_(2**_BITS - 1)  # uniform on 0 .. 2^15 - 1
    lanes.sub_(_threshold(p))  # negative iff dropped
    lanes.bitwise_right_shift_(top)  # arithmetic shift: -1 dropped, 0 kept
    lanes.bitwise_not_()  # 0 dropped, all ones kept
    lanes.bitwise_and_(torch.ones((), dtype=dtype).view(lane_type).item())  # the bits of 1.0
    return lanes.view(dtype).view(shape)


class _ReluMaskFunction(torch.autograd.Function):
    """relu(x) * mask as one op. The output is the backward's whole mask: it is > 0 exactly
    where x > 0 and the element was kept, so no mask is stored and the backward is one pass
    instead of ReLU's and the mask's two."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, p: float) -> torch.Tensor:
        out = torch.relu(x).mul_(keep_mask(x.shape, p, x.dtype, x.device))
        ctx.save_for_backward(out)  # the next linear layer keeps it anyway: no extra memory
        return out

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        (out,) = ctx.saved_tensors
        return torch.ops.aten.threshold_backward(grad, out, 0), None


def relu_masked(x: torch.Tensor, p: float, training: bool) -> tuple[torch.Tensor, float]:
    """`dropout(relu(x), p, training)` without the scale: (relu(x) * mask, scale), or
    (relu(x), 1.0) when not dropping. `x` must be a fresh intermediate (a linear layer's
    output): with gradients off it is overwritten, to save a buffer per call."""
    if not training or p == 0.0:
        return (x.relu_() if not torch.is_grad_enabled() else torch.relu(x)), 1.0
    if not torch.is_grad_enabled():
        return x.relu_().mul_(keep_mask(x.shape, p, x.dtype, x.device)), keep_scale(p)
    return _ReluMaskFunction.apply(x, p), keep_scale(p)


def masked(x: torch.Tensor, p: float, training: bool) -> tuple[torch.Tensor, float]:
    """`dropout(x, p, training)` without the scale: (x * mask, scale), or (x, 1.0) when not
    dropping. Autograd's backward of the product is the one pass grad * mask."""
    if not training or p == 0.0:
        return x, 1.0
    return x * keep_mask(x.shape, p, x.dtype, x.device), keep_scale(p)


def add_masked(x: torch.Tensor, y: torch.Tensor, p: float, training: bool) -> torch.Tensor:
    """x + y * mask in one pass (a residual branch's dropout, its scale already in y)."""
    if not training or p == 0.0:
        return x + y
    return torch.addcmul(x, y, keep_mask(y.shape, p, y.dtype, y.device))
