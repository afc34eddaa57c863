"""BeT: binning reconstructs the actions, shapes for 0-4 cameras, learning, first steps, save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from alohakit.policies.baselines.configs import load_baseline, make_baseline_config, save_baseline
from alohakit.policies.baselines.bet import BeTPolicy, bet_loss, build_bet

STATS = {"qpos": {"mean": [0.0] * 14, "std": [1.0] * 14}, "action": {"mean": [0.2] * 14, "std": [1.5] * 14}}
CAMS = ("top", "left_wrist", "right_wrist", "angle")


def tiny(n_cameras: int = 1, **overrides):
    small = dict(cameras=CAMS[:n_cameras], image_size=(32, 32), history=4, n_layers=1, n_heads=2,
                 d_model=16, n_bins=6, dropout=0.0)
    return make_baseline_config("bet", "cpu", **{**small, **overrides})


def fitted(cfg, seed: int = 0):
    torch.manual_seed(seed)
    model = build_bet(cfg)
    model.fit_bins(np.random.default_rng(seed).normal(size=(60, 14)))
    return model


def test_bins_and_offsets_reconstruct_the_actions():
    model = fitted(tiny())
    actions = torch.randn(5, 7, 14)
    bins, offsets = model.discretize(actions)
    torch.testing.assert_close(model.centers[bins] + offsets, actions)
    brute = ((actions[..., None, :] - model.centers) ** 2).sum(-1).argmin(-1)  # nearest centre
    assert torch.equal(bins, brute) and len(set(bins.flatten().tolist())) > 1


@pytest.mark.parametrize("n_cameras", [0, 1, 2, 3, 4])
def test_output_shapes_for_0_to_4_cameras(n_cameras):
    cfg = tiny(n_cameras)
    model = fitted(cfg)
    b, h = 2, cfg.history
    batch = {"history_qpos": torch.randn(b, h, 14), "history_action": torch.randn(b, h, 14),
             "history_pad": torch.tensor([[True, False, False, False]] * b),
             "history_images": torch.randint(0, 256, (b, h, n_cameras, 3, 32, 32), dtype=torch.uint8)}
    out = model(batch)
    assert out["logits"].shape == (b, h, 6) and out["offsets"].shape == (b, h, 6, 14)
    loss, logs = bet_loss(out, batch, cfg)
    assert torch.isfinite(loss) and set(logs) == {"focal", "offset_mse", "loss"}


def test_training_drives_the_loss_down_and_the_future_is_not_seen(descend):
    cfg = tiny(0, history=6, n_bins=4, d_model=32, lr=3e-3)
    g = torch.Generator().manual_seed(0)
    qpos = torch.randn(16, 6, 14, generator=g)
    action = torch.tanh(qpos.cumsum(1))  # depends on the past of the window only
    model = build_bet(cfg)
    model.fit_bins(action.reshape(-1, 14).numpy())
    batch = {"history_qpos": qpos, "history_action": action, "history_pad": torch.zeros(16, 6, dtype=torch.bool),
             "history_features": torch.zeros(16, 6, 0)}
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    first, last = descend(lambda: bet_loss(model(batch), batch, cfg)[0], opt, 300)
    assert last < 0.1 * first
    changed = {**batch, "history_qpos": batch["history_qpos"].clone()}
    changed["history_qpos"][:, -1] += 1.0  # the last step: earlier outputs must not move
    a, b = model.eval()(batch), model(changed)
    torch.testing.assert_close(a["logits"][:, :-1], b["logits"][:, :-1])
    assert not torch.allclose(a["logits"][:, -1], b["logits"][:, -1])


def _obs(seed: int, cameras) -> dict:
    rng = np.random.default_rng(seed)
    return {"qpos": rng.normal(size=14), "images": {c: rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
                                                    for c in cameras}}


def test_first_steps_repeat_the_first_observation_and_reset_forgets():
    cfg = tiny(1, sample_bins=False)
    model = fitted(cfg)
    policy = BeTPolicy(model, cfg, STATS)
    first = policy.select_action(_obs(0, cfg.cameras))
    # by hand: a window of h copies of step 0
    obs = _obs(0, cfg.cameras)
    with torch.no_grad():
        feats = model.encoder(policy.io.images(obs))
        window = {"history_features": feats[:, None].expand(1, cfg.history, -1),
                  "history_qpos": policy.io.qpos(obs)[:, None].expand(1, cfg.history, -1)}
        expected = policy.io.action(model.eval().act(model(window), None)[0])
    np.testing.assert_allclose(first, expected, rtol=1e-5, atol=1e-6)
    later = [policy.select_action(_obs(t, cfg.cameras)) for t in range(1, 6)]
    assert len(policy.window) == cfg.history and not np.allclose(later[-1], first)
    policy.reset()
    np.testing.assert_allclose(policy.select_action(_obs(0, cfg.cameras)), first, rtol=1e-6)


def test_save_load_gives_identical_sampled_actions(tmp_path):
    cfg = tiny(2)
    model = fitted(cfg)
    save_baseline(tmp_path, "bet", model, cfg)
    loaded, _ = load_baseline(tmp_path)
    torch.testing.assert_close(loaded.centers, model.centers)
    policies = [BeTPolicy(m, cfg, STATS, seed=3) for m in (model, loaded)]
    for t in range(6):
        a, b = (p.select_action(_obs(t, cfg.cameras)) for p in policies)
        assert a.shape == (14,)
        np.testing.assert_array_equal(a, b)
