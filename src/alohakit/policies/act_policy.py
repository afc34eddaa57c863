"""ACTPolicy: the trained ACT model behind the `Policy` interface.

It normalizes the observation with the training statistics, runs the model under
`torch.inference_mode` (z = 0), unnormalizes the chunk and either executes it open loop,
querying every `query_every` steps, or queries every step and temporally ensembles
(Zhao et al. 2023, Section IV-A; tonyzhaozh/act imitate_episodes.py, ``temporal_agg``).

The policy runs its own inference copy of the model, built once by
`alohakit.policies.cpu_inference.inference_model`, with eval mode set once (LeRobot's
lerobot/policies/act/modeling_act.py calls ``self.eval()`` in every ``select_action``).
Build a new ACTPolicy after further training.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from alohakit.data.frames import decode_frame
from alohakit.policies.act import ACT
from alohakit.policies.base import PolicyClock
from alohakit.policies.config import PRECISIONS, ACTConfig
from alohakit.policies.cpu_inference import inference_model
from alohakit.policies.temporal_ensemble import TemporalEnsembler

class ACTPolicy:
    """ACT behind the Policy interface (docs/ARCHITECTURE.md, "Policy").

    Args:
        model: A trained `ACT` (from `build_act` + a checkpoint). It is copied, not modified.
        cfg: The run's config (cameras, image size, chunk size, dims).
        stats: Normalization stats: {"qpos": {"mean", "std"}, "action": {...}, and
            "env_state" when cfg.env_state_dim > 0}, std already clipped.
        temporal_ensemble_m: None executes chunks open loop; a number m queries every step
            and ensembles with weights exp(-m * i), i = 0 the oldest (paper: 0.01).
        query_every: Steps between queries without ensembling (default k; 1..k).
        device: Torch device to run on.
        precision: "fp32", or "bf16" (weights and activations in bfloat16; on CPUs with AMX
            much faster, see benchmarks/bench_act_speed.py).

    Attributes:
        latencies_s: Wall time in seconds of each `select_action` call since the last
            `reset()` (preprocessing, model when queried, ensembling), for the evaluator.
        queried: Per `select_action` call since `reset()`, whether it queried the model.
        query_latencies_s: Wall time of each model query (`predict_chunk`: preprocessing,
            model, unnormalization) since `reset()`: in chunked mode most steps read the
            chunk, so the per-step figures hide these.
    """

    def __init__(
        self,
        model: ACT,
        cfg: ACTConfig,
        stats: dict[str, dict[str, list[float]]],
        temporal_ensemble_m: float | None = None,
        query_every: int | None = None,
        device: str = "cpu",
        precision: str = "fp32",
    ) -> None:
        if precision not in PRECISIONS:
            raise ValueError(f"ACTPolicy precision must be one of {PRECISIONS}, got {precision!r}")
        k = cfg.chunk_size
        if temporal_ensemble_m is not None and query_every not in (None, 1):
            raise ValueError(
                f"ACTPolicy: temporal ensembling queries every step; got query_every={query_every}. "
                f"Pass query_every=None (or 1) with temporal_ensemble_m, or drop temporal_ensemble_m"
            )
        self.query_every = 1 if temporal_ensemble_m is not None else (k if query_every is None else query_every)
        if not 1 <= self.query_every <= k:
            raise ValueError(f"ACTPolicy query_every must be in 1..chunk_size={k}, got {query_every}")
        self.cfg = cfg
        self.device = torch.device(device)
        self.dtype = torch.bfloat16 if precision == "bf16" else torch.float32
        self.model = inference_model(model, device, precision)
        needed = ["qpos", "action"] + (["env_state"] if cfg.env_state_dim > 0 else [])
        self._stats = {}
        for key in needed:
            if key not in stats:
                raise ValueError(f"ACTPolicy stats lack {key!r} (have {sorted(stats)}); use the run's stats.json")
            mean = np.asarray(stats[key]["mean"], dtype=np.float64)
            std = np.asarray(stats[key]["std"], dtype=np.float64)
            self._stats[key] = (mean, std)
        self.ensembler = None if temporal_ensemble_m is None else TemporalEnsembler(k, cfg.action_dim,
                                                                                   temporal_ensemble_m)
        self.latencies_s: list[float] = []
        self.queried: list[bool] = []
        self.query_latencies_s: list[float] = []
        self._chunk: np.ndarray | None = None
        self._t = 0

    def reset(self) -> None:
        """Start a new rollout: clear the chunk, the ensembler and the latencies."""
        self._chunk = None
        self._t = 0
        self.latencies_s = []
        self.queried = []
        self.query_latencies_s = []
        if self.ensembler is not None:
            self.ensembler.reset()

    def select_action(self, obs: dict[str, Any]) -> np.ndarray:
        """The (14,) float64 action for the current step (see `Policy.select_action`)."""
        clock = PolicyClock(obs)
        query = self.ensembler is not None or self._t % self.query_every == 0
        if query:
            chunk = self.predict_chunk(obs)
            self.query_latencies_s.append(clock.seconds())
        if self.ensembler is not None:
            action = self.ensembler.update(chunk)
        else:
            if query:
                self._chunk = chunk
            action = self._chunk[self._t % self.query_every].copy()
        self.queried.append(query)
        self._t += 1
        self.latencies_s.append(clock.seconds())
        return action

    def predict_chunk(self, obs: dict[str, Any]) -> np.ndarray:
        """Query the model once: obs -> (k, 14) unnormalized float64 action chunk."""
        batch = self._batch(obs)
        with torch.inference_mode():
            pred = self.model(batch)["action"][0]  # (k, A) normalized
        mean, std = self._stats["action"]
        return pred.float().cpu().numpy().astype(np.float64) * std + mean

    def _normalized(self, obs: dict[str, Any], key: str, size: int) -> torch.Tensor:
        if key not in obs:
            raise ValueError(f"the observation has no {key!r} (keys {sorted(obs)}); the run needs it")
        value = np.asarray(obs[key], dtype=np.float64)
        if value.shape != (size,):
            raise ValueError(
                f"obs[{key!r}] has shape {value.shape}; the run was trained with {key} of size {size}. "
                f"Evaluate with the task and robot the run was trained on"
            )
        mean, std = self._stats[key]
        return torch.from_numpy((value - mean) / std).to(self.device, self.dtype)[None]  # (1, size)

    def _batch(self, obs: dict[str, Any]) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        batch = {"qpos": self._normalized(obs, "qpos", cfg.state_dim)}
        if cfg.env_state_dim > 0:
            batch["env_state"] = self._normalized(obs, "env_state", cfg.env_state_dim)
        if cfg.cameras:
            batch["images"] = torch.from_numpy(self._images(obs.get("images", {}))).to(self.device)[None]
        return batch

    def _images(self, images: dict[str, np.ndarray]) -> np.ndarray:
        """Camera frames -> (N, 3, H, W) uint8 at the config's size, resized as in training."""
        cfg = self.cfg
        height, width = cfg.image_size
        given = {cam: tuple(np.shape(img)) for cam, img in images.items()}
        trained = f"the run was trained with cameras {cfg.cameras} at {height}x{width}; the env gives {given}"
        missing = [cam for cam in cfg.cameras if cam not in images]
        if missing:
            raise ValueError(f"{trained}: missing {missing}. Make the env with cameras={cfg.cameras}")
        frames = []
        for cam in cfg.cameras:
            frame = np.asarray(images[cam])
            if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
                raise ValueError(f"{trained}: camera {cam!r} must be an (H, W, 3) uint8 RGB frame, "
                                 f"got {frame.shape} {frame.dtype}")
            # The dataset resizes recorded frames to image_size (cv2 INTER_AREA); the same
            # resize here keeps evaluation inputs identical. A different aspect ratio is a
            # different camera setup, not a resolution choice: refuse it.
            if abs(frame.shape[0] * width - frame.shape[1] * height) > 0.01 * frame.shape[1] * height:
                raise ValueError(f"{trained}: camera {cam!r} has aspect ratio {frame.shape[1]}:{frame.shape[0]}, "
                                 f"the run {width}:{height}. Make the env with height={height}, width={width}")
            frames.append(decode_frame(frame, cfg.image_size))  # (3, H, W)
        return np.stack(frames)  # (N, 3, H, W)
