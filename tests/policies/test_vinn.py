"""VINN: exact retrieval against brute force, the weighted average, choosing k, save/load;
and the BYOL stage that trains its encoder."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch

from alohakit.policies.baselines.configs import load_baseline, make_baseline_config, save_baseline
from alohakit.policies.baselines.byol import build_byol, byol_loss, byol_optimizer
from alohakit.policies.baselines.vinn import VINNPolicy, build_vinn, vinn_loss

STATS = {"qpos": {"mean": [0.0] * 14, "std": [1.0] * 14}, "action": {"mean": [1.0] * 14, "std": [2.0] * 14}}


def tiny(chunk_size: int = 1, n_cameras: int = 1, **overrides):
    cams = ("top", "left_wrist", "right_wrist", "angle")[:n_cameras]
    return make_baseline_config("vinn", "cpu", cameras=cams, image_size=(32, 32), chunk_size=chunk_size,
                                k_candidates=(1, 3, 10), k=3, **overrides)


def memory(model, m: int = 50, seed: int = 0) -> None:
    g = torch.Generator().manual_seed(seed)
    k = model.chunk_size
    is_pad = torch.rand(m, k, generator=g) < 0.2
    model.fit(torch.randn(m, 512, generator=g), torch.randn(m, 14, generator=g),
              torch.randn(m, k, 14, generator=g), is_pad)


def test_state_weight_follows_the_appendix():
    assert tiny(1).state_weight == 10.0 and tiny(5).state_weight == 0.0
    assert tiny(5, state_weight=2.0).state_weight == 2.0


@pytest.mark.parametrize("chunk_size", [1, 4])
def test_retrieval_equals_brute_force(chunk_size):
    model = build_vinn(tiny(chunk_size))
    memory(model)
    g = torch.Generator().manual_seed(1)
    features, qpos = torch.randn(6, 512, generator=g), torch.randn(6, 14, generator=g)
    distances, indices = model.neighbours(features, qpos, 5)
    w = model.state_weight
    f, q = features.double().numpy(), qpos.double().numpy()
    mf, mq = model.mem_features.double().numpy(), model.mem_qpos.double().numpy()
    brute = np.sqrt(((f[:, None] - mf[None]) ** 2).sum(-1) + w**2 * ((q[:, None] - mq[None]) ** 2).sum(-1))
    np.testing.assert_array_equal(indices, np.argsort(brute, axis=1)[:, :5])
    np.testing.assert_allclose(distances, np.sort(brute, axis=1)[:, :5], rtol=1e-6)  # keys are float32
    # the prediction is the softmax(-d)-weighted mean over the neighbours' unpadded steps
    pred = model({"features": features, "qpos": qpos}, k=5)["action"].double().numpy()
    wts = np.exp(-(distances - distances[:, :1]))[..., None] * ~model.mem_is_pad[indices].numpy()
    expected = (wts[..., None] * model.mem_action[indices].double().numpy()).sum(1) / wts.sum(1)[..., None]
    np.testing.assert_allclose(pred, expected, rtol=1e-4, atol=1e-5)


def test_choose_k_takes_the_lowest_validation_loss():
    cfg = tiny(1)
    model = build_vinn(cfg)
    g = torch.Generator().manual_seed(2)
    centres = torch.randn(5, 512, generator=g) * 10
    truth = torch.randn(5, 14, generator=g)
    # ten noisy copies of each centre whose actions scatter around the truth: averaging wins
    feats = centres.repeat_interleave(10, 0) + 0.01 * torch.randn(50, 512, generator=g)
    acts = truth.repeat_interleave(10, 0) + torch.randn(50, 14, generator=g)
    model.fit(feats, torch.zeros(50, 14), acts[:, None], torch.zeros(50, 1, dtype=torch.bool))
    val = {"features": centres, "qpos": torch.zeros(5, 14), "action": truth[:, None],
           "is_pad": torch.zeros(5, 1, dtype=torch.bool)}
    losses = model.choose_k(val, cfg.k_candidates, cfg)
    assert int(model.k) == 10 and losses[10] < losses[1]
    # exact copies in memory: the nearest one is right, so k = 1
    model.fit(torch.cat((centres, feats)), torch.zeros(55, 14), torch.cat((truth, acts))[:, None],
              torch.zeros(55, 1, dtype=torch.bool))
    model.choose_k(val, cfg.k_candidates, cfg)
    assert int(model.k) == 1
    assert vinn_loss(model(val), val, cfg)[0].item() < 1e-5


def _obs(seed: int, cameras) -> dict:
    rng = np.random.default_rng(seed)
    return {"qpos": rng.normal(size=14), "images": {c: rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
                                                    for c in cameras}}


@pytest.mark.parametrize("n_cameras", [1, 2, 3, 4])
def test_policy_shapes_and_save_load_gives_identical_actions(tmp_path, n_cameras):
    cfg = tiny(3, n_cameras=n_cameras)
    model = build_vinn(cfg)
    memory(model, m=20)
    model.mem_features = torch.randn(20, 512 * n_cameras)
    model.k.fill_(10)
    save_baseline(tmp_path, "vinn", model, cfg)
    loaded, _ = load_baseline(tmp_path)
    assert int(loaded.k) == 10 and loaded.mem_action.shape == (20, 3, 14)
    policies = [VINNPolicy(m, cfg, STATS, query_every=1) for m in (model, loaded)]
    for t in range(3):
        a, b = (p.select_action(_obs(t, cfg.cameras)) for p in policies)
        assert a.shape == (14,)
        np.testing.assert_array_equal(a, b)


def test_byol_trains_the_encoder_and_moves_the_target_by_its_momentum():
    torch.manual_seed(0)
    cfg = make_baseline_config("byol", "cpu", image_size=(32, 32), projection_hidden_size=64, projection_size=32)
    model = build_byol(cfg)
    opt = byol_optimizer(model, cfg)
    batch = {"images": torch.randint(0, 256, (3, 1, 3, 32, 32), dtype=torch.uint8)}
    online = model.byol.online_encoder.net.backbone.body.conv1.weight
    target = model.byol.target_encoder.net.backbone.body.conv1.weight
    before_online, before_target = online.detach().clone(), target.detach().clone()
    loss, logs = byol_loss(model(batch), batch, cfg)
    opt.zero_grad()
    loss.backward()
    opt.step()
    model.update_moving_average()
    assert torch.isfinite(logs["loss"]) and not torch.equal(online, before_online)
    expected = cfg.momentum * before_target + (1 - cfg.momentum) * online.detach()
    torch.testing.assert_close(target, expected)
    # VINN (and BeT) take the trained encoder as it is
    vinn = build_vinn(tiny(1))
    vinn.encoder.load_state_dict(model.encoder.state_dict())
    torch.testing.assert_close(vinn.encoder.net.backbone.body.conv1.weight, online.detach())


def test_byol_validation_loss_is_the_training_loss_and_leaves_running_statistics():
    torch.manual_seed(0)
    cfg = make_baseline_config("byol", "cpu", image_size=(32, 32), projection_hidden_size=64, projection_size=32)
    model = build_byol(cfg)
    batch = {"images": torch.randint(0, 256, (6, 1, 3, 32, 32), dtype=torch.uint8)}
    norms = [m for m in model.modules() if isinstance(m, torch.nn.BatchNorm1d)]
    assert len(norms) == 3  # online projector, its predictor, the target's projector
    stored = {k: v.clone() for k, v in model.state_dict().items() if "running" in k or "tracked" in k}

    def loss_in(mode: str) -> torch.Tensor:
        model.train(mode == "train")
        random.seed(1)  # the same augmentations (byol-pytorch's RandomApply draws from random)
        torch.manual_seed(1)
        with torch.no_grad():
            return model(batch)["loss"]

    in_eval = loss_in("eval")
    after_eval = {k: v.clone() for k, v in model.state_dict().items() if k in stored}
    in_train = loss_in("train")
    torch.testing.assert_close(in_eval, in_train)
    for k, v in stored.items():  # eval mode moved no running statistic; training mode does
        assert torch.equal(after_eval[k], v), k
    assert not all(torch.equal(model.state_dict()[k], v) for k, v in stored.items() if "running_mean" in k)
    model.eval()
    assert not any(m.training for m in norms)  # the mode is back after the loss
    model(batch)
    assert not any(m.training for m in norms)
