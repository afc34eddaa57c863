"""RT-1: shapes for 1-4 cameras, bins, learning, causal frames, first steps, save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from alohakit.policies.baselines.configs import load_baseline, make_baseline_config, save_baseline
from alohakit.policies.baselines.rt1 import RT1Policy, build_rt1, rt1_loss

STATS = {"qpos": {"mean": [0.0] * 14, "std": [1.0] * 14}, "action": {"mean": [0.0] * 14, "std": [1.0] * 14}}
CAMS = ("top", "left_wrist", "right_wrist", "angle")


def tiny(n_cameras: int = 1, **overrides):
    small = dict(cameras=CAMS[:n_cameras], image_size=(32, 32), history=3, vit_dim=16, vit_dim_conv_stem=8,
                 vit_depth=(1,), vit_dim_head=8, window_size=2, depth=1, heads=2, dim_head=8, action_bins=16,
                 num_tokens=2, instruction_dim=8)
    return make_baseline_config("rt1", "cpu", **{**small, **overrides})


def batch_of(cfg, b: int = 2, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    h, n = cfg.history, len(cfg.cameras)
    images = torch.randint(0, 256, (b, h, n, 3, *cfg.image_size), generator=g, dtype=torch.uint8)
    action = images.float().mean(dim=(2, 3, 4, 5))[..., None].repeat(1, 1, 14) / 64 - 2  # seen in the frame
    return {"history_images": images, "history_qpos": torch.randn(b, h, 14, generator=g), "history_action": action,
            "history_pad": torch.tensor([[True] + [False] * (h - 1)] * b)}


def test_paper_preset_matches_the_table():
    cfg = make_baseline_config("rt1", "paper")
    assert (cfg.history, cfg.depth, cfg.heads, cfg.dim_head, cfg.action_bins, cfg.num_tokens) == (6, 6, 8, 64, 256, 8)
    assert (cfg.vit_dim_head, cfg.window_size, cfg.cond_drop_prob, cfg.lr, cfg.batch_size) == (32, 7, 0.2, 1e-5, 2)
    with pytest.raises(ValueError, match="multiples"):
        make_baseline_config("rt1", "paper", image_size=(240, 320))


@pytest.mark.parametrize("n_cameras", [1, 2, 3, 4])
def test_output_shapes_for_1_to_4_cameras(n_cameras):
    cfg = tiny(n_cameras)
    model = build_rt1(cfg)
    batch = batch_of(cfg)
    out = model(batch)
    assert out["logits"].shape == (2, 3, 14, 16) and out["target_bins"].shape == (2, 3, 14)
    loss, logs = rt1_loss(out, batch, cfg)
    assert torch.isfinite(loss) and set(logs) == {"ce", "loss"}


def test_bins_round_trip_within_half_a_bin():
    model = build_rt1(tiny())
    actions = torch.randn(200, 14)
    model.fit_bins(actions.numpy())
    back = model.undiscretize(model.discretize(actions))
    width = (model.action_high - model.action_low) / 15
    assert torch.all((back - actions).abs() <= width / 2 + 1e-5)
    assert model.discretize(actions).min() == 0 and model.discretize(actions).max() == 15


def test_training_drives_the_loss_down_and_frames_are_causal(descend):
    torch.manual_seed(0)
    cfg = tiny(1, lr=3e-3, cond_drop_prob=0.0, vit_dropout=0.0)
    model = build_rt1(cfg)
    batch = batch_of(cfg, b=4)
    model.fit_bins(batch["history_action"].reshape(-1, 14).numpy())
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    first, last = descend(lambda: rt1_loss(model(batch), batch, cfg)[0], opt, 60)
    assert last < 0.5 * first
    model.eval()
    changed = {**batch, "history_images": batch["history_images"].clone()}
    changed["history_images"][:, -1] = 0  # the last frame must not change earlier frames' outputs
    a, b = model(batch)["logits"], model(changed)["logits"]
    torch.testing.assert_close(a[:, :-1], b[:, :-1])
    assert not torch.allclose(a[:, -1], b[:, -1])


def _obs(seed: int, cameras) -> dict:
    rng = np.random.default_rng(seed)
    return {"qpos": rng.normal(size=14), "images": {c: rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
                                                    for c in cameras}}


def test_first_steps_repeat_the_first_frame_and_save_load_gives_identical_actions(tmp_path):
    cfg = tiny(2)
    model = build_rt1(cfg)
    save_baseline(tmp_path, "rt1", model, cfg)
    loaded, _ = load_baseline(tmp_path)
    policies = [RT1Policy(m, cfg, STATS) for m in (model, loaded)]
    first = policies[0].select_action(_obs(0, cfg.cameras))
    io = policies[0].io
    window = {"history_images": io.images(_obs(0, cfg.cameras))[:, None].expand(1, 3, -1, -1, -1, -1),
              "history_qpos": io.qpos(_obs(0, cfg.cameras))[:, None].expand(1, 3, -1)}
    with torch.no_grad():
        expected = io.action(model.eval().undiscretize(model(window)["logits"][0, -1].argmax(-1)))
    np.testing.assert_array_equal(first, expected)
    assert policies[1].select_action(_obs(0, cfg.cameras)).tolist() == first.tolist()
    for t in range(1, 5):
        a, b = (p.select_action(_obs(t, cfg.cameras)) for p in policies)
        np.testing.assert_array_equal(a, b)
    policies[0].reset()
    np.testing.assert_array_equal(policies[0].select_action(_obs(0, cfg.cameras)), first)


def test_cached_frame_tokens_give_the_full_window_forward():
    """RT1Policy runs each frame through MaxViT once and keeps its tokens; over a rollout
    longer than the window (the padded first steps included) the logits are those of the
    whole window's forward."""
    cfg = tiny(2)
    model = build_rt1(cfg).eval()
    policy = RT1Policy(model, cfg, STATS)
    frames, qpos = [], []
    for t in range(6):
        obs = _obs(t, cfg.cameras)
        frames.append(policy.io.images(obs)[0])
        qpos.append(policy.io.qpos(obs)[0])
        window = [max(0, t - 2 + i) for i in range(3)]  # the first frame repeated while the window fills
        with torch.no_grad():
            want = model({"history_images": torch.stack([frames[i] for i in window])[None],
                          "history_qpos": torch.stack([qpos[i] for i in window])[None]})["logits"]
        action = policy.select_action(obs)
        kept = list(policy.tokens._items)  # the policy's window, padded as ObservationHistory pads it
        tokens = torch.stack([kept[0]] * (3 - len(kept)) + kept)
        with torch.no_grad():
            got = policy.model.logits_from_tokens(tokens[None], torch.stack([qpos[i] for i in window])[None])
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(action, policy.io.action(model.undiscretize(want[0, -1].argmax(-1))))
