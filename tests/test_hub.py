"""--from-hub REPO_ID (alohakit.hub): datasets for train and convert, checkpoints for
import-lerobot, read from a local folder laid out as the Hugging Face Hub's cache
(HF_HUB_CACHE/datasets--org--name/snapshots/<rev>/..., refs/main) with HF_HUB_OFFLINE=1, as
these machines have no network; snapshot_download takes the same path where there is one,
after downloading into that cache."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from alohakit.checkpoint import load_run
from alohakit.cli import EXIT_BAD_INPUT, EXIT_UNREACHABLE, main
from alohakit.data.hdf5 import read_episode

REV = "0123456789abcdef0123456789abcdef01234567"
TINY = ["d_model=32", "n_heads=2", "dim_feedforward=64", "enc_layers=1", "dec_layers=1", "vae_enc_layers=1",
        "chunk_size=8", "batch_size=4", "image_size=36,48"]


@pytest.fixture
def hub(tmp_path, monkeypatch):
    """An offline hub cache; ``hub(kind, "org/name")`` makes a cached repo and returns its snapshot folder."""
    from huggingface_hub import constants

    cache = tmp_path / "hf_cache"
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(cache))

    def repo(kind: str, repo_id: str) -> Path:
        folder = cache / f"{kind}s--{repo_id.replace('/', '--')}"
        (folder / "refs").mkdir(parents=True)
        (folder / "refs" / "main").write_text(REV)
        snapshot = folder / "snapshots" / REV
        snapshot.mkdir(parents=True)
        return snapshot

    return repo


def test_convert_and_train_from_hub_then_import_the_checkpoint_from_hub(tmp_path, hub, write_episodes,
                                                                        one_torch_thread):
    # An ACT dataset on the hub, converted to LeRobot; that LeRobot dataset on the hub, back to ACT.
    act = hub("dataset", "org/act_cube")
    write_episodes(act, [14, 11], cameras=("top",), image_hw=(48, 64), seed=3)
    assert main(["convert", "--from-hub", "org/act_cube", str(tmp_path / "lr"), "--to", "lerobot",
                 "--no-progress"]) == 0
    shutil.copytree(tmp_path / "lr", hub("dataset", "org/lr_cube"), dirs_exist_ok=True)
    assert main(["convert", "--from-hub", f"org/lr_cube@{REV}", str(tmp_path / "back"), "--to", "act",
                 "--no-progress"]) == 0
    a, b = read_episode(act / "episode_1.hdf5"), read_episode(tmp_path / "back" / "episode_1.hdf5")
    assert np.array_equal(a.qpos, b.qpos) and np.array_equal(a.action, b.action)

    # Training reads the cached LeRobot folder as it is.
    run = tmp_path / "run"
    assert main(["train", "--from-hub", "org/lr_cube", "--out", str(run), "--steps", "2", "--device", "cpu",
                 "--preset", "cpu", "--val-every", "0"] + [f"--set={o}" for o in TINY]) == 0
    data = json.loads((run / "config.json").read_text())["data"]
    assert Path(data["dir"]) == (act.parents[2] / "datasets--org--lr_cube" / "snapshots" / REV).resolve()
    assert data["format"] == "lerobot"

    # Its LeRobot export as a model repo on the hub, imported as a run.
    assert main(["export", "--run", str(run), "--to", "lerobot", str(tmp_path / "exported")]) == 0
    shutil.copytree(tmp_path / "exported", hub("model", "org/act_policy"), dirs_exist_ok=True)
    assert main(["import-lerobot", "--from-hub", "org/act_policy", "--out", str(tmp_path / "imported")]) == 0
    assert load_run(tmp_path / "imported").config.chunk_size == 8


def test_from_hub_refusals(tmp_path, hub, capsys):
    out = str(tmp_path / "out")
    assert main(["convert", "--from-hub", "org/not_cached", out, "--to", "act"]) == EXIT_UNREACHABLE
    assert "not in the hub cache" in capsys.readouterr().err
    assert main(["convert", "--from-hub", "no_slash", out, "--to", "act"]) == EXIT_BAD_INPUT
    assert "ORG/NAME" in capsys.readouterr().err
    assert main(["convert", str(tmp_path), out, "--from-hub", "org/x", "--to", "act"]) == EXIT_BAD_INPUT
    assert main(["import-lerobot", "--out", out]) == EXIT_BAD_INPUT
    assert main(["train", "--data", str(tmp_path), "--from-hub", "org/x", "--out", out]) == EXIT_BAD_INPUT
    assert "not both" in capsys.readouterr().err
