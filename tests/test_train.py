import json
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

import alohakit.train as train_module
from alohakit.checkpoint import load_run
from alohakit.cli import main as cli_main
from alohakit.data.hdf5 import EpisodeFile
from alohakit.policies.act import build_act
from alohakit.policies.act_policy import ACTPolicy
from alohakit.policies.config import make_config, parse_override
from alohakit.train import TrainConfig, load_policy, train

TINY = dict(d_model=32, n_heads=2, dim_feedforward=64, enc_layers=1, dec_layers=1, vae_enc_layers=1,
            chunk_size=8, batch_size=8)


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    """Every test here on one torch thread."""


def _image_policy(**kw):
    return make_config("cpu", image_size=(32, 40), lr=1e-3, lr_backbone=1e-4, **{**TINY, **kw})


def _state_policy(**kw):
    return make_config("state", lr=3e-3, **{**TINY, **kw})


def _cfg(data, steps, **kw):
    kw.setdefault("precision", "fp32")
    return TrainConfig(data_dir=str(data), steps=steps, device="cpu", log_every=2, val_samples=16, **kw)


def _obs(path, t=3):
    ep = EpisodeFile(path)
    return {"qpos": ep.qpos[t], "images": {c: ep.image(c, t) for c in ep.cameras},
            "env_state": None if ep.env_state is None else ep.env_state[t]}


def test_state_policy_learns_and_writes_the_run(tmp_path, write_episodes):
    data = tmp_path / "data"
    write_episodes(data, [40, 25, 60, 30, 45], cameras=(), env_state_dim=7, seed=100)
    result = train(_state_policy(), _cfg(data, 250, val_every=25, seed=1), tmp_path / "run")
    losses = np.asarray(result.history["train"])[:, 1]
    assert len(losses) == 250
    assert losses[-20:].mean() < 0.2 * losses[:20].mean()
    assert result.history["val"][-1][1] < 0.5 * result.history["val"][0][1]
    run = tmp_path / "run"
    for name in ("config.json", "stats.json", "best.safetensors", "last.safetensors", "train_state.pt",
                 "loss.png"):
        assert (run / name).is_file(), name
    assert any((run / "tb").iterdir())
    info = load_run(run)
    assert info.config.env_state_dim == 7  # taken from the data
    assert len(info.data["val_episodes"]) == 1 and len(info.data["train_episodes"]) == 4
    names = [f"episode_{i}.hdf5" for i in range(5)]
    seeds = dict(zip(info.data["train_episodes"] + info.data["val_episodes"],
                     info.data["train_seeds"] + info.data["val_seeds"]))
    assert seeds == {n: 100 + i for i, n in enumerate(names)}
    assert json.loads((run / "config.json").read_text())["train"]["seed"] == 1


def test_step_seconds_is_the_median_step_after_the_first(tmp_path, write_episodes, monkeypatch):
    """What a minutes budget converts with: a step slowed by something else (here the 4th,
    50 s on a clock the test drives) does not move it, nor does the first step's warm-up."""
    data = tmp_path / "data"
    write_episodes(data, [12, 12, 12], cameras=("top",))
    real = train_module._optimizer_steps
    clock = [0.0]
    took = iter([30.0, 2.0, 3.0, 50.0, 2.0, 3.0])  # step 1 (warm-up), then steps 2-6

    def timed(run):
        for step, logs in real(run):
            clock[0] += next(took)
            yield step, logs

    monkeypatch.setattr(train_module, "_optimizer_steps", timed)
    monkeypatch.setattr(train_module.time, "perf_counter", lambda: clock[0])
    result = train(_image_policy(), _cfg(data, 6, val_every=0), tmp_path / "run")
    assert result.step_seconds == 3.0  # median of 2, 3, 50, 2, 3 (the mean would be 12)


def test_saved_checkpoint_gives_the_same_actions(tmp_path, write_episodes):
    data = tmp_path / "data"
    paths = write_episodes(data, [12, 12, 12], cameras=("top",))
    policy = _image_policy()
    result = train(policy, _cfg(data, 3, val_every=0), tmp_path / "run")
    loaded = load_policy(tmp_path / "run", "last")
    direct = ACTPolicy(result.model, policy, load_run(tmp_path / "run").stats)
    obs = _obs(paths[0])
    np.testing.assert_array_equal(loaded.select_action(obs), direct.select_action(obs))
    assert result.step_seconds > 0  # steps 2-3 timed (what a minutes budget converts with)
    assert train(policy, _cfg(data, 4, val_every=0), tmp_path / "run", resume=True).step_seconds is None  # 1 step
    # Without validation the best checkpoint is the last.
    best, last = load_file(tmp_path / "run" / "best.safetensors"), load_file(tmp_path / "run" / "last.safetensors")
    assert all(torch.equal(best[k], last[k]) for k in last)


def test_ctrl_c_then_resume_logs_the_same_losses(tmp_path, write_episodes, monkeypatch):
    data = tmp_path / "data"
    write_episodes(data, [10, 14, 9, 12], cameras=("top",))
    # Dropout on, frames read lazily by a worker process: RNG and data order must both resume.
    policy = _image_policy(dropout=0.1)
    cfg = _cfg(data, 6, val_every=4, memory_fraction=1e-12, num_workers=1)
    full = train(policy, cfg, tmp_path / "full")

    calls = {"n": 0}
    real_loss = train_module.act_loss

    def loss_then_ctrl_c(out, batch, pcfg):
        calls["n"] += 1
        if calls["n"] == 3:  # during the third step: the run must finish it, save and stop
            signal.raise_signal(signal.SIGINT)
        return real_loss(out, batch, pcfg)

    monkeypatch.setattr(train_module, "act_loss", loss_then_ctrl_c)
    with pytest.raises(KeyboardInterrupt, match="stopped at step 3"):
        train(policy, cfg, tmp_path / "cut")
    monkeypatch.setattr(train_module, "act_loss", real_loss)
    assert torch.load(tmp_path / "cut" / "train_state.pt", weights_only=True)["step"] == 3
    resumed = train(policy, cfg, tmp_path / "cut", resume=True)
    assert resumed.history["train"] == full.history["train"]  # exact equality
    assert resumed.history["val"] == full.history["val"]
    a, b = load_file(tmp_path / "full" / "last.safetensors"), load_file(tmp_path / "cut" / "last.safetensors")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_cli_resume_and_mismatch_errors(tmp_path, write_episodes, capsys):
    def refused(argv, pattern):
        # The CLI turns a ValueError into one error line and exit code 2.
        capsys.readouterr()
        assert cli_main(argv) == 2
        assert re.search(pattern, capsys.readouterr().err)

    data = tmp_path / "data"
    write_episodes(data, [9, 9, 9], cameras=("top", "angle"))
    run = tmp_path / "run"
    tiny = [f"--set={k}={v}" for k, v in TINY.items()] + ["--set=image_size=32,40", "--set=cameras=top,angle"]
    base = ["train", "--data", str(data), "--out", str(run), "--device", "cpu", "--val-every", "2", "--preset", "cpu"]
    assert cli_main(base + ["--steps", "2"] + tiny) == 0
    refused(base + ["--steps", "3"] + tiny, "already holds a run")
    # The run's own config is used on resume; conflicting options are refused.
    assert cli_main(["train", "--out", str(run), "--steps", "3", "--resume", "--device", "cpu"]) == 0
    assert torch.load(run / "train_state.pt", weights_only=True)["step"] == 3
    assert load_run(run).train["steps"] == 3  # the run's config says how far it was trained
    refused(["train", "--out", str(run), "--steps", "4", "--resume", "--set", "image_size=64,64"], r"image_size: run \(32, 40\), now \(64, 64\)")
    refused(["train", "--out", str(run), "--steps", "4", "--resume", "--set", "cameras=top"], "cameras: run")
    # Data without one of the run's cameras: the error names the file.
    other = tmp_path / "other"
    write_episodes(other, [9, 9, 9], cameras=("top",))
    refused(["train", "--data", str(other), "--out", str(run), "--steps", "4", "--resume"], r"episode_0\.hdf5: has no camera \['angle'\]")


def test_checkpoint_of_another_config_is_refused(tmp_path, write_episodes):
    data = tmp_path / "data"
    write_episodes(data, [9, 9], cameras=(), env_state_dim=7)
    train(_state_policy(), _cfg(data, 1, val_every=0, val_fraction=0.0), tmp_path / "a")
    train(_state_policy(d_model=16), _cfg(data, 1, val_every=0, val_fraction=0.0), tmp_path / "b")
    shutil.copy(tmp_path / "b" / "last.safetensors", tmp_path / "a" / "last.safetensors")
    with pytest.raises(ValueError, match="does not fit the model"):
        load_policy(tmp_path / "a", "last")
    stats = json.loads((tmp_path / "b" / "stats.json").read_text())
    stats["action"] = {"mean": [0.0] * 7, "std": [1.0] * 7}
    (tmp_path / "b" / "stats.json").write_text(json.dumps(stats))
    with pytest.raises(ValueError, match="action has size 7 in the data but the policy config needs 14"):
        load_policy(tmp_path / "b")


def test_state_preset_needs_env_state_in_every_file(tmp_path, write_episodes):
    write_episodes(tmp_path / "data", [9, 9], cameras=(), env_state_dim=7)
    write_episodes(tmp_path / "plain", [9], cameras=())
    (tmp_path / "plain" / "episode_0.hdf5").rename(tmp_path / "data" / "episode_2.hdf5")
    with pytest.raises(ValueError, match=r"episode_2\.hdf5: env_state size 0 \(0 = absent\)"):
        train(_state_policy(), _cfg(tmp_path / "data", 1), tmp_path / "run")


def test_grad_clip_and_bf16_take_effect(tmp_path, write_episodes):
    data = tmp_path / "data"
    write_episodes(data, [20, 20], cameras=(), env_state_dim=7)
    policy = _state_policy()
    cfg = dict(val_every=0, val_fraction=0.0)
    torch.manual_seed(0)
    init = build_act(policy).state_dict()

    def moved(result):
        return max((result.model.state_dict()[k] - v).abs().max().item() for k, v in init.items())

    plain = train(policy, _cfg(data, 3, **cfg), tmp_path / "plain")
    # Clipped to a norm far below Adam's eps, the updates vanish (only weight decay remains).
    clipped = train(policy, _cfg(data, 3, grad_clip=1e-12, **cfg), tmp_path / "clip")
    assert moved(plain) > 1e-3 and moved(clipped) < 1e-5
    bf16 = train(policy, _cfg(data, 3, precision="bf16", **cfg), tmp_path / "bf16")
    losses, reference = np.asarray(bf16.history["train"])[:, 1], np.asarray(plain.history["train"])[:, 1]
    assert np.all(np.isfinite(losses)) and not np.array_equal(losses, reference)
    # Step 1 is the same weights and batch in both runs: only the precision differs.
    assert losses[0] == pytest.approx(reference[0], rel=0.05)


def test_parse_override_types_and_errors():
    assert parse_override("cameras=top,angle") == ("cameras", ("top", "angle"))
    assert parse_override("cameras=") == ("cameras", ())
    assert parse_override("image_size=240x320") == ("image_size", (240, 320))
    assert parse_override("use_vae=false") == ("use_vae", False)
    assert parse_override("kl_weight=2.5") == ("kl_weight", 2.5)
    assert parse_override("chunk_size=50") == ("chunk_size", 50)
    assert parse_override("backbone_weights=none") == ("backbone_weights", None)
    with pytest.raises(ValueError, match="chunk_size"):
        parse_override("chunk_sise=50")
    with pytest.raises(ValueError, match="chunk_size is int"):
        parse_override("chunk_size=fifty")


@pytest.mark.parametrize("verb,args,message", [
    ("train", ["--out", "x", "--steps", "-5"], "--steps must be a positive integer, got -5"),
    ("train", ["--out", "x", "--steps", "5", "--set", "chunk_size=fifty"], "chunk_size is int"),
    ("train", ["--out", "x", "--steps", "5", "--data", "d"], "--preset is required: paper"),
    ("train", ["--out", "x", "--steps", "5", "--preset", "cpu", "--select", "success"],
     "--select success needs --eval-every"),
    ("eval", ["--run", "x", "--episodes", "0"], "--episodes must be a positive integer, got 0"),
])
def test_bad_options_exit_2_before_torch_is_imported(tmp_path, verb, args, message):
    code = ("import sys; from alohakit.cli import main; status = main(sys.argv[1:]); "
            "assert 'torch' not in sys.modules, 'torch was imported'; sys.exit(status)")
    proc = subprocess.run([sys.executable, "-c", code, verb, *args], cwd=tmp_path, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert f"alohakit {verb}: error: " in proc.stderr and message in proc.stderr


def test_ddp_two_processes_match_one_process(tmp_path, write_episodes):
    data = tmp_path / "data"
    write_episodes(data, [20, 30, 25, 15], cameras=(), env_state_dim=7)
    # Dropout 0 and no CVAE sampling: the only randomness left is the data order, which
    # both runs share; each rank takes half of every global batch of 8.
    common = ["--data", str(data), "--steps", "6", "--device", "cpu", "--val-every", "3", "--preset", "state",
              "--precision", "fp32",
              "--lr", "3e-3"] + [f"--set={k}={v}" for k, v in TINY.items()] + ["--set=dropout=0",
                                                                           "--set=use_vae=false"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    # The same run in this process (the CLI's defaults: val_samples 64, log_every 10).
    train(_state_policy(dropout=0.0, use_vae=False), TrainConfig(data_dir=str(data), steps=6, device="cpu",
                                                                 val_every=3, precision="fp32"), tmp_path / "one")
    subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                    "-m", "alohakit", "train", "--out", str(tmp_path / "two"), *common],
                   check=True, env=env, capture_output=True, timeout=300)
    one, two = load_file(tmp_path / "one" / "last.safetensors"), load_file(tmp_path / "two" / "last.safetensors")
    assert one.keys() == two.keys()
    for k in one:
        # Attention query/key parameters get near-zero gradients (softmax ignores a shift
        # of the keys), which Adam scales up to steps of up to lr: their rounding noise
        # (all-reduce vs one batch) moves them by a fraction of lr. Everything else agrees
        # to float precision.
        noisy = ".q_proj." in k or ".k_proj." in k
        torch.testing.assert_close(two[k], one[k], rtol=0, atol=0.1 * 3e-3 * 6 if noisy else 1e-5, msg=k)
    h1 = torch.load(tmp_path / "one" / "train_state.pt", weights_only=True)["history"]
    h2 = torch.load(tmp_path / "two" / "train_state.pt", weights_only=True)["history"]
    np.testing.assert_allclose(np.asarray(h2["train"]), np.asarray(h1["train"]), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(h2["val"]), np.asarray(h1["val"]), rtol=1e-5)
    assert not any(Path(tmp_path / "two").glob(".*.tmp"))


def test_ddp_ranks_draw_their_own_noise_and_resume_exactly(tmp_path, write_episodes):
    data = tmp_path / "data"
    write_episodes(data, [20, 30, 25, 15], cameras=(), env_state_dim=7)
    # Dropout and the CVAE on: each rank must draw its own masks and noise, and resume them.
    common = ["--data", str(data), "--device", "cpu", "--val-every", "2", "--preset", "state", "--precision",
              "fp32", "--lr", "3e-3"] + [f"--set={k}={v}" for k, v in TINY.items()] + ["--set=dropout=0.2"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}

    def torchrun(out, *extra):
        subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                        "-m", "alohakit", "train", "--out", str(out), *extra], check=True, env=env,
                       capture_output=True, timeout=300)

    torchrun(tmp_path / "full", *common, "--steps", "4")
    state = torch.load(tmp_path / "full" / "train_state.pt", weights_only=True)
    ranks = state["rng_ranks"]
    assert len(ranks) == 2 and not torch.equal(ranks[0]["torch"], ranks[1]["torch"])
    torchrun(tmp_path / "cut", *common, "--steps", "2")
    torchrun(tmp_path / "cut", "--resume", "--steps", "4", "--device", "cpu", "--val-every", "2")
    cut = torch.load(tmp_path / "cut" / "train_state.pt", weights_only=True)
    np.testing.assert_allclose(np.asarray(cut["history"]["train"]), np.asarray(state["history"]["train"]),
                               rtol=1e-6)
    np.testing.assert_allclose(np.asarray(cut["history"]["val"]), np.asarray(state["history"]["val"]), rtol=1e-6)
