"""Training straight from a LeRobot v3.0 folder: same split and stats as training on the
HDF5 originals, run files that name the folder and its episodes, a loadable policy."""

import json

import numpy as np
import pytest

from alohakit.checkpoint import load_run
from alohakit.cli import main as cli_main
from alohakit.data.dataset import ChunkDataset, open_readers
from alohakit.data.lerobot import convert
from alohakit.evaluate_run import training_data
from alohakit.train import load_policy

TINY = ["d_model=32", "n_heads=2", "dim_feedforward=64", "enc_layers=1", "dec_layers=1", "vae_enc_layers=1",
        "chunk_size=8", "batch_size=4", "image_size=36,48"]


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    """Every test here on one torch thread."""


@pytest.fixture
def folders(tmp_path, write_episodes):
    act = tmp_path / "act"
    write_episodes(act, [14, 11, 16], cameras=("top",), image_hw=(48, 64), seed=7)
    convert(act, tmp_path / "lerobot", to="lerobot", progress=False)
    return act, tmp_path / "lerobot"


def _train(data, run):
    args = ["train", "--data", str(data), "--out", str(run), "--steps", "3", "--device", "cpu",
            "--preset", "cpu", "--val-every", "0"]
    assert cli_main(args + [f"--set={o}" for o in TINY]) == 0


def test_train_on_a_lerobot_folder_matches_the_hdf5_originals(tmp_path, folders):
    act, lerobot = folders
    _train(act, tmp_path / "run_act")
    _train(lerobot, tmp_path / "run_lerobot")
    a, b = load_run(tmp_path / "run_act"), load_run(tmp_path / "run_lerobot")
    for key in ("qpos", "action"):  # the numbers survive conversion bit-exactly
        assert a.stats[key] == b.stats[key]
    data = json.loads((tmp_path / "run_lerobot" / "config.json").read_text())["data"]
    assert data["dir"] == str(lerobot.resolve()) and data["format"] == "lerobot"
    assert sorted(data["train_episodes"] + data["val_episodes"]) == ["episode_0", "episode_1", "episode_2"]
    assert [n.replace(".hdf5", "") for n in a.data["train_episodes"]] == data["train_episodes"]
    assert data["train_seeds"] == a.data["train_seeds"]
    task, size, seeds = training_data(b)
    assert (task, size) == ("synthetic", (48, 64)) and sorted(seeds) == [7, 8, 9]

    policy = load_policy(tmp_path / "run_lerobot", "last")
    reader = open_readers(lerobot)[0]
    action = policy.select_action({"qpos": reader.qpos[2], "images": {"top": reader.image("top", 2)}})
    assert action.shape == (14,) and np.isfinite(action).all()


@pytest.mark.parametrize("in_memory", [True, False])
def test_lerobot_samples_match_the_hdf5_samples(folders, in_memory):
    act, lerobot = folders
    kw = dict(cameras=("top",), image_size=(32, 40), chunk_size=5, use_env_state=False, in_memory=in_memory,
              decode_workers=0, stats={"qpos": {"mean": [0.0] * 14, "std": [1.0] * 14},
                                       "action": {"mean": [0.0] * 14, "std": [1.0] * 14}})
    a, b = ChunkDataset(open_readers(act), **kw), ChunkDataset(open_readers(lerobot), **kw)
    idx = list(range(len(a)))
    x, y = a.__getitems__(idx), b.__getitems__(idx)
    for key in ("qpos", "action", "is_pad"):
        assert (x[key] == y[key]).all(), key
    # video codec error only: the images agree to a few levels on average
    assert (x["images"].float() - y["images"].float()).abs().mean() < 6


def test_a_damaged_lerobot_folder_names_the_file(tmp_path, folders, capsys):
    _, lerobot = folders
    (lerobot / "meta" / "info.json").write_text("{not json")
    assert cli_main(["train", "--data", str(lerobot), "--out", str(tmp_path / "r"), "--steps", "1",
                     "--preset", "state"]) != 0
    assert "info.json" in capsys.readouterr().err
