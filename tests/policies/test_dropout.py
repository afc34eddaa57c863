"""The fast dropout: keep rate per lane, scaling, gradient, seeding."""

from __future__ import annotations

import pytest
import torch

from alohakit.policies.dropout import Dropout, dropout, keep_mask, relu_dropout


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float32, torch.float64])
@pytest.mark.parametrize("p", [0.1, 0.5])
def test_every_lane_keeps_with_probability_one_minus_p(dtype, p):
    torch.manual_seed(0)
    n = 400_000
    mask, scale = keep_mask(torch.Size([n]), p, dtype, torch.device("cpu"))
    assert mask.dtype == dtype and set(mask.unique().tolist()) <= {0.0, 1.0}
    per_word = 8 // (torch.finfo(dtype).bits // 8)
    # each lane of a 64-bit draw must be uniform on its own (the top lane lacks bit 63)
    for lane in range(per_word):
        rate = mask[lane::per_word].double().mean().item()
        assert abs(rate - (1 - p)) < 5 * (p * (1 - p) / (n / per_word)) ** 0.5, (lane, rate)
    assert scale == pytest.approx(1 / (1 - p), rel=1e-4)


def test_output_and_gradient_are_mask_times_scale():
    torch.manual_seed(1)
    x = torch.randn(64, 300, requires_grad=True)
    y = dropout(x, 0.2, training=True)
    kept = y != 0
    torch.testing.assert_close(y[kept], x[kept] / (1 - 0.2), rtol=1e-4, atol=0)
    y.sum().backward()
    torch.testing.assert_close(x.grad, kept.float() / (1 - 0.2), rtol=1e-4, atol=0)
    assert 0.7 < kept.float().mean().item() < 0.9


def test_seeded_and_off_in_eval():
    x = torch.randn(1000)
    torch.manual_seed(3)
    a = dropout(x, 0.1, True)
    torch.manual_seed(3)
    torch.testing.assert_close(a, dropout(x, 0.1, True), rtol=0, atol=0)
    module = Dropout(0.1).eval()
    assert module(x) is x and dropout(x, 0.0, True) is x


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_relu_dropout_is_dropout_of_relu_forward_and_backward(dtype):
    x = torch.randn(32, 500).to(dtype)
    grad = torch.randn(32, 500).to(dtype)
    results = []
    for fn in (relu_dropout, lambda t, p, training: dropout(torch.relu(t), p, training)):
        leaf = x.clone().requires_grad_(True)
        torch.manual_seed(4)  # the same mask for both
        out = fn(leaf, 0.3, True)
        out.backward(grad)
        results.append((out.detach(), leaf.grad))
    (out, dx), (ref_out, ref_dx) = results
    assert 0.1 < (out == 0).float().mean().item() < 0.9  # some kept, some dropped or negative
    torch.testing.assert_close(out, ref_out, rtol=0, atol=0)
    torch.testing.assert_close(dx, ref_dx, rtol=0, atol=0)


def test_relu_dropout_without_training_or_gradient():
    x = torch.randn(1000)
    torch.testing.assert_close(relu_dropout(x, 0.5, training=False), torch.relu(x), rtol=0, atol=0)
    with torch.no_grad():
        inference = x.clone()
        out = relu_dropout(inference, 0.5, training=False)
    torch.testing.assert_close(out, torch.relu(x), rtol=0, atol=0)
