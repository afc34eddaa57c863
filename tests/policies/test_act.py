"""The ACT model and its loss: shapes, CVAE, masking, the decoder-layer option, param groups."""

from __future__ import annotations

import pytest
import torch

from alohakit.policies.act import act_loss, build_act


@pytest.mark.parametrize("n_cameras", [0, 1, 2, 4])
def test_output_shapes_for_any_number_of_cameras(n_cameras, tiny_config, make_batch):
    cfg = tiny_config(cameras=tuple(f"cam{i}" for i in range(n_cameras)))
    model = build_act(cfg)
    batch = make_batch(cfg, batch_size=3)
    out = model(batch)
    assert out["action"].shape == (3, cfg.chunk_size, 14)
    assert out["mu"].shape == out["logvar"].shape == (3, 32)
    inference = model.eval()({k: v for k, v in batch.items() if k not in ("action", "is_pad")})
    assert set(inference) == {"action"}


def test_backbone_dilation_gives_four_times_the_image_tokens(tiny_config, make_batch):
    cfg = tiny_config(cameras=("top", "angle"), backbone_dilation=True)
    model = build_act(cfg)
    plain = build_act(tiny_config(cameras=("top", "angle")))
    assert model.image_pos.shape[1] == 4 * plain.image_pos.shape[1] == 2 * 4 * 4  # 64x64: 4x4 tokens a camera
    model.load_state_dict(plain.state_dict())  # the same weights: only strides and dilations differ
    assert model(make_batch(cfg, batch_size=3))["action"].shape == (3, cfg.chunk_size, 14)


def test_state_preset_reads_env_state_tokens(tiny_config, make_batch):
    cfg = tiny_config("state")
    model = build_act(cfg).eval()
    batch = make_batch(cfg, training=False)
    base = model(batch)["action"]
    batch["env_state"] = batch["env_state"] + 1.0
    assert base.shape == (2, cfg.chunk_size, 14)
    assert not torch.allclose(base, model(batch)["action"])  # the env_state token is used


def test_inference_is_deterministic_with_z_zero(tiny_config, make_batch):
    cfg = tiny_config()
    model = build_act(cfg).eval()
    batch = make_batch(cfg, training=False)
    torch.testing.assert_close(model(batch)["action"], model(batch)["action"], rtol=0, atol=0)


def test_kl_and_l1_match_a_hand_computation(tiny_config, make_batch):
    cfg = tiny_config(kl_weight=10.0)
    batch = make_batch(cfg)
    b, k = 2, cfg.chunk_size
    g = torch.Generator().manual_seed(1)
    out = {"action": torch.randn(b, k, 14, generator=g), "mu": torch.randn(b, 32, generator=g),
           "logvar": torch.randn(b, 32, generator=g)}
    loss, logs = act_loss(out, batch, cfg)
    kl = 0.0
    l1 = 0.0
    for i in range(b):
        for j in range(32):
            mu, lv = float(out["mu"][i, j]), float(out["logvar"][i, j])
            kl += 0.5 * (mu * mu + torch.exp(torch.tensor(lv)).item() - 1.0 - lv) / b
        for t in range(k):
            if not batch["is_pad"][i, t]:
                l1 += float((out["action"][i, t] - batch["action"][i, t]).abs().sum())
    l1 /= b * k * 14
    assert logs["kl"].item() == pytest.approx(kl, rel=1e-5)
    assert logs["l1"].item() == pytest.approx(l1, rel=1e-5)
    assert loss.item() == pytest.approx(l1 + 10.0 * kl, rel=1e-5)
    assert all(not v.requires_grad for v in logs.values())


def test_padded_targets_do_not_change_the_loss(tiny_config, make_batch):
    cfg = tiny_config()
    batch = make_batch(cfg)
    out = {"action": torch.randn(2, cfg.chunk_size, 14, requires_grad=True)}
    loss_a, _ = act_loss(out, batch, cfg)
    changed = dict(batch, action=batch["action"].clone())
    changed["action"][batch["is_pad"]] = float("nan")  # even nan stays out
    loss_b, _ = act_loss(out, changed, cfg)
    torch.testing.assert_close(loss_a, loss_b)
    changed["action"][~batch["is_pad"]] += 1.0
    assert act_loss(out, changed, cfg)[0] != loss_a  # unpadded targets do count


def test_cvae_encoder_ignores_padded_actions(tiny_config, make_batch):
    cfg = tiny_config()
    model = build_act(cfg).eval()  # eval: no dropout; mu and logvar are then deterministic
    batch = make_batch(cfg)
    out_a = model(batch)
    changed = dict(batch, action=batch["action"].clone())
    changed["action"][batch["is_pad"]] = 1e3
    out_b = model(changed)
    torch.testing.assert_close(out_a["mu"], out_b["mu"])
    torch.testing.assert_close(out_a["logvar"], out_b["logvar"])


def test_without_vae_there_is_no_latent_and_no_kl(tiny_config, make_batch):
    cfg = tiny_config(use_vae=False)
    model = build_act(cfg)
    batch = make_batch(cfg)
    out = model(batch)
    assert set(out) == {"action"}
    loss, logs = act_loss(out, batch, cfg)
    assert logs["kl"].item() == 0.0 and loss.item() == pytest.approx(logs["l1"].item())


@pytest.mark.parametrize("output_layer", ["first", "last"])
def test_decoder_output_layer_controls_which_layers_learn(output_layer, tiny_config, make_batch):
    cfg = tiny_config(dec_layers=3, decoder_output_layer=output_layer)
    model = build_act(cfg)
    loss, _ = act_loss(model(make_batch(cfg)), make_batch(cfg), cfg)
    loss.backward()
    for i, layer in enumerate(model.decoder.layers):
        grads = [p.grad for p in layer.parameters()]
        # (layer 0's self-attention reads zero targets, so a few of its grads are exactly 0)
        has_grad = all(g is not None for g in grads) and layer.ffn.linear1.weight.grad.abs().sum() > 0
        no_grad = all(g is None for g in grads)
        if output_layer == "last" or i == 0:
            assert has_grad, f"decoder layer {i} should learn with output_layer={output_layer}"
        else:
            assert no_grad, f"decoder layer {i} must get no gradient with output_layer='first'"


def test_param_groups_put_the_backbone_apart(tiny_config):
    cfg = tiny_config()
    model = build_act(cfg)
    groups = model.param_groups(1e-4, 1e-5, 1e-4)
    backbone = {id(p) for p in model.backbone.parameters()}
    assert {id(p) for p in groups[1]["params"]} == backbone
    assert groups[0]["lr"] == 1e-4 and groups[1]["lr"] == 1e-5
    assert sum(len(g["params"]) for g in groups) == len(list(model.parameters()))
    torch.optim.AdamW(groups, fused=True)  # the trainer's optimizer accepts them
    assert len(build_act(tiny_config("state")).param_groups(1e-4, 1e-5, 0.0)) == 1


def test_wrong_image_shape_is_refused_with_the_expected_shape(tiny_config, make_batch):
    cfg = tiny_config(cameras=("top", "angle"))
    batch = make_batch(cfg)
    batch["images"] = batch["images"][:, :1]
    with pytest.raises(ValueError, match=r"expects images of shape \(B, 2, 3, 64, 64\)"):
        build_act(cfg)(batch)


def test_state_dict_keys_are_stable(tiny_config):
    model = build_act(tiny_config(dec_layers=1))
    keys = set(model.state_dict())
    # torchvision's names for the backbone (so its weights load), no cached position tables
    assert "backbone.body.layer4.1.bn2.running_var" in keys and "backbone.body.conv1.weight" in keys
    assert "encoder.layers.0.self_attn.q_proj.weight" in keys and "decoder.layers.0.cross_attn.v_proj.bias" in keys
    assert "vae_encoder.layers.0.ffn.linear1.weight" in keys and "query_pos.weight" in keys
    assert not any("image_pos" in k or "vae_pos" in k for k in keys)
