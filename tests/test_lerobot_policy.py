"""ACT checkpoints to LeRobot 0.4.4's ACTPolicy layout and back: the round trip gives the
same actions, refused fields are named, and (when /work/venv-lerobot exists) LeRobot itself
loads the export and computes the same actions."""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from alohakit.checkpoint import load_run
from alohakit.cli import main as cli_main
from alohakit.data.stats import stats_arrays
from alohakit.lerobot_policy import check_exportable, import_lerobot
from alohakit.policies.config import make_config
from alohakit.train import load_policy

LEROBOT_PYTHON = Path(os.environ.get("ALOHAKIT_LEROBOT_PYTHON", "/work/venv-lerobot/bin/python"))
TINY = ["d_model=32", "n_heads=2", "dim_feedforward=64", "enc_layers=1", "vae_enc_layers=1",
        "chunk_size=8", "batch_size=4", "image_size=64,96", "cameras=top,angle"]
SCRIPT = Path(__file__).with_name("lerobot_act_actions.py")


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    """Every test here on one torch thread."""


def _run(tmp_path, write_episodes, *extra):
    data = tmp_path / "data"
    write_episodes(data, [12, 10], cameras=("top", "angle"), image_hw=(64, 96))
    run = tmp_path / ("run" + "".join(e.replace("=", "") for e in extra))
    args = ["train", "--data", str(data), "--out", str(run), "--steps", "3", "--device", "cpu", "--preset", "cpu",
            "--val-every", "0"] + [f"--set={o}" for o in TINY + list(extra)]
    assert cli_main(args) == 0
    return run


def _inputs(seed=0):
    rng = np.random.default_rng(seed)
    qpos = rng.uniform(-0.5, 0.5, 14).astype(np.float32)
    images = {c: rng.integers(0, 256, (64, 96, 3), dtype=np.uint8) for c in ("top", "angle")}
    return qpos, images


def _chunk(run_dir, qpos, images):
    """The run's whole unnormalized action chunk (B=1) for one observation, ours."""
    policy, run = load_policy(run_dir, "last"), load_run(run_dir)
    norm = stats_arrays(run.stats, ("qpos", "action"))
    batch = {"qpos": torch.from_numpy((qpos - norm["qpos"][0]) / norm["qpos"][1])[None],
             "images": torch.from_numpy(np.stack([images[c] for c in run.config.cameras]).transpose(0, 3, 1, 2))[None]}
    with torch.no_grad():
        out = policy.model.eval()(batch)["action"][0].numpy()
    return out * norm["action"][1] + norm["action"][0]


@pytest.mark.parametrize("extra", [["backbone_norm=frozen"], ["backbone_norm=frozen", "dec_layers=3",
                                                             "decoder_output_layer=first"], ["backbone_norm=batch"]])
def test_round_trip_gives_the_same_actions(tmp_path, write_episodes, extra):
    """Trainable batch norm comes back as LeRobot's frozen one holding its trained statistics:
    the inference copies (both folded) give the same actions, as for frozen batch norm."""
    run = _run(tmp_path, write_episodes, *extra)
    assert cli_main(["export", "--run", str(run), "--to", "lerobot", str(tmp_path / "lr"), "--checkpoint", "last"]) == 0
    config = json.loads((tmp_path / "lr" / "config.json").read_text())
    assert config["n_decoder_layers"] == 1 and config["type"] == "act"
    assert list(config["input_features"]) == ["observation.state", "observation.images.top", "observation.images.angle"]
    assert cli_main(["import-lerobot", str(tmp_path / "lr"), "--out", str(tmp_path / "back")]) == 0
    back = load_run(tmp_path / "back")
    assert back.config.cameras == ("top", "angle") and back.config.image_size == (64, 96)
    assert back.config.backbone_norm == "frozen"
    qpos, images = _inputs()
    if "backbone_norm=batch" in extra:  # trained statistics, which the comparison would miss if dropped
        assert load_file(str(run / "last.safetensors"))["backbone.body.bn1.running_mean"].abs().max() > 1e-2
    np.testing.assert_array_equal(_chunk(run, qpos, images), _chunk(tmp_path / "back", qpos, images))
    a = load_policy(run, "last").select_action({"qpos": qpos, "images": images})
    b = load_policy(tmp_path / "back", "best").select_action({"qpos": qpos, "images": images})
    np.testing.assert_array_equal(a, b)


def test_refusals_name_the_field(tmp_path, write_episodes):
    with pytest.raises(ValueError, match="pre_norm=True"):
        check_exportable(make_config("cpu", pre_norm=True))
    with pytest.raises(ValueError, match="backbone_dilation=True"):
        check_exportable(make_config("cpu", backbone_dilation=True))
    with pytest.raises(ValueError, match="backbone_norm=group"):
        check_exportable(make_config("cpu", backbone_norm="group"))
    run = _run(tmp_path, write_episodes)
    assert cli_main(["export", "--run", str(run), "--to", "lerobot", str(tmp_path / "lr"), "--checkpoint", "last"]) == 0
    config_path = tmp_path / "lr" / "config.json"
    config = json.loads(config_path.read_text())
    for field, value, message in (("feedforward_activation", "gelu", "feedforward_activation='gelu'"),
                                  ("replace_final_stride_with_dilation", True, "replace_final_stride_with_dilation=True"),
                                  ("vision_backbone", "resnet34", "vision_backbone='resnet34'")):
        config_path.write_text(json.dumps({**config, field: value}))
        with pytest.raises(ValueError, match=message):
            import_lerobot(tmp_path / "lr", tmp_path / f"x_{field}")
    stats = tmp_path / "lr" / "policy_preprocessor_step_3_normalizer_processor.safetensors"
    config_path.write_text(json.dumps(config))
    tensors = load_file(str(stats))
    save_file({**tensors, "observation.images.top.mean": torch.full((3, 1, 1), 0.5)}, str(stats))
    with pytest.raises(ValueError, match="observation.images.top is normalized with mean/std"):
        import_lerobot(tmp_path / "lr", tmp_path / "x_stats")


@pytest.mark.skipif(not LEROBOT_PYTHON.is_file(), reason=f"no LeRobot venv at {LEROBOT_PYTHON} "
                    "(set ALOHAKIT_LEROBOT_PYTHON to a python with lerobot 0.4.4)")
@pytest.mark.parametrize("extra", [[], ["dec_layers=2"], ["backbone_norm=frozen"]])
def test_lerobot_loads_the_export_and_gives_the_same_actions(tmp_path, write_episodes, extra):
    run = _run(tmp_path, write_episodes, *extra)
    out = tmp_path / "lr"
    assert cli_main(["export", "--run", str(run), "--to", "lerobot", str(out), "--checkpoint", "last"]) == 0
    qpos, images = _inputs(1)
    np.save(tmp_path / "qpos.npy", qpos)
    for cam, img in images.items():
        np.save(tmp_path / f"image_{cam}.npy", img)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV"))}
    proc = subprocess.run([str(LEROBOT_PYTHON), str(SCRIPT), str(out), str(tmp_path)], capture_output=True,
                          text=True, timeout=600, env={**env, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    theirs = np.load(tmp_path / "lerobot_chunk.npy")  # (k, 14)
    ours = _chunk(run, qpos, images)
    np.testing.assert_allclose(theirs, ours, rtol=1e-4, atol=1e-4)
