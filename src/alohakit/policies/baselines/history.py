"""Observation histories, for training batches and for policies during a rollout, and the
per-rollout machinery the baseline policies share (obs preprocessing, chunk execution).

A window of h observations ends at the current step t: steps t-h+1 .. t. Before an
episode's first step there is nothing to see, so those slots repeat the episode's first
frame and are flagged in a pad mask. Training (`history_steps`) and rollouts
(`ObservationHistory`) pad the same way, so a policy's first h-1 steps see what the model
saw in training at the start of an episode.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from alohakit.data.frames import decode_frame
from alohakit.policies.base import PolicyClock
from alohakit.policies.temporal_ensemble import TemporalEnsembler


def history_steps(indices: np.ndarray, episode_starts: np.ndarray, history: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat frame indices of the windows ending at `indices`.

    Args:
        indices: (B,) flat frame indices of the current steps.
        episode_starts: (B,) flat index of the first frame of each one's episode.
        history: h.

    Returns:
        steps (B, h) flat indices, oldest first, clamped to the episode start; pad (B, h)
        bool, True where the slot lies before the episode start (a repeat of its frame 0).
    """
    steps = indices[:, None] - (history - 1) + np.arange(history)[None, :]  # (B, h)
    pad = steps < episode_starts[:, None]
    return np.maximum(steps, episode_starts[:, None]), pad


class HistoryDataset:
    """A `ChunkDataset` whose batches also hold the window of h observations before each sample.

    ``__getitems__(indices)`` returns the chunk dataset's batch for `indices` plus:

    * ``"history_qpos"`` (B, h, 14) float32 normalized;
    * ``"history_action"`` (B, h, 14) float32 normalized, the action taken at each step;
    * ``"history_pad"`` (B, h) bool, True for slots before the episode start;
    * ``"history_features"`` (B, h, F) float32 when `features` is given (BeT: frozen
      encoder features computed once per frame), else ``"history_images"``
      (B, h, N, 3, H, W) uint8 (RT-1; the chunk dataset must then have cameras).

    Args:
        base: A `ChunkDataset` (public API used: ``starts``, ``lengths``, ``len``,
            ``__getitems__``). With `features`, build it without cameras so that no
            image is read; chunk_size 1 is enough for history policies.
        history: h.
        features: Optional (len(base), F) per-frame features, in the base's flat order.
    """

    def __init__(self, base: Any, history: int, features: np.ndarray | None = None) -> None:
        if history < 1:
            raise ValueError(f"HistoryDataset history must be >= 1, got {history}")
        if features is not None and len(features) != len(base):
            raise ValueError(f"HistoryDataset features have {len(features)} rows, the dataset {len(base)} frames")
        self.base = base
        self.history = history
        self.features = features
        self._starts = np.asarray(base.starts, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return {k: v[0] for k, v in self.__getitems__([index]).items()}

    def __getitems__(self, indices: Sequence[int]) -> dict[str, torch.Tensor]:
        idx = np.asarray(indices, dtype=np.int64)  # (B,)
        batch = self.base.__getitems__(idx)
        episode = np.searchsorted(self._starts, idx, side="right") - 1
        steps, pad = history_steps(idx, self._starts[episode], self.history)  # (B, h) each
        b, h = steps.shape
        past = self.base.__getitems__(steps.reshape(-1))  # B*h samples
        batch["history_qpos"] = past["qpos"].reshape(b, h, -1)
        batch["history_action"] = past["action"][:, 0].reshape(b, h, -1)
        batch["history_pad"] = torch.from_numpy(pad)
        if self.features is not None:
            batch["history_features"] = torch.from_numpy(np.asarray(self.features[steps], dtype=np.float32))
        elif "images" in past:
            batch["history_images"] = past["images"].reshape(b, h, *past["images"].shape[1:])
        else:
            raise ValueError("HistoryDataset: the base dataset has no cameras and no features were given")
        return batch


class ObservationHistory:
    """The last h items of a rollout, padded at the start like `history_steps`.

    Args:
        length: h.
    """

    def __init__(self, length: int) -> None:
        if length < 1:
            raise ValueError(f"ObservationHistory length must be >= 1, got {length}")
        self.length = length
        self._items: deque[torch.Tensor] = deque(maxlen=length)

    def __len__(self) -> int:
        return len(self._items)

    def reset(self) -> None:
        """Forget the rollout."""
        self._items.clear()

    def push(self, item: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Add the current step's item (any shape S); return the window (h, *S) and its pad (h,) bool."""
        self._items.append(item)
        missing = self.length - len(self._items)
        window = torch.stack([self._items[0]] * missing + list(self._items))
        pad = torch.arange(self.length) < missing
        return window, pad


class ObsPreprocessor:
    """Env observation -> the model's normalized tensors, and predictions -> env actions.

    Args:
        cameras: Camera names, in the model's order.
        image_size: (H, W) the frames are resized to (as the dataset resizes them).
        state_dim: Size of qpos.
        stats: {"qpos": {"mean", "std"}, "action": {...}} (the run's stats.json).
        device: Torch device of the model.
    """

    def __init__(self, cameras: Sequence[str], image_size: tuple[int, int], state_dim: int,
                 stats: dict[str, dict[str, list[float]]], device: str = "cpu") -> None:
        self.cameras = tuple(cameras)
        self.image_size = tuple(image_size)
        self.state_dim = state_dim
        self.device = torch.device(device)
        self._stats = {}
        for key in ("qpos", "action"):
            if key not in stats:
                raise ValueError(f"policy stats lack {key!r} (have {sorted(stats)}); use the run's stats.json")
            self._stats[key] = tuple(np.asarray(stats[key][s], dtype=np.float64) for s in ("mean", "std"))

    def qpos(self, obs: dict[str, Any]) -> torch.Tensor:
        """obs["qpos"] (S,) -> (1, S) float32 normalized."""
        value = np.asarray(obs.get("qpos", ()), dtype=np.float64)
        if value.shape != (self.state_dim,):
            raise ValueError(f"obs['qpos'] has shape {value.shape}; the run was trained with qpos of size "
                             f"{self.state_dim}")
        mean, std = self._stats["qpos"]
        return torch.from_numpy((value - mean) / std).float().to(self.device)[None]

    def images(self, obs: dict[str, Any]) -> torch.Tensor:
        """obs["images"] {camera: (h, w, 3) uint8} -> (1, N, 3, H, W) uint8 at the model's size."""
        images = obs.get("images", {})
        missing = [cam for cam in self.cameras if cam not in images]
        if missing:
            raise ValueError(f"the observation lacks cameras {missing} (has {sorted(images)}); the run was "
                             f"trained with {self.cameras}")
        frames = []
        for cam in self.cameras:
            frame = np.asarray(images[cam])
            if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
                raise ValueError(f"camera {cam!r} must give an (H, W, 3) uint8 frame, got {frame.shape} {frame.dtype}")
            frames.append(decode_frame(frame, self.image_size))
        stacked = np.stack(frames) if frames else np.zeros((0, 3, *self.image_size), np.uint8)
        return torch.from_numpy(stacked).to(self.device)[None]

    def action(self, normalized: torch.Tensor) -> np.ndarray:
        """Normalized actions (..., A) -> float64 env actions."""
        mean, std = self._stats["action"]
        return normalized.detach().float().cpu().numpy().astype(np.float64) * std + mean


class ChunkRunner:
    """Turns a chunk-predicting model into one action per step: open loop or ensembled.

    Args:
        chunk_size: k.
        action_dim: Size of one action.
        temporal_ensemble_m: None runs each chunk open loop for `query_every` steps; a
            number m queries every step and ensembles (`TemporalEnsembler`).
        query_every: Steps between queries without ensembling (default k; 1..k).
    """

    def __init__(self, chunk_size: int, action_dim: int, temporal_ensemble_m: float | None = None,
                 query_every: int | None = None) -> None:
        if temporal_ensemble_m is not None and query_every not in (None, 1):
            raise ValueError(f"temporal ensembling queries every step; got query_every={query_every}")
        self.query_every = 1 if temporal_ensemble_m is not None else (query_every or chunk_size)
        if not 1 <= self.query_every <= chunk_size:
            raise ValueError(f"query_every must be in 1..chunk_size={chunk_size}, got {query_every}")
        self.ensembler = None
        if temporal_ensemble_m is not None:
            self.ensembler = TemporalEnsembler(chunk_size, action_dim, temporal_ensemble_m)
        self._chunk: np.ndarray | None = None
        self._t = 0

    def reset(self) -> None:
        """Start a new rollout."""
        self._chunk = None
        self._t = 0
        if self.ensembler is not None:
            self.ensembler.reset()

    def step(self, predict_chunk: Callable[[], np.ndarray]) -> np.ndarray:
        """The action for this step; `predict_chunk()` -> (k, A) is called when a query is due."""
        if self.ensembler is not None:
            action = self.ensembler.update(predict_chunk())
        else:
            if self._t % self.query_every == 0:
                self._chunk = predict_chunk()
            action = self._chunk[self._t % self.query_every].copy()
        self._t += 1
        return action


class ChunkPolicy:
    """A model that maps {"qpos" (1, S), "images" (1, N, 3, H, W)} to {"action" (1, k, A)},
    behind the `Policy` interface (BC-ConvMLP, VINN). The model is copied, in eval mode.

    Args:
        model: The trained model.
        cfg: Its config (cameras, image_size, state_dim, action_dim, chunk_size).
        stats: The run's normalization stats.
        temporal_ensemble_m, query_every: As `ChunkRunner`.
        device: Torch device to run on.

    Attributes:
        latencies_s: Wall time of each `select_action` since the last `reset()`.
        query_latencies_s: Wall time of each model query among them (every step with
            ensembling, every query_every-th chunked): what `protocol.time_policy` reports per
            query, as for ACT.
    """

    def __init__(self, model: torch.nn.Module, cfg: Any, stats: dict[str, dict[str, list[float]]],
                 temporal_ensemble_m: float | None = None, query_every: int | None = None,
                 device: str = "cpu") -> None:
        import copy

        self.cfg = cfg
        self.model = copy.deepcopy(model).eval().to(device)
        self.io = ObsPreprocessor(cfg.cameras, cfg.image_size, cfg.state_dim, stats, device)
        self.runner = ChunkRunner(cfg.chunk_size, cfg.action_dim, temporal_ensemble_m, query_every)
        self.latencies_s: list[float] = []
        self.query_latencies_s: list[float] = []

    def reset(self) -> None:
        """Start a new rollout."""
        self.runner.reset()
        self.latencies_s = []
        self.query_latencies_s = []

    def select_action(self, obs: dict[str, Any]) -> np.ndarray:
        """The (14,) float64 action for this step (see `Policy.select_action`)."""
        clock = PolicyClock(obs)
        action = self.runner.step(lambda: self._timed_query(obs))
        self.latencies_s.append(clock.seconds())
        return action

    def _timed_query(self, obs: dict[str, Any]) -> np.ndarray:
        clock = PolicyClock(obs)
        chunk = self.predict_chunk(obs)
        self.query_latencies_s.append(clock.seconds())
        return chunk

    def predict_chunk(self, obs: dict[str, Any]) -> np.ndarray:
        """One query: obs -> (k, A) float64 env actions."""
        batch = {"qpos": self.io.qpos(obs), "images": self.io.images(obs)}
        with torch.inference_mode():
            return self.io.action(self.model(batch)["action"][0])
