"""Presets that say what they are, backbone norms that train, precision auto, and losses
logged and plotted term by term."""

import json
import re

import numpy as np
import pytest
import torch

from alohakit.cli import main as cli_main
from alohakit.data.hdf5 import EpisodeFile
from alohakit.devices import has_fast_bf16, resolve_precision
from alohakit.policies.act import build_act
from alohakit.policies.config import make_config, preset_warning
from alohakit.train import TrainConfig, load_policy, train

TINY = dict(d_model=32, n_heads=2, dim_feedforward=64, enc_layers=1, vae_enc_layers=1, chunk_size=8, batch_size=8)


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    """Every test here on one torch thread."""


def _cfg(data, steps, **kw):
    kw.setdefault("precision", "fp32")
    return TrainConfig(data_dir=str(data), steps=steps, device="cpu", log_every=1, val_samples=8, **kw)


def test_paper_original_is_the_original_codes_effective_model():
    cfg = make_config("paper-original")
    assert (cfg.dec_layers, cfg.lr, cfg.lr_backbone, cfg.backbone_norm) == (1, 1e-5, 1e-5, "frozen")
    # The original's 7 layers read at the first are the same function as one layer.
    seven = build_act(make_config("paper", cameras=(), env_state_dim=7, dec_layers=7, decoder_output_layer="first",
                                  **TINY)).eval()
    one = build_act(make_config("paper-original", cameras=(), env_state_dim=7, **TINY)).eval()
    state = {k: v for k, v in seven.state_dict().items() if not re.match(r"decoder\.layers\.[1-6]\.", k)}
    one.load_state_dict(state)
    batch = {"qpos": torch.randn(2, 14), "env_state": torch.randn(2, 7)}
    torch.testing.assert_close(one(batch)["action"], seven(batch)["action"])


def test_paper_presets_without_imagenet_weights_warn():
    for preset in ("paper", "paper-original"):
        assert "meant to start from ImageNet weights" in preset_warning(preset, make_config(preset))
        assert preset_warning(preset, make_config(preset, backbone_weights="w.pth")) is None
    assert preset_warning("cpu", make_config("cpu")) is None
    assert preset_warning("paper", make_config("paper", cameras=())) is None  # no backbone


@pytest.mark.parametrize("norm", ["group", "batch"])
def test_trainable_backbone_norms_train_and_roll_out(tmp_path, write_episodes, norm):
    data = tmp_path / "data"
    paths = write_episodes(data, [10, 10], cameras=("top",))
    act = make_config("cpu", image_size=(32, 40), backbone_norm=norm, dec_layers=1, **TINY)
    result = train(act, _cfg(data, 2, val_every=0, val_fraction=0.0), tmp_path / "run")
    model = result.model
    layer = model.backbone.body.bn1
    assert isinstance(layer, torch.nn.GroupNorm if norm == "group" else torch.nn.BatchNorm2d)
    assert not torch.equal(layer.weight, torch.ones_like(layer.weight))  # the affine weights trained
    policy = load_policy(tmp_path / "run", "last")
    ep = EpisodeFile(paths[0])
    obs = {"qpos": ep.qpos[0], "images": {"top": ep.image("top", 0)}}
    chunk = policy.predict_chunk(obs)
    # The inference copy (folded batch norm, or GroupNorm as it is) computes the model's eval function.
    model.eval()
    with torch.no_grad():
        direct = model(policy._batch(obs))["action"][0].numpy()
    stats = load_stats(tmp_path / "run")
    mean, std = np.asarray(stats["mean"]), np.asarray(stats["std"])
    np.testing.assert_allclose(chunk, direct * std + mean, rtol=1e-4, atol=1e-4)


def load_stats(run):
    return json.loads((run / "stats.json").read_text())["action"]


def test_precision_auto_is_resolved_stored_and_held_on_resume(tmp_path, write_episodes, capsys):
    data = tmp_path / "data"
    write_episodes(data, [12, 12, 12], cameras=(), env_state_dim=7)
    run = tmp_path / "run"
    tiny = [f"--set={k}={v}" for k, v in TINY.items()] + ["--set=dec_layers=1"]
    base = ["train", "--data", str(data), "--out", str(run), "--device", "cpu", "--val-every", "1",
            "--preset", "state", *tiny]
    assert cli_main(base + ["--steps", "1"]) == 0
    stored = json.loads((run / "config.json").read_text())["train"]["precision"]
    assert stored == resolve_precision("auto", torch.device("cpu")) and stored in ("fp32", "bf16")
    other = "fp32" if stored == "bf16" else "bf16"
    capsys.readouterr()
    assert cli_main(["train", "--out", str(run), "--steps", "2", "--resume", "--precision", other]) == 2
    assert f"precision: run {stored!r}, now {other!r}" in capsys.readouterr().err
    assert cli_main(["train", "--out", str(run), "--steps", "2", "--resume"]) == 0  # the run's own precision


def test_resolve_precision(monkeypatch):
    import alohakit.devices as devices

    cpu = torch.device("cpu")
    assert resolve_precision("fp32", cpu) == "fp32" and resolve_precision("bf16", cpu) == "bf16"
    monkeypatch.setattr(devices, "has_fast_bf16", lambda device: True)
    assert resolve_precision("auto", cpu) == "bf16"
    monkeypatch.setattr(devices, "has_fast_bf16", lambda device: False)
    assert resolve_precision("auto", cpu) == "fp32"
    with pytest.raises(ValueError, match="precision must be one of"):
        resolve_precision("fp16", cpu)


@pytest.mark.parametrize("amx, avx512_bf16, expected", [(True, False, True), (False, True, True), (False, False, False)])
def test_a_cpu_has_fast_bf16_with_amx_or_avx512_bf16(monkeypatch, amx, avx512_bf16, expected):
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16)
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "AVX512")
    assert has_fast_bf16(torch.device("cpu")) is expected


def test_l1_and_kl_are_logged_apart_and_the_summary_compares_like_with_like(tmp_path, write_episodes):
    data = tmp_path / "data"
    write_episodes(data, [20, 20, 20, 20, 20], cameras=(), env_state_dim=7)
    act = make_config("state", dec_layers=1, **TINY)
    result = train(act, _cfg(data, 4, val_every=2), tmp_path / "run")
    for row in result.history["train"] + result.history["val"]:
        step, loss, l1, kl = row
        assert loss == pytest.approx(l1 + act.kl_weight * kl, rel=1e-5)
    text = result.summary()
    assert re.search(r"train \(mean of the last 4 steps\): loss [\d.]+, l1 [\d.]+, kl [\d.]+", text)
    assert re.search(r"validation at step \d \(lowest loss\): loss [\d.]+, l1 [\d.]+, kl [\d.]+", text)
    assert (tmp_path / "run" / "loss.png").stat().st_size > 0


def test_action_offset_pairs_obs_t_with_action_t_plus_offset(tmp_path, write_episodes):
    from alohakit.data.dataset import ChunkDataset
    from alohakit.data.stats import compute_stats

    paths = write_episodes(tmp_path, [6, 5], cameras=("top",), image_hw=(32, 40))
    eps = [EpisodeFile(p) for p in paths]
    stats = compute_stats({"qpos": [e.qpos for e in eps], "action": [e.action for e in eps]})
    kw = dict(cameras=("top",), image_size=(32, 40), chunk_size=3, stats=stats, use_env_state=False)
    for in_memory in (True, False):
        plain = ChunkDataset(paths, in_memory=in_memory, **kw)
        shifted = ChunkDataset(paths, in_memory=in_memory, action_offset=1, **kw)
        assert len(plain) == 11 and len(shifted) == 9
        b0, b1 = plain.__getitems__([6, 7]), shifted.__getitems__([5])  # episode 1, t = 0 (and 1)
        assert torch.equal(b1["qpos"][0], b0["qpos"][0]) and torch.equal(b1["images"][0], b0["images"][0])
        torch.testing.assert_close(b1["action"][0, :2], b0["action"][1, :2])  # action[t+1..]
    with pytest.raises(ValueError, match="action_offset must be an integer >= 0"):
        TrainConfig(data_dir="d", steps=1, action_offset=-1)
