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
