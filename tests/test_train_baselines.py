"""`alohakit train --policy NAME` for the paper's baselines: the run files, a Policy from
`load_policy` that gives finite actions and the same ones after a reload, resume that keeps
a finished stage, and `alohakit eval` on a ConvMLP run."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from alohakit.checkpoint import load_policy, load_run
from alohakit.cli import main as cli_main
from alohakit.data.dataset import ChunkDataset
from alohakit.data.hdf5 import EpisodeFile
from alohakit.policies.base import Policy

BYOL = ["byol.epochs=1", "byol.batch_size=4", "byol.projection_size=8", "byol.projection_hidden_size=16"]
TINY = {
    "convmlp": ["image_size=32,40", "chunk_size=4", "hidden_dim=16", "reduce_channels=8", "batch_size=4"],
    "vinn": ["image_size=32,40", "chunk_size=4", "k_candidates=1,2,4", "k=1", *BYOL],
    "bet": ["image_size=32,40", "history=3", "n_layers=1", "n_heads=2", "d_model=16", "n_bins=4", "dropout=0",
            "batch_size=4", *BYOL],
    "rt1": ["image_size=32,32", "history=2", "vit_dim=16", "vit_dim_conv_stem=8", "vit_depth=1", "vit_dim_head=8",
            "window_size=2", "depth=1", "heads=2", "dim_head=8", "action_bins=16", "num_tokens=2",
            "instruction_dim=8", "batch_size=2"],
}
LOGS = {"convmlp": 3, "bet": 4, "rt1": 3}  # step + the loss logs of each history row


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    """Every test here on one torch thread."""


@pytest.fixture
def data(tmp_path, write_episodes):
    folder = tmp_path / "data"
    write_episodes(folder, [10, 12, 9], cameras=("top",))
    return folder


def _train(name, data, out, *extra):
    argv = ["train", "--policy", name, "--data", str(data), "--out", str(out), "--device", "cpu",
            "--val-every", "2", *(f"--set={t}" for t in TINY[name]), *extra,
            *([] if "--preset" in extra else ["--preset", "cpu"])]
    return cli_main(argv + ([] if name == "vinn" or "--steps" in extra else ["--steps", "3"]))


def _obs(path, t):
    with EpisodeFile(path) as ep:
        return {"qpos": ep.qpos[t], "images": {c: ep.image(c, t) for c in ep.cameras}}


def _actions(policy, data, steps=4):
    policy.reset()
    return np.stack([policy.select_action(_obs(data / "episode_0.hdf5", t)) for t in range(steps)])


@pytest.mark.parametrize("name", ["convmlp", "vinn", "bet", "rt1"])
def test_train_writes_the_run_and_load_policy_acts(tmp_path, data, name):
    run = tmp_path / "run"
    assert _train(name, data, run) == 0
    config = json.loads((run / "config.json").read_text())
    assert config["policy"] == name and set(config) >= {"config", "train", "data"}
    assert sorted(config["data"]["train_episodes"] + config["data"]["val_episodes"]) == [
        f"episode_{i}.hdf5" for i in range(3)]
    for file in ("stats.json", "best.safetensors", "last.safetensors", "loss.png"):
        assert (run / file).is_file(), file
    info = load_run(run)
    assert info.name == name and type(info.config).__name__.lower().startswith(name[:3])
    if name in ("vinn", "bet"):  # the BYOL stage: its own run directory, marked done
        assert set(config["stages"]) == {"byol"} and info.stages["byol"].cameras == info.config.cameras
        for file in ("model.safetensors", "config.json", "last.safetensors", "train_state.pt"):
            assert (run / "byol" / file).is_file(), file
    else:
        state = torch.load(run / "train_state.pt", weights_only=True)
        assert state["step"] == 3 and len(state["history"]["train"][0]) == LOGS[name]
        assert any((run / "tb").iterdir())
    policy = load_policy(run, "best")
    assert isinstance(policy, Policy)
    first = _actions(policy, data)
    assert first.shape == (4, 14) and np.isfinite(first).all()
    np.testing.assert_array_equal(_actions(policy, data), first)  # reset() restarts the rollout
    np.testing.assert_array_equal(_actions(load_policy(run, "best"), data), first)  # and after a reload


def test_resume_keeps_the_finished_byol_stage(tmp_path, data):
    run = tmp_path / "run"
    assert _train("bet", data, run) == 0
    byol = (run / "byol" / "model.safetensors").stat().st_mtime_ns
    assert _train("bet", data, run, "--steps", "3") == 2  # a run is there: --resume or a new --out
    assert cli_main(["train", "--policy", "bet", "--out", str(run), "--steps", "5", "--resume",
                     "--device", "cpu", "--val-every", "2"]) == 0
    assert (run / "byol" / "model.safetensors").stat().st_mtime_ns == byol
    assert torch.load(run / "train_state.pt", weights_only=True)["step"] == 5
    # resuming as another policy names the run's
    assert cli_main(["train", "--policy", "rt1", "--out", str(run), "--steps", "6", "--resume"]) == 2


def test_the_stage_encodes_its_frames_once_for_every_run_on_it(tmp_path, data, monkeypatch):
    from alohakit.policies.baselines.byol import ImageEncoder

    shared = tmp_path / "byol"
    assert _train("bet", data, tmp_path / "bet", "--byol-dir", str(shared)) == 0
    saved = {split: dict(np.load(shared / f"features_{split}.npz")) for split in ("train", "val")}
    key = json.loads(str(saved["train"]["key"]))
    assert [n for _, n in key["episodes"]] and key["image_size"] == [32, 40] and key["cameras"] == ["top"]
    assert len(saved["train"]["features"]) == sum(n for _, n in key["episodes"])

    def refuse(*args, **kwargs):
        raise AssertionError("encoded again")

    original = ImageEncoder.encode_dataset
    monkeypatch.setattr(ImageEncoder, "encode_dataset", refuse)
    read = []  # frames whose images were decoded, per call
    reader = ChunkDataset._read_images
    monkeypatch.setattr(ChunkDataset, "_read_images", lambda self, idx: read.append(len(idx)) or reader(self, idx))
    monkeypatch.setattr(ChunkDataset, "_decode_all", refuse)
    resume = ["train", "--policy", "bet", "--out", str(tmp_path / "bet"), "--resume", "--device", "cpu",
              "--val-every", "2"]
    assert cli_main([*resume, "--steps", "5"]) == 0  # the stage's features
    assert read == []  # and no image decoded for them
    assert not (tmp_path / "bet" / "byol").exists()  # --resume continues on the stage the run began with
    assert cli_main([*resume, "--steps", "6", "--byol-dir", str(tmp_path / "other")]) == 2  # not another one
    assert _train("vinn", data, tmp_path / "vinn", "--byol-dir", str(shared)) == 0  # VINN's memory: the same
    assert 0 < sum(read) <= 12  # only its validation batch's images, of the one validation episode
    vinn = load_policy(tmp_path / "vinn", "best").model
    np.testing.assert_array_equal(vinn.mem_features.numpy(), saved["train"]["features"])
    # features of other encoder weights are not taken: encoded again, into the same numbers
    np.savez(shared / "features_train.npz", features=saved["train"]["features"],
             key=np.array(json.dumps({**key, "digest": "other"})))
    calls = []
    monkeypatch.setattr(ImageEncoder, "encode_dataset", lambda self, ds, **kw: calls.append(ds) or original(self, ds, **kw))
    assert cli_main([*resume, "--steps", "7"]) == 0
    assert len(calls) == 1  # the training frames; the validation features were still good
    again = np.load(shared / "features_train.npz")
    assert json.loads(str(again["key"])) == key
    np.testing.assert_array_equal(again["features"], saved["train"]["features"])


def test_a_shared_byol_stage_is_trained_once_and_refused_for_other_settings(tmp_path, data):
    shared = tmp_path / "byol"
    assert _train("vinn", data, tmp_path / "vinn", "--byol-dir", str(shared)) == 0
    assert not (tmp_path / "vinn" / "byol").exists()
    stage = json.loads((shared / "stage.json").read_text())
    assert stage["seed"] == 0 and stage["byol"]["epochs"] == 1 and len(stage["train_episodes"]) == 2
    trained = (shared / "model.safetensors").stat().st_mtime_ns
    assert _train("bet", data, tmp_path / "bet", "--byol-dir", str(shared)) == 0  # the same stage: kept
    assert (shared / "model.safetensors").stat().st_mtime_ns == trained
    vinn, bet = load_policy(tmp_path / "vinn", "best"), load_policy(tmp_path / "bet", "best")
    for a, b in zip(vinn.model.encoder.state_dict().values(), bet.model.encoder.state_dict().values()):
        assert torch.equal(a, b)
    # another seed is another BYOL training: refused, naming what differs
    assert _train("vinn", data, tmp_path / "other", "--byol-dir", str(shared), "--seed", "1") == 2
    assert not (tmp_path / "other" / "best.safetensors").exists()
    assert _train("convmlp", data, tmp_path / "c", "--byol-dir", str(shared)) == 2  # it has no BYOL stage


def test_eval_runs_a_convmlp_run_and_refuses_ensembling_for_rt1(tmp_path, data, capsys):
    run = tmp_path / "run"
    assert _train("convmlp", data, run) == 0
    data.rename(tmp_path / "moved")  # its episodes name a synthetic task: eval takes --task and the config's size
    base = ["eval", "--run", str(run), "--task", "transfer_cube", "--episodes", "1", "--episode-len", "5",
            "--workers", "1", "--videos", "0"]
    assert cli_main(base + ["--temporal-ensemble", "0.01"]) == 0
    results = json.loads((run / "eval_best_te0.01.json").read_text())
    assert results["episodes"] == 1 and results["settings"]["chunk_size"] == 4
    rt1 = tmp_path / "rt1"
    assert _train("rt1", tmp_path / "moved", rt1) == 0
    capsys.readouterr()
    assert cli_main(["eval", "--run", str(rt1), "--task", "transfer_cube", "--temporal-ensemble", "0.01"]) == 2
    assert "--temporal-ensemble needs a policy that predicts action chunks; rt1" in capsys.readouterr().err


def test_bad_policy_exits_2_with_the_valid_names_before_torch(tmp_path):
    code = ("import sys; from alohakit.cli import main; status = main(sys.argv[1:]); "
            "assert 'torch' not in sys.modules, 'torch was imported'; sys.exit(status)")
    for args, message in ((["--policy", "bc"], "choose from 'act', 'convmlp', 'vinn', 'bet', 'rt1'"),
                          (["--policy", "bet", "--preset", "state"], "bet has the presets cpu, paper"),
                          (["--policy", "rt1", "--set", "n_bins=4"], "FIELD one of"),
                          (["--policy", "convmlp", "--set", "byol.epochs=1"], "only vinn and bet have a BYOL")):
        proc = subprocess.run([sys.executable, "-c", code, "train", "--out", "x", "--steps", "2", *args],
                              cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, proc.stderr
        assert "alohakit train: error: " in proc.stderr and message in proc.stderr, proc.stderr
