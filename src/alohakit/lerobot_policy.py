"""ACT checkpoints both ways between an alohakit run and LeRobot 0.4.4's ``ACTPolicy``.

LeRobot's layout (lerobot/policies/act/modeling_act.py, configuration_act.py and
processor_act.py, as ``PreTrainedPolicy.save_pretrained`` and
``PolicyProcessorPipeline.save_pretrained`` write it):

    OUT/config.json                      the ACTConfig ("type": "act", input/output features)
    OUT/model.safetensors                ``model.*`` weights (nn.MultiheadAttention's packed
                                         in_proj, torchvision's resnet18 names)
    OUT/policy_preprocessor.json         rename, to-batch, device, normalizer steps
    OUT/policy_preprocessor_step_3_normalizer_processor.safetensors   "<feature>.mean/std"
    OUT/policy_postprocessor.json        unnormalizer, device steps
    OUT/policy_postprocessor_step_0_unnormalizer_processor.safetensors

In 0.4.4 the normalization stats are not model buffers: they live in the processors'
safetensors, so export writes both pipelines and import reads the preprocessor's.

The two models compute the same function when (`check_exportable` refuses the rest, naming
the field and its value): post-norm layers (``pre_norm`` False), ReLU feed-forward,
ResNet18 without dilation and with batch norm (frozen, or trainable: in eval mode
a trained BatchNorm2d is the affine map of LeRobot's FrozenBatchNorm2d with the same four
tensors, so an export computes the trained model's inference function), the decoder (LeRobot runs every decoder layer; our
``decoder_output_layer="first"`` with more layers is the same as its first layer alone, which
is what export writes; with "last" every layer is exported and run, as LeRobot does), equal d_model/heads/ff/latent/chunk size, one observation step, all
cameras at one image size, and mean/std normalization. Images: LeRobot feeds float [0, 1]
images through the normalizer; the export writes ImageNet's mean/std as each camera's stats,
which is what our backbone applies. LeRobot divides by ``std + 1e-8``, so actions agree to
float rounding, not bit for bit.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch

from alohakit.checkpoint import RunInfo, build_model, checkpoint_path, load_run, load_weights, save_run, save_weights
from alohakit.data.stats import STD_MIN
from alohakit.policies.backbone import IMAGENET_MEAN, IMAGENET_STD
from alohakit.policies.config import ACTConfig
from alohakit.policies.position_encoding import sine_table_1d

STATE, ACTION, ENV, IMAGE_PREFIX = "observation.state", "action", "observation.environment_state", "observation.images."
PRE_STATS = "policy_preprocessor_step_3_normalizer_processor.safetensors"
POST_STATS = "policy_postprocessor_step_0_unnormalizer_processor.safetensors"
EPS = 1e-8  # LeRobot's NormalizerProcessorStep default

#: Our module names -> LeRobot's, by prefix (policies/act.py, backbone.py, transformer.py).
PREFIXES: tuple[tuple[str, str], ...] = (
    ("backbone.body.", "model.backbone."),
    ("input_proj.", "model.encoder_img_feat_input_proj."),
    ("latent_proj.", "model.encoder_latent_input_proj."),
    ("qpos_proj.", "model.encoder_robot_state_input_proj."),
    ("env_state_proj.", "model.encoder_env_state_input_proj."),
    ("extra_pos.", "model.encoder_1d_feature_pos_embed."),
    ("query_pos.", "model.decoder_pos_embed."),
    ("action_head.", "model.action_head."),
    ("cls_embed.", "model.vae_encoder_cls_embed."),
    ("vae_qpos_proj.", "model.vae_encoder_robot_state_input_proj."),
    ("vae_action_proj.", "model.vae_encoder_action_input_proj."),
    ("latent_head.", "model.vae_encoder_latent_output_proj."),
    ("vae_encoder.", "model.vae_encoder."),
    ("encoder.", "model.encoder."),
    ("decoder.", "model.decoder."),
)
#: Inside a transformer layer.
LAYER_PARTS: tuple[tuple[str, str], ...] = (
    ("ffn.linear1.", "linear1."), ("ffn.linear2.", "linear2."), ("cross_attn.", "multihead_attn."),
)
QKV = ("q_proj", "k_proj", "v_proj")  # packed in this order into in_proj_weight / in_proj_bias

#: LeRobot ACTConfig fields -> ours (the rest must hold the values of `FIXED`).
FIELDS = {"chunk_size": "chunk_size", "dim_model": "d_model", "n_heads": "n_heads",
          "dim_feedforward": "dim_feedforward", "n_encoder_layers": "enc_layers",
          "n_vae_encoder_layers": "vae_enc_layers", "latent_dim": "latent_dim", "use_vae": "use_vae",
          "dropout": "dropout", "kl_weight": "kl_weight", "optimizer_lr": "lr",
          "optimizer_lr_backbone": "lr_backbone", "optimizer_weight_decay": "weight_decay"}
FIXED = {"pre_norm": False, "feedforward_activation": "relu", "vision_backbone": "resnet18",
         "replace_final_stride_with_dilation": False, "n_obs_steps": 1}


def check_exportable(act: ACTConfig) -> None:
    """Raises ValueError naming the first field whose value LeRobot's ACT cannot express."""
    if act.pre_norm:
        raise ValueError("pre_norm=True: the export supports post-norm ACT (pre_norm=False) only")
    if act.backbone_norm == "group":  # batch norm exports: at inference it is the frozen one's affine map
        raise ValueError("backbone_norm=group: LeRobot's ACT has (frozen) batch norm only")
    if act.backbone_dilation:  # its replace_final_stride_with_dilation builds torchvision's resnet18, which refuses it
        raise ValueError("backbone_dilation=True: LeRobot's ACT cannot dilate a resnet18")
    if not act.cameras and not act.env_state_dim:
        raise ValueError("cameras=(): LeRobot's ACT needs images or env_state")


def _to_lerobot_key(key: str) -> str:
    for ours, theirs in PREFIXES:
        if key.startswith(ours):
            rest = key[len(ours):]
            for a, b in LAYER_PARTS:
                rest = rest.replace(a, b)
            return theirs + rest
    raise KeyError(f"no LeRobot name for {key!r}")


def to_lerobot_state(state: dict[str, torch.Tensor], act: ACTConfig) -> dict[str, torch.Tensor]:
    """Our ACT state dict -> LeRobot's ``ACTPolicy`` state dict (decoder layer 0 only)."""
    out: dict[str, torch.Tensor] = {}
    packed: dict[str, dict[str, torch.Tensor]] = {}
    for key, value in state.items():
        if act.decoder_output_layer == "first" and key.startswith("decoder.layers.") \
                and not key.startswith("decoder.layers.0."):
            continue  # never run: the first layer alone is the same function
        if key.endswith(".num_batches_tracked"):
            continue  # trainable batch norm's counter; FrozenBatchNorm2d has none
        name = _to_lerobot_key(key)
        parts = name.rsplit(".", 2)  # [..., "q_proj", "weight"]
        if len(parts) == 3 and parts[1] in QKV:
            packed.setdefault(f"{parts[0]}.in_proj_{parts[2]}", {})[parts[1]] = value
        else:
            out[name] = value.contiguous()
    for name, qkv in packed.items():
        out[name] = torch.cat([qkv[p] for p in QKV]).contiguous()
    if act.use_vae:
        out["model.vae_encoder_pos_enc"] = sine_table_1d(act.chunk_size + 2, act.d_model)[None]
    return out


def from_lerobot_state(theirs: dict[str, torch.Tensor], model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """LeRobot's state dict -> the state dict of our `model` (built from the imported config).

    Raises:
        ValueError: a tensor of the model has no counterpart (names both).
    """
    out = {}
    for key, mine in model.state_dict().items():
        name = _to_lerobot_key(key)
        parts = name.rsplit(".", 2)
        if len(parts) == 3 and parts[1] in QKV:
            packed_name = f"{parts[0]}.in_proj_{parts[2]}"
            if packed_name not in theirs:
                raise ValueError(f"the LeRobot checkpoint lacks {packed_name!r} (for our {key!r})")
            out[key] = theirs[packed_name].chunk(3)[QKV.index(parts[1])].clone()
        elif name in theirs:
            out[key] = theirs[name]
        else:
            raise ValueError(f"the LeRobot checkpoint lacks {name!r} (for our {key!r})")
        if tuple(out[key].shape) != tuple(mine.shape):
            raise ValueError(f"{name!r} has shape {tuple(out[key].shape)}, our {key!r} needs {tuple(mine.shape)}")
    return out


def _features(act: ACTConfig) -> tuple[dict, dict]:
    inputs: dict[str, Any] = {STATE: {"type": "STATE", "shape": [act.state_dim]}}
    if act.env_state_dim:
        inputs[ENV] = {"type": "ENV", "shape": [act.env_state_dim]}
    for cam in act.cameras:
        inputs[IMAGE_PREFIX + cam] = {"type": "VISUAL", "shape": [3, *act.image_size]}
    return inputs, {ACTION: {"type": "ACTION", "shape": [act.action_dim]}}


def _stats_tensors(act: ACTConfig, stats: dict) -> dict[str, torch.Tensor]:
    out = {}
    for ours, theirs in (("qpos", STATE), ("action", ACTION), ("env_state", ENV)):
        if ours in stats:
            for k in ("mean", "std"):
                # float64: our stats as they are (LeRobot casts them to the input's dtype)
                out[f"{theirs}.{k}"] = torch.tensor(stats[ours][k], dtype=torch.float64)
    for cam in act.cameras:
        out[f"{IMAGE_PREFIX}{cam}.mean"] = torch.tensor(IMAGENET_MEAN, dtype=torch.float32).view(3, 1, 1)
        out[f"{IMAGE_PREFIX}{cam}.std"] = torch.tensor(IMAGENET_STD, dtype=torch.float32).view(3, 1, 1)
    return out


def lerobot_config(act: ACTConfig) -> dict[str, Any]:
    """LeRobot 0.4.4's config.json for `act` (after `check_exportable`)."""
    inputs, outputs = _features(act)
    norm = {"VISUAL": "MEAN_STD", "STATE": "MEAN_STD", "ACTION": "MEAN_STD", "ENV": "MEAN_STD"}
    return {"type": "act", "input_features": inputs, "output_features": outputs, "device": "cpu",
            "use_amp": False, "n_action_steps": act.chunk_size, "normalization_mapping": norm,
            "pretrained_backbone_weights": None, "temporal_ensemble_coeff": None,
            **{theirs: getattr(act, ours) for theirs, ours in FIELDS.items()}, **FIXED,
            "n_decoder_layers": act.dec_layers if act.decoder_output_layer == "last" else 1}


def _processors(act: ACTConfig) -> tuple[dict, dict]:
    inputs, outputs = _features(act)
    norm = lerobot_config(act)["normalization_mapping"]
    step = {"eps": EPS, "norm_map": norm}
    device = {"registry_name": "device_processor", "config": {"device": "cpu", "float_dtype": None}}
    pre = {"name": "policy_preprocessor", "steps": [
        {"registry_name": "rename_observations_processor", "config": {"rename_map": {}}},
        {"registry_name": "to_batch_processor", "config": {}}, device,
        {"registry_name": "normalizer_processor", "config": {**step, "features": {**inputs, **outputs}},
         "state_file": PRE_STATS}]}
    post = {"name": "policy_postprocessor", "steps": [
        {"registry_name": "unnormalizer_processor", "config": {**step, "features": outputs},
         "state_file": POST_STATS}, device]}
    return pre, post


def export_lerobot(run_dir: str | os.PathLike, out: str | os.PathLike, checkpoint: str = "best") -> Path:
    """Write the run's ACT checkpoint as a LeRobot 0.4.4 ``ACTPolicy`` folder (module doc).

    Raises:
        ValueError: the run is not ACT, a field LeRobot cannot express, `out` not empty.
        FileExistsError: `out` exists and is not empty.
    """
    from safetensors.torch import save_file

    run = load_run(run_dir)
    if getattr(run, "name", "act") != "act":
        raise ValueError(f"{run_dir}: policy {run.name!r}; only ACT runs export to LeRobot")
    check_exportable(run.config)
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out} exists and is not empty; choose a new output folder")
    model = build_model(run.config)
    load_weights(checkpoint_path(run_dir, checkpoint), model)
    out.mkdir(parents=True, exist_ok=True)
    save_file(to_lerobot_state(model.state_dict(), run.config), str(out / "model.safetensors"))
    (out / "config.json").write_text(json.dumps(lerobot_config(run.config), indent=4))
    pre, post = _processors(run.config)
    (out / "policy_preprocessor.json").write_text(json.dumps(pre, indent=2))
    (out / "policy_postprocessor.json").write_text(json.dumps(post, indent=2))
    stats = _stats_tensors(run.config, run.stats)
    save_file(stats, str(out / PRE_STATS))
    save_file(stats, str(out / POST_STATS))
    return out


def _fail(src: Path, what: str) -> ValueError:
    return ValueError(f"{src}: {what}; alohakit's ACT cannot reproduce this LeRobot checkpoint")


def act_config_from_lerobot(cfg: dict[str, Any], src: Path) -> ACTConfig:
    """Our ACTConfig for a LeRobot ACT config.json, refusing fields we cannot match."""
    if cfg.get("type") != "act":
        raise _fail(src, f"config.json type={cfg.get('type')!r}, not 'act'")
    for field, want in FIXED.items():
        if cfg.get(field, want) != want:
            raise _fail(src, f"config.json {field}={cfg[field]!r} (alohakit's ACT has {want!r})")
    inputs, outputs = cfg.get("input_features") or {}, cfg.get("output_features") or {}
    if STATE not in inputs or ACTION not in outputs:
        raise _fail(src, f"config.json needs {STATE!r} and {ACTION!r} features, has {sorted(inputs) + sorted(outputs)}")
    cams = [k[len(IMAGE_PREFIX):] for k in inputs if k.startswith(IMAGE_PREFIX)]
    shapes = {tuple(inputs[IMAGE_PREFIX + c]["shape"]) for c in cams}
    if len(shapes) > 1 or any(len(sh) != 3 or sh[0] != 3 for sh in shapes):
        raise _fail(src, f"image features of shapes {sorted(shapes)}: all cameras must be (3, H, W) of one size")
    extra = sorted(set(inputs) - {STATE, ENV, *(IMAGE_PREFIX + c for c in cams)})
    if extra:
        raise _fail(src, f"input features {extra} have no counterpart")
    kw = {ours: cfg[theirs] for theirs, ours in FIELDS.items() if theirs in cfg}
    return ACTConfig(cameras=tuple(cams), image_size=tuple(shapes.pop()[1:]) if shapes else (480, 640),
                     state_dim=int(inputs[STATE]["shape"][0]), action_dim=int(outputs[ACTION]["shape"][0]),
                     env_state_dim=int(inputs[ENV]["shape"][0]) if ENV in inputs else 0,
                     dec_layers=int(cfg.get("n_decoder_layers", 1)), decoder_output_layer="last", **kw)


def _lerobot_stats(src: Path, cfg: dict[str, Any], act: ACTConfig) -> dict:
    """Our stats.json content from the preprocessor's normalizer state (module doc)."""
    from safetensors.torch import load_file

    pre = json.loads((src / "policy_preprocessor.json").read_text())
    files = [s.get("state_file") for s in pre.get("steps", []) if s.get("registry_name") == "normalizer_processor"]
    if not files or not files[0] or not (src / files[0]).is_file():
        raise _fail(src, "policy_preprocessor.json names no normalizer state file that exists")
    tensors = load_file(str(src / files[0]))
    norm = cfg.get("normalization_mapping") or {}
    stats = {}
    for ours, theirs, kind, dim in (("qpos", STATE, "STATE", act.state_dim), ("action", ACTION, "ACTION", act.action_dim),
                                    ("env_state", ENV, "ENV", act.env_state_dim)):
        if not dim:
            continue
        mode = norm.get(kind, "IDENTITY")
        if mode == "IDENTITY":
            stats[ours] = {"mean": [0.0] * dim, "std": [1.0] * dim}
            continue
        if mode != "MEAN_STD" or f"{theirs}.mean" not in tensors:
            raise _fail(src, f"normalization_mapping {kind}={mode!r} (alohakit normalizes by mean/std)")
        # LeRobot divides by std + 1e-8; we keep its std as stored (so that export and import
        # are exact inverses) and differ from it by that epsilon, as export does.
        mean, std = tensors[f"{theirs}.mean"].double(), tensors[f"{theirs}.std"].double()
        low = std < STD_MIN * (1 - 1e-6)  # float32 rounding of an exported 1e-2
        if low.any():
            i = int(torch.nonzero(low)[0])
            raise _fail(src, f"{theirs}.std[{i}] = {float(std[i]):.3g} is below alohakit's minimum std {STD_MIN}")
        stats[ours] = {"mean": mean.tolist(), "std": std.clamp(min=STD_MIN).tolist()}
    for cam in act.cameras:
        key = IMAGE_PREFIX + cam
        mean, std = tensors.get(f"{key}.mean"), tensors.get(f"{key}.std")
        imagenet = (torch.tensor(IMAGENET_MEAN).view(3, 1, 1), torch.tensor(IMAGENET_STD).view(3, 1, 1))
        if norm.get("VISUAL") != "MEAN_STD" or mean is None or not (
                torch.allclose(mean.float(), imagenet[0], atol=1e-4) and torch.allclose(std.float(), imagenet[1], atol=1e-4)):
            values = None if mean is None else (mean.flatten().tolist(), std.flatten().tolist())
            raise _fail(src, f"{key} is normalized with mean/std {values}, not ImageNet's (which alohakit's "
                             "backbone applies)")
    return stats


def import_lerobot(src: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Turn a LeRobot ACT checkpoint folder (config.json, model.safetensors, processors)
    into an alohakit run directory that `load_policy` and ``alohakit eval`` use.

    Raises:
        ValueError: a field or tensor alohakit's ACT cannot match (naming it).
        FileExistsError: `out` exists and is not empty.
    """
    from safetensors.torch import load_file

    src, out = Path(src), Path(out)
    for name in ("config.json", "model.safetensors", "policy_preprocessor.json"):
        if not (src / name).is_file():
            raise ValueError(f"{src}: no {name}; not a LeRobot 0.4 policy folder")
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out} exists and is not empty; choose a new --out folder")
    cfg = json.loads((src / "config.json").read_text())
    act = act_config_from_lerobot(cfg, src)
    stats = _lerobot_stats(src, cfg, act)
    model = build_model(act)
    model.load_state_dict(from_lerobot_state(load_file(str(src / "model.safetensors")), model), strict=True)
    out.mkdir(parents=True, exist_ok=True)
    data = {"dir": None, "format": "lerobot-checkpoint", "source": str(src.resolve()), "train_episodes": [],
            "val_episodes": [], "train_seeds": [], "val_seeds": []}
    save_run(out, RunInfo(config=act, train={"imported_from": str(src.resolve())}, data=data, stats=stats))
    for checkpoint in ("best", "last"):
        save_weights(checkpoint_path(out, checkpoint), model)
    return out
