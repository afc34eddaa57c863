"""Which torch device a command runs on, from the names the command line takes."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

#: The names ``--device`` takes; "auto" picks the first available of cuda, mps, cpu.
DEVICES = ("auto", "cpu", "cuda", "mps")


def resolve_device(device: str, local_rank: int = 0) -> torch.device:
    """'auto' -> cuda (this process's GPU), else mps, else cpu; other names checked.

    Raises:
        ValueError: unknown device name. RuntimeError: the device is not available.
    """
    import torch  # here, so that a command can list DEVICES without importing torch

    if device == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda", local_rank)
        if torch.backends.mps.is_available():
            return torch.device("mps")
        return torch.device("cpu")
    if device not in DEVICES:
        raise ValueError(f"device must be one of auto, cpu, cuda, mps; got {device!r}")
    if device == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("--device cuda asked for but torch sees no CUDA GPU; use --device cpu or auto")
    if device == "mps" and not torch.backends.mps.is_available():
        raise RuntimeError("--device mps asked for but MPS is not available; use --device cpu or auto")
    return torch.device("cuda", local_rank) if device == "cuda" else torch.device(device)


#: The names ``--precision`` takes for training; "auto" resolves with `resolve_precision`.
TRAIN_PRECISIONS = ("auto", "fp32", "bf16")


def has_fast_bf16(device: torch.device) -> bool:
    """Whether `device` computes bf16 in hardware: a CUDA GPU with bf16 (Ampere or later), a
    CPU with AMX tiles or with AVX512-BF16 (e.g. AMD Zen 4, where the cpu preset's bf16
    training step is also faster than fp32: README, "ACT speed"). torch reports these as
    ``torch.cpu._is_amx_tile_supported`` / ``_is_avx512_bf16_supported`` or in its CPU
    capability."""
    import torch

    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        for probe in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"):
            supported = getattr(torch.cpu, probe, None)
            if supported is not None and supported():
                return True
        return "AMX" in str(torch.backends.cpu.get_cpu_capability()).upper()
    return False


def resolve_precision(precision: str, device: torch.device) -> str:
    """'auto' -> "bf16" where `device` has it in hardware (`has_fast_bf16`), else "fp32";
    "fp32" and "bf16" pass through.

    Raises:
        ValueError: an unknown name.
    """
    if precision not in TRAIN_PRECISIONS:
        raise ValueError(f"precision must be one of {TRAIN_PRECISIONS}, got {precision!r}")
    if precision != "auto":
        return precision
    return "bf16" if has_fast_bf16(device) else "fp32"
