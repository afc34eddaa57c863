"""Tiny ACT configs and batches for fast policy tests (1 thread, small widths and images)."""

from __future__ import annotations

import pytest
import torch

from alohakit.policies.config import ACTConfig, make_config


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    """Every test here on one torch thread."""


def _tiny_config(preset: str = "cpu", **overrides) -> ACTConfig:
    """A small model of `preset`'s kind: d_model 16, k 5, 64x64 images."""
    base = dict(d_model=16, n_heads=2, dim_feedforward=32, enc_layers=1, dec_layers=2, vae_enc_layers=1,
                chunk_size=5)
    if preset != "state":
        base["image_size"] = (64, 64)
    return make_config(preset, **{**base, **overrides})


def _make_batch(cfg: ACTConfig, batch_size: int = 2, seed: int = 0,
                training: bool = True) -> dict[str, torch.Tensor]:
    """Random inputs of the shapes `cfg` asks for (ARCHITECTURE.md, "Policy")."""
    g = torch.Generator().manual_seed(seed)
    b, k = batch_size, cfg.chunk_size
    batch = {"qpos": torch.randn(b, cfg.state_dim, generator=g)}
    if cfg.cameras:
        batch["images"] = torch.randint(0, 256, (b, len(cfg.cameras), 3, *cfg.image_size), generator=g,
                                        dtype=torch.uint8)
    if cfg.env_state_dim:
        batch["env_state"] = torch.randn(b, cfg.env_state_dim, generator=g)
    if training:
        batch["action"] = torch.randn(b, k, cfg.action_dim, generator=g)
        is_pad = torch.zeros(b, k, dtype=torch.bool)
        is_pad[0, k - 2:] = True  # the first sample's chunk runs past its episode end
        batch["is_pad"] = is_pad
    return batch


@pytest.fixture(scope="session")
def tiny_config():
    """Factory `tiny_config(preset="cpu", **overrides)` of small ACT configs."""
    return _tiny_config


@pytest.fixture(scope="session")
def make_batch():
    """Factory `make_batch(cfg, batch_size=2, seed=0, training=True)` of random inputs."""
    return _make_batch


def _descend(loss_fn, optimizer, steps: int) -> tuple[float, float]:
    first = loss_fn().item()
    for _ in range(steps):
        loss = loss_fn()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return first, loss.item()


@pytest.fixture(scope="session")
def descend():
    """Factory `descend(loss_fn, optimizer, steps) -> (first loss, last loss)`: the training
    loop of the learning tests, `loss_fn()` giving the scalar loss of one step."""
    return _descend
