"""Fixtures shared across test folders."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from alohakit.data.episode import Episode
from alohakit.data.hdf5 import write_episode


def _synthetic_episode(length: int, cameras: Sequence[str], image_hw: tuple[int, int],
                       env_state_dim: int, rng: np.random.Generator, seed: int) -> Episode:
    # A learnable toy task: qpos follows a per-episode sinusoid, the action is the next
    # qpos, and each camera shows a bright square whose column encodes the phase.
    phase = rng.uniform(0, 2 * np.pi)
    t = np.arange(length + 1)[:, None]  # (T+1, 1)
    traj = 0.5 * np.sin(0.05 * t + phase + np.arange(14)[None, :] * 0.3)  # (T+1, 14)
    qpos, action = traj[:-1], traj[1:]
    h, w = image_hw
    images = {}
    for c, cam in enumerate(cameras):
        frames = rng.integers(0, 40, size=(length, h, w, 3), dtype=np.uint8)
        col = int((phase / (2 * np.pi)) * (w - 8))
        frames[:, h // 4: h // 4 + 8, col:col + 8, c % 3] = 255
        images[cam] = frames
    env_state = None
    if env_state_dim:
        env_state = np.tile(np.linspace(-1, 1, env_state_dim) * np.cos(phase), (length, 1))
    return Episode(qpos=qpos, qvel=np.gradient(qpos, axis=0), action=action, images=images,
                   env_state=env_state, attrs={"seed": seed, "task": "synthetic"})


@pytest.fixture
def write_episodes():
    """Factory: write synthetic ACT-format episodes into a folder and return their paths."""

    def write(folder: Path, lengths: Sequence[int], cameras: Sequence[str] = ("top",),
              image_hw: tuple[int, int] = (48, 60), env_state_dim: int = 0,
              seed: int = 0) -> list[Path]:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        rng = np.random.default_rng(seed)
        paths = []
        for i, length in enumerate(lengths):
            path = folder / f"episode_{i}.hdf5"
            write_episode(path, _synthetic_episode(length, cameras, image_hw, env_state_dim, rng, seed + i),
                          compression="none")
            paths.append(path)
        return paths

    return write


@pytest.fixture
def one_torch_thread():
    """Torch on one thread for the test (the suite must stay fast on 2 shared cores)."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
