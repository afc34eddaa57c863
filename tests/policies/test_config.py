"""ACTConfig: presets, overrides, JSON round trip, validation messages."""

from __future__ import annotations

import json

import pytest
import torch

from alohakit.policies.act import build_act
from alohakit.policies.config import PRESETS, ACTConfig, make_config


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_preset_round_trips_through_json(preset):
    cfg = make_config(preset)
    again = ACTConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg
    assert isinstance(again.cameras, tuple) and isinstance(again.image_size, tuple)


def test_paper_preset_is_the_paper_table():
    cfg = make_config("paper")
    table = dict(lr=1e-5, batch_size=8, enc_layers=4, dec_layers=7, dim_feedforward=3200, d_model=512,
                 n_heads=8, chunk_size=100, kl_weight=10.0, dropout=0.1, image_size=(480, 640))
    assert {k: getattr(cfg, k) for k in table} == table
    assert cfg.decoder_output_layer == "last" and cfg.use_vae


def test_paper_parameter_counts_match_the_original():
    # tonyzhaozh/act detr/models/detr_vae.py prints "number of parameters: 83.91M" for the
    # paper's settings, 51.6M with 1 decoder layer (the original also has
    # a 513-parameter is_pad head that nothing uses; we leave it out).
    with torch.device("meta"):  # shapes only: no memory, no init time
        counts = {n: sum(p.numel() for p in build_act(make_config("paper", dec_layers=n)).parameters())
                  for n in (7, 1)}
    assert round(counts[7] / 1e6, 1) == 83.9
    assert round(counts[1] / 1e6, 1) == 51.6


def test_state_preset_has_no_cameras_and_env_state_tokens():
    cfg = make_config("state")
    assert cfg.cameras == () and cfg.env_state_dim > 0


def test_overrides_apply_and_are_validated():
    cfg = make_config("cpu", chunk_size=20, cameras=["top", "angle"])
    assert cfg.chunk_size == 20 and cfg.cameras == ("top", "angle")
    with pytest.raises(ValueError, match="unknown ACT preset 'fast'"):
        make_config("fast")
    with pytest.raises(ValueError, match=r"unknown ACTConfig fields \['chunk'\]"):
        make_config("cpu", chunk=20)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("n_heads", 7, "n_heads=7 must divide d_model=512"),
        ("chunk_size", 0, "chunk_size must be a positive integer, got 0"),
        ("dropout", 1.0, "dropout must be in"),
        ("decoder_output_layer", "middle", "decoder_output_layer must be one of"),
        ("image_size", (16, 640), "image_size must be"),
        ("cameras", ("top", "top"), "cameras has duplicates"),
        ("env_state_dim", -1, "env_state_dim must be an integer >= 0"),
        ("lr", 0.0, "lr must be > 0"),
        ("use_vae", "yes", "use_vae must be true or false"),
        ("backbone_weights", 3, "backbone_weights must be a file path or None"),
    ],
)
def test_bad_values_are_rejected_with_the_field_named(field, value, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        make_config("paper", **{field: value})
