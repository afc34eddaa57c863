"""ACTPolicy: normalization, chunked execution, ensembling, input checks, latencies."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from alohakit.policies.act import build_act
from alohakit.policies.act_policy import ACTPolicy
from alohakit.policies.base import Policy
from alohakit.policies.cpu_inference import PackedLinear, pack_linears
from alohakit.policies.temporal_ensemble import TemporalEnsembler

K = 5


def _stats(cfg, seed=0):
    rng = np.random.default_rng(seed)
    stats = {key: {"mean": rng.normal(size=14).tolist(), "std": rng.uniform(0.5, 2, size=14).tolist()}
             for key in ("qpos", "action")}
    if cfg.env_state_dim:
        stats["env_state"] = {"mean": [0.1] * cfg.env_state_dim, "std": [2.0] * cfg.env_state_dim}
    return stats


def _obs(cfg, seed=0, size=None):
    rng = np.random.default_rng(seed)
    h, w = size or cfg.image_size
    obs = {"qpos": rng.normal(size=14), "qvel": np.zeros(14),
           "images": {cam: rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for cam in cfg.cameras}}
    if cfg.env_state_dim:
        obs["env_state"] = rng.normal(size=cfg.env_state_dim)
    return obs


def _expected_chunk(model, cfg, stats, obs):
    """The chunk computed by hand from the training model (no inference copy)."""
    norm = lambda key: torch.tensor((obs[key] - np.array(stats[key]["mean"])) / np.array(stats[key]["std"]),
                                    dtype=torch.float32)[None]
    batch = {"qpos": norm("qpos")}
    if cfg.cameras:
        frames = [cv2.resize(obs["images"][c], cfg.image_size[::-1], interpolation=cv2.INTER_AREA)
                  if obs["images"][c].shape[:2] != cfg.image_size else obs["images"][c] for c in cfg.cameras]
        batch["images"] = torch.from_numpy(np.stack(frames).transpose(0, 3, 1, 2).copy())[None]
    if cfg.env_state_dim:
        batch["env_state"] = norm("env_state")
    with torch.no_grad():
        pred = model.eval()(batch)["action"][0].double().numpy()
    return pred * np.array(stats["action"]["std"]) + np.array(stats["action"]["mean"])


@pytest.fixture(scope="module")
def setup(tiny_config):
    torch.manual_seed(0)
    cfg = tiny_config(chunk_size=K, cameras=("top", "angle"))
    return cfg, build_act(cfg), _stats(cfg)


def test_is_a_policy_and_predicts_the_unnormalized_model_chunk(setup):
    cfg, model, stats = setup
    policy = ACTPolicy(model, cfg, stats)
    assert isinstance(policy, Policy)
    obs = _obs(cfg)
    np.testing.assert_allclose(policy.predict_chunk(obs), _expected_chunk(model, cfg, stats, obs),
                               rtol=1e-4, atol=1e-4)


def test_images_of_another_resolution_are_resized_as_in_training(setup):
    cfg, model, stats = setup
    obs = _obs(cfg, size=(128, 128))
    np.testing.assert_allclose(ACTPolicy(model, cfg, stats).predict_chunk(obs),
                               _expected_chunk(model, cfg, stats, obs), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("query_every", [None, 2])
def test_chunked_execution_queries_every_n_steps(setup, query_every):
    cfg, model, stats = setup
    policy = ACTPolicy(model, cfg, stats, query_every=query_every)
    n = query_every or K
    observations = [_obs(cfg, seed=t) for t in range(2 * K + 1)]
    policy.reset()
    actions = [policy.select_action(o) for o in observations]
    for t, action in enumerate(actions):
        chunk = _expected_chunk(model, cfg, stats, observations[t - t % n])
        np.testing.assert_allclose(action, chunk[t % n], rtol=1e-4, atol=1e-4)
    assert len(policy.latencies_s) == len(observations) and all(s > 0 for s in policy.latencies_s)
    policy.reset()
    assert policy.latencies_s == []
    np.testing.assert_allclose(policy.select_action(observations[3]),
                               _expected_chunk(model, cfg, stats, observations[3])[0], rtol=1e-4, atol=1e-4)


def test_temporal_ensembling_averages_the_chunks_of_every_step(setup):
    cfg, model, stats = setup
    policy = ACTPolicy(model, cfg, stats, temporal_ensemble_m=0.1)
    reference = TemporalEnsembler(K, 14, 0.1)
    for rollout in range(2):  # reset must clear the ensembler
        policy.reset()
        reference.reset()
        for t in range(K + 3):
            obs = _obs(cfg, seed=100 * rollout + t)
            expected = reference.update(_expected_chunk(model, cfg, stats, obs))
            np.testing.assert_allclose(policy.select_action(obs), expected, rtol=1e-4, atol=1e-4)


def test_bf16_stays_close_to_fp32(setup):
    cfg, model, stats = setup
    obs = _obs(cfg)
    fp32 = ACTPolicy(model, cfg, stats).predict_chunk(obs)
    bf16 = ACTPolicy(model, cfg, stats, precision="bf16").predict_chunk(obs)
    scale = np.abs(fp32).max()
    assert np.abs(bf16 - fp32).max() < 0.05 * scale


def test_state_policy_uses_env_state(tiny_config):
    cfg = tiny_config("state", chunk_size=K)
    model = build_act(cfg)
    stats = _stats(cfg)
    obs = _obs(cfg)
    np.testing.assert_allclose(ACTPolicy(model, cfg, stats).predict_chunk(obs),
                               _expected_chunk(model, cfg, stats, obs), rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="no 'env_state'"):
        ACTPolicy(model, cfg, stats).select_action({"qpos": obs["qpos"]})
    with pytest.raises(ValueError, match="stats lack 'env_state'"):
        ACTPolicy(model, cfg, {k: v for k, v in stats.items() if k != "env_state"})


def test_mismatched_observations_are_refused_with_a_fix(setup):
    cfg, model, stats = setup
    policy = ACTPolicy(model, cfg, stats)
    obs = _obs(cfg)
    del obs["images"]["angle"]
    with pytest.raises(ValueError, match=r"trained with cameras \('top', 'angle'\) at 64x64.*missing \['angle'\]"):
        policy.select_action(obs)
    with pytest.raises(ValueError, match="aspect ratio 128:64"):
        policy.select_action(_obs(cfg, size=(64, 128)))
    bad = _obs(cfg)
    bad["qpos"] = np.zeros(12)
    with pytest.raises(ValueError, match=r"obs\['qpos'\] has shape \(12,\).*size 14"):
        policy.select_action(bad)
    bad = _obs(cfg)
    bad["images"]["top"] = bad["images"]["top"].astype(np.float32)
    with pytest.raises(ValueError, match="must be an \\(H, W, 3\\) uint8"):
        policy.select_action(bad)


def test_bad_settings_are_refused(setup):
    cfg, model, stats = setup
    with pytest.raises(ValueError, match="query_every must be in 1..chunk_size=5"):
        ACTPolicy(model, cfg, stats, query_every=6)
    with pytest.raises(ValueError, match="temporal ensembling queries every step"):
        ACTPolicy(model, cfg, stats, temporal_ensemble_m=0.01, query_every=4)
    with pytest.raises(ValueError, match="precision must be one of"):
        ACTPolicy(model, cfg, stats, precision="fp16")


def test_the_training_model_is_left_untouched(setup):
    cfg, model, stats = setup
    model.train()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    ACTPolicy(model, cfg, stats, precision="bf16").predict_chunk(_obs(cfg))
    assert model.training and model.vae_encoder is not None
    after = model.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_packed_linear_layers_give_the_same_numbers():
    torch.manual_seed(0)
    linear = torch.nn.Linear(48, 40).to(torch.bfloat16)
    x = torch.randn(2, 7, 48, dtype=torch.bfloat16)
    model = torch.nn.Sequential(linear)
    pack_linears(model)
    if isinstance(model[0], PackedLinear):  # torch builds without oneDNN keep nn.Linear
        torch.testing.assert_close(model(x), linear(x), rtol=0, atol=0)
    else:
        assert model[0] is linear
