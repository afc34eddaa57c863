"""The fast dropout: keep rate per lane, masks, gradients, seeding, and the scale folded into
the transformer's weights computing the same function as dropout applied to the activations."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from alohakit.policies import dropout as dropout_module
from alohakit.policies.dropout import add_masked, keep_mask, keep_scale, masked, relu_masked
from alohakit.policies.transformer import EncoderLayer


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float32, torch.float64])
@pytest.mark.parametrize("p", [0.1, 0.5])
def test_every_lane_keeps_with_probability_one_minus_p(dtype, p):
    torch.manual_seed(0)
    n = 400_000
    mask = keep_mask(torch.Size([n]), p, dtype, torch.device("cpu"))
    assert mask.dtype == dtype and set(mask.unique().tolist()) <= {0.0, 1.0}
    per_word = 8 // (torch.finfo(dtype).bits // 8)
    # each lane of a 64-bit draw must be uniform on its own (the top lane lacks bit 63)
    for lane in range(per_word):
        rate = mask[lane::per_word].double().mean().item()
        assert abs(rate - (1 - p)) < 5 * (p * (1 - p) / (n / per_word)) ** 0.5, (lane, rate)
    assert keep_scale(p) == pytest.approx(1 / (1 - p), rel=1e-4)


def test_masked_output_and_gradient_are_the_mask():
    torch.manual_seed(1)
    x = torch.randn(64, 300, requires_grad=True)
    y, scale = masked(x, 0.2, training=True)
    kept = y != 0
    torch.testing.assert_close(y[kept], x[kept], rtol=0, atol=0)
    assert scale == keep_scale(0.2)
    y.sum().backward()
    torch.testing.assert_close(x.grad, kept.float(), rtol=0, atol=0)
    assert 0.7 < kept.float().mean().item() < 0.9


def test_seeded_and_off_in_eval():
    x = torch.randn(1000)
    torch.manual_seed(3)
    a, _ = masked(x, 0.1, True)
    torch.manual_seed(3)
    torch.testing.assert_close(a, masked(x, 0.1, True)[0], rtol=0, atol=0)
    assert masked(x, 0.1, False) == (x, 1.0) and masked(x, 0.0, True) == (x, 1.0)
    torch.testing.assert_close(add_masked(x, x, 0.1, False), 2 * x, rtol=0, atol=0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_relu_masked_is_the_mask_of_relu_forward_and_backward(dtype):
    x = torch.randn(32, 500).to(dtype)
    grad = torch.randn(32, 500).to(dtype)
    results = []
    for fn in (relu_masked, lambda t, p, training: masked(torch.relu(t), p, training)):
        leaf = x.clone().requires_grad_(True)
        torch.manual_seed(4)  # the same mask for both
        out, scale = fn(leaf, 0.3, True)
        out.backward(grad)
        results.append((out.detach(), leaf.grad, scale))
    (out, dx, scale), (ref_out, ref_dx, ref_scale) = results
    assert 0.1 < (out == 0).float().mean().item() < 0.9  # some kept, some dropped or negative
    torch.testing.assert_close(out, ref_out, rtol=0, atol=0)
    torch.testing.assert_close(dx, ref_dx, rtol=0, atol=0)
    assert scale == ref_scale == keep_scale(0.3)


def test_relu_masked_without_training_or_gradient():
    x = torch.randn(1000)
    out, scale = relu_masked(x, 0.5, training=False)
    torch.testing.assert_close(out, torch.relu(x), rtol=0, atol=0)
    assert scale == 1.0
    with torch.no_grad():
        out, scale = relu_masked(x.clone(), 0.5, training=True)
    kept = out != 0
    torch.testing.assert_close(out[kept], x[kept], rtol=0, atol=0)
    assert scale == keep_scale(0.5) and not (out < 0).any()


@pytest.mark.parametrize("pre_norm", [False, True])
def test_folded_scales_compute_dropout_on_the_activations(monkeypatch, pre_norm):
    """An encoder layer in training, its dropout scales on the weights, equals the layer written
    with explicit inverted dropout, given the same masks (recorded in the order drawn)."""
    d, heads, p = 16, 2, 0.3
    torch.manual_seed(0)
    layer = EncoderLayer(d, heads, 32, p, pre_norm).double().train()
    x = torch.randn(3, 5, d, dtype=torch.float64, requires_grad=True)
    pos = torch.randn(1, 5, d, dtype=torch.float64)
    masks = []

    def recording(*args):
        masks.append(keep_mask(*args))
        return masks[-1]

    monkeypatch.setattr(dropout_module, "keep_mask", recording)
    got = layer(x, pos, None)
    (grad_got,) = torch.autograd.grad(got.square().sum(), x)

    s = keep_scale(p)
    drops = iter(masks)  # attention weights, residual, feed-forward, residual

    def drop(t):
        return t * next(drops) * s

    def attention(query, value):
        a = layer.self_attn
        b, n, _ = query.shape
        q, k, v = (proj(t).view(b, n, heads, d // heads).transpose(1, 2)
                   for proj, t in ((a.q_proj, query), (a.k_proj, query), (a.v_proj, value)))
        weights = drop((q @ k.transpose(-2, -1) / (d // heads) ** 0.5).softmax(-1))
        return a.out_proj((weights @ v).transpose(1, 2).reshape(b, n, d))

    def ffn(t):
        return layer.ffn.linear2(drop(F.relu(layer.ffn.linear1(t))))

    if pre_norm:
        y = layer.norm1(x)
        h = x + drop(attention(y + pos, y))
        want = h + drop(ffn(layer.norm2(h)))
    else:
        h = layer.norm1(x + drop(attention(x + pos, x)))
        want = layer.norm2(h + drop(ffn(h)))
    (grad_want,) = torch.autograd.grad(want.square().sum(), x)
    assert len(masks) == 4 and next(drops, None) is None
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(grad_got, grad_want, rtol=1e-10, atol=1e-10)
