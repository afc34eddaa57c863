"""Weights and train states on disk: safetensors weights and the torch train state, both
written atomically (a temporary file renamed into place). alohakit.checkpoint re-exports
these; it owns the run directory's file names."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import load_model, save_model


def _atomic(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp")


def save_weights(path: str | os.PathLike, model: torch.nn.Module) -> None:
    """Model weights as safetensors, atomically."""
    path = Path(path)
    tmp = _atomic(path)
    save_model(model, str(tmp))
    os.replace(tmp, path)


def load_weights(path: str | os.PathLike, model: torch.nn.Module, sized_by_file: tuple[str, ...] = ()) -> None:
    """Load safetensors weights into `model`, which must have exactly their shapes (but for
    the tensors `sized_by_file`, which the model resizes when loading: VINN's memory).

    Raises:
        ValueError: the file is missing or its tensors do not fit the model (a checkpoint
            of another config: other cameras, image size, action size or widths).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint {path} does not exist; has the run saved it yet?")
    expected = {k: tuple(v.shape) for k, v in model.state_dict().items() if k not in sized_by_file}
    with safe_open(str(path), framework="pt") as f:
        stored = {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}
    wrong = [f"{k}: file {stored[k]} vs model {expected[k]}" for k in stored if k in expected
             and stored[k] != expected[k]]
    unexpected = sorted(set(stored) - set(expected) - set(sized_by_file))
    if wrong or unexpected:
        raise ValueError(
            f"{path} does not fit the model of its config.json (a checkpoint of another run?): "
            f"shape mismatches {wrong[:5]}, unexpected tensors {unexpected[:5]}"
        )
    load_model(model, str(path), strict=True)


def save_train_state(path: str | os.PathLike, state: dict[str, Any]) -> None:
    """torch.save of tensors and plain containers, atomically."""
    path = Path(path)
    tmp = _atomic(path)
    torch.save(state, tmp)
    os.replace(tmp, path)


def load_train_state(path: str | os.PathLike) -> dict[str, Any]:
    """The train state written by `save_train_state` (weights_only: no code is unpickled).

    Raises:
        ValueError: the file is missing.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path} does not exist: the run has no saved train state to resume from")
    return torch.load(path, map_location="cpu", weights_only=True)
