"""DETR-style transformer encoder and decoder, batch first, on scaled_dot_product_attention.

The layers are those of DETR/ACT (tonyzhaozh/act detr/models/transformer.py, from DETR's
models/transformer.py): position embeddings are added to queries and keys (never values)
in every layer, ReLU feed-forward, dropout, post-norm by default or pre-norm. Attention
runs batch first through `F.scaled_dot_product_attention`, so PyTorch picks its fused
kernels; nn.MultiheadAttention in the sequence-first layout of the public code
materialises the attention weights when asked for them, as that code does
(``need_weights`` defaults to True; PyTorch docs, torch.nn.MultiheadAttention).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from alohakit.policies.dropout import add_masked, keep_scale, masked, relu_masked


def _linear(x: torch.Tensor, linear: nn.Linear, scale_in: float = 1.0, scale_out: float = 1.0) -> torch.Tensor:
    """linear(x * scale_in) * scale_out, the scales applied to the weights and bias (a pass
    over a weight matrix, not over the activations; dropout.py says why)."""
    if scale_in == scale_out == 1.0:
        return linear(x)
    return F.linear(x, linear.weight * (scale_in * scale_out), linear.bias * scale_out)


class Attention(nn.Module):
    """Multi-head attention with separate q/k/v projections.

    Args:
        d_model: Model width.
        n_heads: Number of heads (divides d_model).
        dropout: Dropout on the attention weights during training.
    """

    def __init__(self, d_model: int, n_heads: int, dropout: float) -> None:
        super().__init__()
        self.n_heads = n_heads
        self.dropout = dropout
        self.q_proj = nn.Linear(d_model, d_model)
        self.k_proj = nn.Linear(d_model, d_model)
        self.v_proj = nn.Linear(d_model, d_model)
        self.out_proj = nn.Linear(d_model, d_model)

    def forward(
        self, query: torch.Tensor, key: torch.Tensor, value: torch.Tensor, key_pad: torch.Tensor | None = None,
        out_scale: float = 1.0,
    ) -> torch.Tensor:
        """Attend from `query` (B, Lq, D) to `key`/`value` (B, Lk, D).

        `key_pad` (B, Lk) bool marks keys to ignore (True = padding). Returns (B, Lq, D),
        multiplied by `out_scale` (the next dropout's scale, folded into out_proj).
        """
        b, lq, d = query.shape
        lk = key.shape[1]
        h = self.n_heads
        q = self.q_proj(query).view(b, lq, h, d // h).transpose(1, 2)  # (B, h, Lq, dh)
        k = self.k_proj(key).view(b, lk, h, d // h).transpose(1, 2)  # (B, h, Lk, dh)
        v = self.v_proj(value).view(b, lk, h, d // h).transpose(1, 2)  # (B, h, Lk, dh)
        scale = 1.0
        if torch.is_grad_enabled():
            out, scale = self._attend_explicit(q, k, v, key_pad)
        else:
            # inference: the fused CPU kernel is the fastest forward
            mask = None if key_pad is None else ~key_pad[:, None, None, :]  # (B, 1, 1, Lk), True = attend
            out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)  # (B, h, Lq, dh)
        return _linear(out.transpose(1, 2).reshape(b, lq, d), self.out_proj, scale, out_scale)  # (B, Lq, D)

    def _attend_explicit(
        self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, key_pad: torch.Tensor | None
    ) -> tuple[torch.Tensor, float]:
        """softmax(q k^T / sqrt(dh)) v with dropout on the weights, in the inputs' dtype,
        and the dropout's scale, which the caller applies (to out_proj's weights).

        For training on CPU this beats F.scaled_dot_product_attention: with dropout it takes
        its math path, which upcasts bf16 to fp32, and its fused backward is slow in bf16
        (benchmarks/bench_act_speed.py times the training step).
        """
        scores = (q * q.shape[-1] ** -0.5) @ k.transpose(-2, -1)  # (B, h, Lq, Lk)
        if key_pad is not None:
            scores = scores.masked_fill(key_pad[:, None, None, :], float("-inf"))
        weights, scale = masked(scores.softmax(dim=-1), self.dropout, self.training)
        return weights @ v, scale  # (B, h, Lq, dh)


class FeedForward(nn.Module):
    """Linear -> ReLU -> dropout -> Linear (ReLU and dropout as one op)."""

    def __init__(self, d_model: int, dim_feedforward: int, dropout: float) -> None:
        super().__init__()
        self.linear1 = nn.Linear(d_model, dim_feedforward)
        self.linear2 = nn.Linear(dim_feedforward, d_model)
        self.dropout = dropout

    def forward(self, x: torch.Tensor, out_scale: float = 1.0) -> torch.Tensor:
        """x (B, L, D) -> (B, L, D), multiplied by `out_scale` (folded into linear2)."""
        hidden, scale = relu_masked(self.linear1(x), self.dropout, self.training)  # (B, L, F)
        return _linear(hidden, self.linear2, scale, out_scale)


def _branch_scale(p: float, training: bool) -> float:
    """The residual dropout's scale: 1/(1-p) while training with p > 0, else 1."""
    return keep_scale(p) if training and p > 0.0 else 1.0


class EncoderLayer(nn.Module):
    """Self-attention + feed-forward, post- or pre-norm (DETR's TransformerEncoderLayer)."""

    def __init__(self, d_model: int, n_heads: int, dim_feedforward: int, dropout: float, pre_norm: bool) -> None:
        super().__init__()
        self.self_attn = Attention(d_model, n_heads, dropout)
        self.ffn = FeedForward(d_model, dim_feedforward, dropout)
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.dropout = dropout  # on both residual branches
        self.pre_norm = pre_norm

    def forward(self, x: torch.Tensor, pos: torch.Tensor, key_pad: torch.Tensor | None) -> torch.Tensor:
        """x (B, L, D), pos (B or 1, L, D), key_pad (B, L) or None -> (B, L, D)."""
        s, p, on = _branch_scale(self.dropout, self.training), self.dropout, self.training
        # x + dropout(branch): the branch's last linear layer carries the scale, the add the mask
        if self.pre_norm:
            y = self.norm1(x)
            qk = y + pos
            x = add_masked(x, self.self_attn(qk, qk, y, key_pad, s), p, on)
            return add_masked(x, self.ffn(self.norm2(x), s), p, on)
        qk = x + pos
        x = self.norm1(add_masked(x, self.self_attn(qk, qk, x, key_pad, s), p, on))
        return self.norm2(add_masked(x, self.ffn(x, s), p, on))


class DecoderLayer(nn.Module):
    """Self-attention over queries, cross-attention to memory, feed-forward (DETR's layer)."""

    def __init__(self, d_model: int, n_heads: int, dim_feedforward: int, dropout: float, pre_norm: bool) -> None:
        super().__init__()
        self.self_attn = Attention(d_model, n_heads, dropout)
        self.cross_attn = Attention(d_model, n_heads, dropout)
        self.ffn = FeedForward(d_model, dim_feedforward, dropout)
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.norm3 = nn.LayerNorm(d_model)
        self.dropout = dropout  # on the three residual branches
        self.pre_norm = pre_norm

    def forward(
        self, x: torch.Tensor, query_pos: torch.Tensor, memory: torch.Tensor, memory_key: torch.Tensor
    ) -> torch.Tensor:
        """x (B, k, D) queries, query_pos (1, k, D), memory (B, L, D), memory_key = memory + pos."""
        s, p, on = _branch_scale(self.dropout, self.training), self.dropout, self.training
        if self.pre_norm:
            y = self.norm1(x)
            q = y + query_pos
            x = add_masked(x, self.self_attn(q, q, y, None, s), p, on)
            y = self.norm2(x)
            x = add_masked(x, self.cross_attn(y + query_pos, memory_key, memory, None, s), p, on)
            return add_masked(x, self.ffn(self.norm3(x), s), p, on)
        q = x + query_pos
        x = self.norm1(add_masked(x, self.self_attn(q, q, x, None, s), p, on))
        x = self.norm2(add_masked(x, self.cross_attn(x + query_pos, memory_key, memory, None, s), p, on))
        return self.norm3(add_masked(x, self.ffn(x, s), p, on))


class Encoder(nn.Module):
    """A stack of encoder layers; a final LayerNorm only with pre-norm (as DETR/ACT)."""

    def __init__(self, layers: list[EncoderLayer], d_model: int, pre_norm: bool) -> None:
        super().__init__()
        self.layers = nn.ModuleList(layers)
        self.norm = nn.LayerNorm(d_model) if pre_norm else None

    def forward(self, x: torch.Tensor, pos: torch.Tensor, key_pad: torch.Tensor | None = None) -> torch.Tensor:
        """x (B, L, D), pos broadcastable to it, key_pad (B, L) True = padding -> (B, L, D)."""
        # In x's dtype: under bf16 autocast fp32 positions would promote every query/key
        # sum to fp32, which each projection then casts back (and the backward again).
        pos = pos.to(x.dtype)
        for layer in self.layers:
            x = layer(x, pos, key_pad)
        return x if self.norm is None else self.norm(x)


class Decoder(nn.Module):
    """A stack of decoder layers with a final LayerNorm, read at a chosen layer.

    Args:
        layers: The decoder layers.
        d_model: Model width.
        output_layer: "last" feeds the last layer's output to the head (the correct model);
            "first" reads the first layer's output as the original ACT code does
            (tonyzhaozh/act detr/models/detr_vae.py, ``hs[0]``; see ACTConfig). With "first" the later layers cannot influence
            the output, so they are not run: they keep their parameters (the original's
            parameter count) and get no gradient, exactly as in the original.
    """

    def __init__(self, layers: list[DecoderLayer], d_model: int, output_layer: str) -> None:
        super().__init__()
        self.layers = nn.ModuleList(layers)
        self.norm = nn.LayerNorm(d_model)
        self.n_run = len(layers) if output_layer == "last" else 1

    def forward(self, query_pos: torch.Tensor, memory: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        """query_pos (1, k, D) learned queries, memory (B, L, D), pos (1 or B, L, D) -> (B, k, D)."""
        b = memory.shape[0]
        query_pos = query_pos.to(memory.dtype)  # the encoder's dtype, as there
        x = torch.zeros(b, *query_pos.shape[1:], dtype=memory.dtype, device=memory.device)  # (B, k, D)
        memory_key = memory + pos.to(memory.dtype)  # same keys for every layer: computed once
        for layer in self.layers[: self.n_run]:
            x = layer(x, query_pos, memory, memory_key)
        return self.norm(x)


def build_encoder(d_model: int, n_heads: int, dim_feedforward: int, dropout: float, pre_norm: bool,
                  n_layers: int) -> Encoder:
    """An encoder of `n_layers` identical layers (used for the policy and the CVAE encoder)."""
    layers = [EncoderLayer(d_model, n_heads, dim_feedforward, dropout, pre_norm) for _ in range(n_layers)]
    return Encoder(layers, d_model, pre_norm)


def build_decoder(d_model: int, n_heads: int, dim_feedforward: int, dropout: float, pre_norm: bool,
                  n_layers: int, output_layer: str) -> Decoder:
    """A decoder of `n_layers` layers read at `output_layer` ("last" or "first")."""
    layers = [DecoderLayer(d_model, n_heads, dim_feedforward, dropout, pre_norm) for _ in range(n_layers)]
    return Decoder(layers, d_model, output_layer)
