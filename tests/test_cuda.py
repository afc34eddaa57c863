"""The CUDA path of training, inference and evaluation. Skipped where torch sees no CUDA GPU
(this project's CI has none); on a GPU machine: `python -m pytest -q tests/test_cuda.py`."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from alohakit.checkpoint import load_run
from alohakit.data.hdf5 import EpisodeFile, write_episode
from alohakit.evaluate_run import run_eval
from alohakit.policies.act import build_act
from alohakit.policies.act_policy import ACTPolicy
from alohakit.policies.config import make_config
from alohakit.scripted import scripted_episode
from alohakit.sim import SimSpec
from alohakit.train import TrainConfig, load_policy, train

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")

SMALL = dict(image_size=(48, 64), d_model=64, n_heads=2, dim_feedforward=128, enc_layers=1, dec_layers=2,
             vae_enc_layers=1, chunk_size=10, batch_size=8, lr=1e-3, lr_backbone=1e-4)


def _relative_error(got: torch.Tensor, want: torch.Tensor) -> float:
    return float((got - want).norm() / want.norm())


def test_the_model_on_cuda_computes_what_it_computes_on_the_cpu():
    cfg = make_config("cpu", **SMALL)
    torch.manual_seed(0)
    model = build_act(cfg).eval()
    g = torch.Generator().manual_seed(1)
    batch = {"qpos": torch.randn(4, 14, generator=g),
             "images": torch.randint(0, 256, (4, 1, 3, 48, 64), generator=g, dtype=torch.uint8)}
    with torch.no_grad():
        want = model(batch)["action"]
        got = model.cuda()({k: v.cuda() for k, v in batch.items()})["action"].cpu()
        with torch.autocast("cuda", dtype=torch.bfloat16):
            got_bf16 = model({k: v.cuda() for k, v in batch.items()})["action"].float().cpu()
    assert _relative_error(got, want) < 1e-2  # cuDNN may convolve in TF32
    assert _relative_error(got_bf16, want) < 5e-2


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_training_on_cuda_learns_and_its_checkpoint_runs_on_the_cpu(tmp_path, write_episodes, precision):
    paths = write_episodes(tmp_path / "data", [30, 30, 30, 30], image_hw=(48, 64))
    cfg = make_config("cpu", **SMALL)
    result = train(cfg, TrainConfig(data_dir=str(tmp_path / "data"), steps=150, device="cuda", precision=precision,
                                    val_every=50, log_every=5, val_samples=16), tmp_path / "run")
    losses = np.asarray(result.history["train"])[:, 1]
    assert losses[-10:].mean() < 0.5 * losses[:10].mean()
    assert next(result.model.parameters()).device.type == "cuda"
    with EpisodeFile(paths[0]) as ep:
        obs = {"qpos": ep.qpos[3], "images": {c: ep.image(c, 3) for c in ep.cameras}}
    on_cpu = load_policy(tmp_path / "run", "last", device="cpu").select_action(obs)
    on_gpu = load_policy(tmp_path / "run", "last", device="cuda").select_action(obs)
    direct = ACTPolicy(result.model, cfg, load_run(tmp_path / "run").stats, device="cuda").select_action(obs)
    np.testing.assert_allclose(on_gpu, direct, atol=1e-5)
    np.testing.assert_allclose(on_cpu, on_gpu, atol=2e-2 * max(1.0, float(np.abs(on_cpu).max())))


def test_eval_rolls_out_a_cuda_policy_in_the_sim(tmp_path):
    spec = SimSpec("transfer_cube", cameras=("top",), height=48, width=64)
    for i in range(3):
        episode, info = scripted_episode(spec, i)
        assert info["success"]
        (tmp_path / "data").mkdir(exist_ok=True)
        write_episode(tmp_path / "data" / f"episode_{i}.hdf5", episode)
    train(make_config("cpu", **SMALL), TrainConfig(data_dir=str(tmp_path / "data"), steps=5, device="cuda",
                                                  val_every=0), tmp_path / "run")
    results = run_eval(tmp_path / "run", episodes=2, checkpoint="last", temporal_ensemble=0.01, videos=0,
                       device="cuda", out=tmp_path / "eval.json")
    assert results["episodes"] == 2 and 0.0 <= results["success_rate"] <= 1.0
    assert (tmp_path / "eval.json").is_file()
