"""BC-ConvMLP: shapes for 0-4 cameras, learning a toy task, chunk execution, save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from alohakit.policies.base import Policy
from alohakit.policies.baselines.configs import load_baseline, make_baseline_config, save_baseline
from alohakit.policies.baselines.convmlp import ConvMLPPolicy, build_convmlp, convmlp_loss

CAMERAS = ("top", "left_wrist", "right_wrist", "angle")
STATS = {"qpos": {"mean": [0.1] * 14, "std": [2.0] * 14}, "action": {"mean": [0.5] * 14, "std": [3.0] * 14}}


def tiny(n_cameras: int = 1, **overrides):
    small = dict(cameras=CAMERAS[:n_cameras], image_size=(32, 32), reduce_channels=(8,), hidden_dim=32)
    return make_baseline_config("convmlp", "cpu", **{**small, **overrides})


def toy_batch(cfg, b: int = 8, seed: int = 0) -> dict[str, torch.Tensor]:
    """Images whose bright column and qpos together determine the action chunk."""
    g = torch.Generator().manual_seed(seed)
    col = torch.randint(0, 24, (b,), generator=g)
    images = torch.randint(0, 30, (b, len(cfg.cameras), 3, *cfg.image_size), generator=g, dtype=torch.uint8)
    for i in range(b):
        images[i, :, :, :, col[i]:col[i] + 8] = 255
    qpos = torch.randn(b, cfg.state_dim, generator=g)
    steps = torch.arange(cfg.chunk_size + 2)[None, :, None]  # the data's chunk is longer than the model's
    action = (col[:, None, None] / 12.0 - 1.0) + 0.3 * qpos[:, None, :] + 0.1 * steps
    is_pad = torch.zeros(b, cfg.chunk_size + 2, dtype=torch.bool)
    is_pad[0, -1] = True
    return {"qpos": qpos, "images": images, "action": action, "is_pad": is_pad}


@pytest.mark.parametrize("n_cameras", [0, 1, 2, 3, 4])
@pytest.mark.parametrize("chunk_size", [1, 4])
def test_output_shapes_for_0_to_4_cameras(n_cameras, chunk_size):
    cfg = tiny(n_cameras, chunk_size=chunk_size)
    model = build_convmlp(cfg)
    batch = toy_batch(cfg, b=3)
    out = model(batch)
    assert out["action"].shape == (3, chunk_size, 14)
    loss, logs = convmlp_loss(out, batch, cfg)
    assert loss.ndim == 0 and torch.isfinite(loss) and set(logs) == {"l1", "loss"}


def test_images_of_the_wrong_camera_count_are_refused():
    cfg = tiny(2)
    batch = toy_batch(tiny(1), b=2)
    with pytest.raises(ValueError, match="expects images"):
        build_convmlp(cfg)(batch)


def test_padded_targets_do_not_count():
    cfg = tiny(1, chunk_size=3)
    model = build_convmlp(cfg)
    batch = toy_batch(cfg, b=2)
    out = model(batch)
    first, _ = convmlp_loss(out, batch, cfg)
    batch["is_pad"][:, 2] = True
    batch["action"][:, 2] = float("nan")
    second, _ = convmlp_loss(out, batch, cfg)
    assert torch.isfinite(second) and not torch.isclose(first, second)


def test_training_drives_the_loss_down(descend):
    torch.manual_seed(0)
    cfg = tiny(1, chunk_size=3, lr=1e-3)
    model = build_convmlp(cfg)
    batch = toy_batch(cfg, b=4)
    convmlp_loss(model(batch), batch, cfg)[0].backward()
    assert model.backbone.body.conv1.weight.grad.abs().sum() > 0  # the backbone is trained end to end
    # ...but a ResNet18 backward is too slow for a unit test on 2 shared cores: train the rest
    model.backbone.requires_grad_(False)
    opt = torch.optim.AdamW(model.param_groups(cfg.lr, cfg.lr_backbone, cfg.weight_decay)[:1])
    first, last = descend(lambda: convmlp_loss(model(batch), batch, cfg)[0], opt, 100)
    assert last < 0.2 * first


def _obs(seed: int, cameras) -> dict:
    rng = np.random.default_rng(seed)
    images = {cam: rng.integers(0, 256, (48, 48, 3), dtype=np.uint8) for cam in cameras}
    return {"qpos": rng.normal(size=14), "qvel": np.zeros(14), "images": images, "env_state": np.zeros(0)}


def test_save_load_gives_identical_actions(tmp_path):
    cfg = tiny(2, chunk_size=2)
    model = build_convmlp(cfg)
    save_baseline(tmp_path, "convmlp", model, cfg)
    loaded, loaded_cfg = load_baseline(tmp_path)
    assert loaded_cfg == cfg
    policies = [ConvMLPPolicy(m, cfg, STATS, temporal_ensemble_m=0.01) for m in (model, loaded)]
    fresh = ConvMLPPolicy(build_convmlp(cfg), cfg, STATS, temporal_ensemble_m=0.01)
    assert isinstance(policies[0], Policy)
    for t in range(4):
        obs = _obs(t, cfg.cameras)
        a, b = (p.select_action(obs) for p in policies)
        assert a.shape == (14,) and a.dtype == np.float64
        np.testing.assert_array_equal(a, b)
    assert not np.allclose(fresh.select_action(_obs(0, cfg.cameras)), policies[0].predict_chunk(_obs(0, cfg.cameras))[0])


def test_open_loop_chunks_run_row_by_row_and_reset_restarts():
    cfg = tiny(1, chunk_size=3)
    policy = ConvMLPPolicy(build_convmlp(cfg), cfg, STATS)
    first = policy.predict_chunk(_obs(0, cfg.cameras))
    got = [policy.select_action(_obs(t, cfg.cameras)) for t in range(3)]  # queried at t=0 only
    np.testing.assert_allclose(np.stack(got), first, rtol=1e-6)
    fourth = policy.select_action(_obs(7, cfg.cameras))  # t=3: a new query
    np.testing.assert_allclose(fourth, policy.predict_chunk(_obs(7, cfg.cameras))[0], rtol=1e-6)
    assert len(policy.latencies_s) == 4 and len(policy.query_latencies_s) == 2  # timed per query apart
    policy.reset()
    np.testing.assert_allclose(policy.select_action(_obs(0, cfg.cameras)), first[0], rtol=1e-6)
    assert len(policy.latencies_s) == 1 and len(policy.query_latencies_s) == 1


def test_an_ensembling_policy_times_a_query_every_step():
    cfg = tiny(1, chunk_size=3)
    policy = ConvMLPPolicy(build_convmlp(cfg), cfg, STATS, temporal_ensemble_m=0.01)
    for t in range(5):
        policy.select_action(_obs(t, cfg.cameras))
    assert len(policy.query_latencies_s) == 5
    assert all(q <= s for q, s in zip(policy.query_latencies_s, policy.latencies_s))
