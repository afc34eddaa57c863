"""Fixed sinusoidal position embeddings of ACT (tonyzhaozh/act detr/models/detr_vae.py,
``get_sinusoid_encoding_table``, and detr/models/position_encoding.py,
``PositionEmbeddingSine``, from DETR).

Both tables depend only on shapes, so the modules compute them once and keep them as
non-persistent buffers (the public implementations, and LeRobot's
lerobot/policies/act/modeling_act.py ``ACTSinusoidalPositionEmbedding2d``, recompute the
2-D table in every forward). Non-persistent keeps them out of checkpoints.
"""

from __future__ import annotations

import math

import torch


def sine_table_1d(n_positions: int, dim: int) -> torch.Tensor:
    """Transformer sinusoid table, as the CVAE encoder's fixed position embedding.

    Args:
        n_positions: Number of positions (CLS + qpos + k actions).
        dim: Embedding size (even).

    Returns:
        (n_positions, dim) float32: even channels sin(p / 10000^(2i/dim)), odd channels cos.
    """
    position = torch.arange(n_positions, dtype=torch.float64)[:, None]  # (P, 1)
    channel = torch.arange(dim, dtype=torch.float64)  # (D,)
    angle = position / torch.pow(10000.0, 2 * torch.div(channel, 2, rounding_mode="floor") / dim)  # (P, D)
    table = torch.where(channel.long() % 2 == 0, torch.sin(angle), torch.cos(angle))
    return table.float()


def sine_table_2d(height: int, width: int, dim: int, temperature: float = 10000.0) -> torch.Tensor:
    """DETR's normalized 2-D sine embedding of a feature map (one camera).

    Row and column coordinates (1-based) are scaled to (0, 2*pi]; the first dim/2 channels
    encode the row, the last dim/2 the column, each as interleaved sin/cos of
    coord / temperature^(2*floor(i/2)/(dim/2)).

    Args:
        height: Feature-map rows (image H / 32).
        width: Feature-map columns (image W / 32).
        dim: Embedding size d_model (even).
        temperature: Frequency base.

    Returns:
        (height * width, dim) float32, row-major over (row, column).
    """
    half = dim // 2
    eps = 1e-6
    y = torch.arange(1, height + 1, dtype=torch.float64) / (height + eps) * 2 * math.pi  # (h,)
    x = torch.arange(1, width + 1, dtype=torch.float64) / (width + eps) * 2 * math.pi  # (w,)
    freq = temperature ** (2 * torch.div(torch.arange(half, dtype=torch.float64), 2, rounding_mode="floor") / half)

    def encode(coord: torch.Tensor) -> torch.Tensor:
        angle = coord[:, None] / freq  # (n, half)
        # interleave sin on even channels, cos on odd ones
        return torch.stack((angle[:, 0::2].sin(), angle[:, 1::2].cos()), dim=2).flatten(1)  # (n, half)

    pos_y = encode(y)[:, None, :].expand(height, width, half)  # (h, w, half)
    pos_x = encode(x)[None, :, :].expand(height, width, half)  # (h, w, half)
    return torch.cat((pos_y, pos_x), dim=2).reshape(height * width, dim).float()  # (h*w, D)
