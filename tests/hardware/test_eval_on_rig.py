"""`alohakit eval --rig`: a trained run rolled out on emulated followers through the same
evaluation code as the sim, videos included, the robot opened once."""

import builtins
import json

import pytest

from alohakit.cli import main as cli_main
from alohakit.hardware.session import real_env
from alohakit.hardware.emulation.rig import emulated_rig
from alohakit.hardware.rig import load_rig, save_rig

CAMS = ("cam_high", "cam_low")
TINY = ["d_model=32", "n_heads=2", "dim_feedforward=64", "enc_layers=1", "dec_layers=1",
        "vae_enc_layers=1", "chunk_size=8", "image_size=36,48", f"cameras={','.join(CAMS)}"]

pytestmark = pytest.mark.usefixtures("quick_ceremony")


def test_eval_on_the_emulated_rig(tmp_path, write_episodes, monkeypatch, one_torch_thread):
    write_episodes(tmp_path / "data", [12, 12, 12], cameras=CAMS, image_hw=(48, 64))
    run = tmp_path / "run"
    train_args = ["train", "--data", str(tmp_path / "data"), "--out", str(run), "--preset", "cpu",
                  "--steps", "2", "--device", "cpu", "--val-every", "2"]
    assert cli_main(train_args + [f"--set={kv}" for kv in TINY]) == 0

    opened = []
    make = real_env.make_real_env
    monkeypatch.setattr(real_env, "make_real_env", lambda *a, **kw: opened.append(kw) or make(*a, **kw))
    answers = iter(["y", "n"])  # the operator's verdicts: the robot reports no reward
    monkeypatch.setattr(builtins, "input", lambda prompt="": next(answers))
    out = tmp_path / "results.json"
    with emulated_rig(load_rig(), operator=False, time_constant_s=0.03) as (rig, _):
        rig_file = save_rig(rig, tmp_path / "emulated.toml")
        argv = ["eval", "--run", str(run), "--rig", str(rig_file), "--task", "pick_up", "--episodes", "2",
                "--episode-len", "10", "--videos", "1", "--out", str(out)]
        assert cli_main(argv) == 0

    results = json.loads(out.read_text())
    assert results["episodes"] == 2 and results["successes"] == 1
    assert len(results["videos"]) == 1
    # One robot env for both rollouts (with and without video), at the requested length.
    assert len(opened) == 1 and opened[0]["episode_len"] == 10 and tuple(opened[0]["cameras"]) == CAMS
