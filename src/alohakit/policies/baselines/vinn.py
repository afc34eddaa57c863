"""VINN: k nearest training frames by BYOL features, a weighted average of their actions.

The paper's non-parametric baseline (Sec. VI; the paper, Appendix, Table VI): the
BYOL-fine-tuned ResNet18 (`alohakit.policies.baselines.byol`) embeds every training frame; a query
retrieves the k training frames nearest to it and returns the average of their actions
(or of their next chunk_size actions: the chunked variant of the paper's Figure 8a),
weighted by softmax(-distance) as VINN does. The distance is Euclidean over the key
[visual features, state_weight * normalized qpos], so qpos distance counts with weight
state_weight (the appendix: 10 without chunking, 0 with). k is picked among
k_candidates by the lowest validation loss (`choose_k`). Retrieval is exact
(scikit-learn's NearestNeighbors, brute force).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from alohakit.policies.baselines.configs import VINNConfig
from alohakit.policies.baselines.byol import ImageEncoder, frozen
from alohakit.policies.baselines.convmlp import chunk_l1_loss
from alohakit.policies.baselines.history import ChunkPolicy

MEMORY = ("mem_features", "mem_qpos", "mem_action", "mem_is_pad")


class VINN(nn.Module):
    """VINN's frozen encoder and its memory of training frames; `build_vinn(cfg)` makes one.

    Args:
        encoder: The (BYOL-trained) image encoder; frozen here.
        state_dim, action_dim, chunk_size: Shapes.
        state_weight: Weight of qpos in the retrieval key.
        k: Neighbours averaged (changed by `choose_k`; saved with the state dict).
    """

    def __init__(self, encoder: ImageEncoder, state_dim: int, action_dim: int, chunk_size: int,
                 state_weight: float, k: int) -> None:
        super().__init__()
        self.encoder = frozen(encoder)
        self.chunk_size = chunk_size
        self.state_weight = state_weight
        self.register_buffer("k", torch.tensor(k))
        self.register_buffer("mem_features", torch.zeros(0, encoder.feature_dim))  # (M, F)
        self.register_buffer("mem_qpos", torch.zeros(0, state_dim))  # (M, S) normalized
        self.register_buffer("mem_action", torch.zeros(0, chunk_size, action_dim))  # (M, k, A) normalized
        self.register_buffer("mem_is_pad", torch.zeros(0, chunk_size, dtype=torch.bool))  # (M, k)
        self._index: Any = None

    def train(self, mode: bool = True) -> VINN:
        super().train(mode)
        self.encoder.eval()  # frozen: never in training mode
        return self

    def keys(self, features: torch.Tensor, qpos: torch.Tensor) -> np.ndarray:
        """(B, F), (B, S) -> (B, F+S) float64 retrieval keys [features, state_weight * qpos]."""
        return torch.cat((features, self.state_weight * qpos), dim=1).double().cpu().numpy()

    def fit(self, features: torch.Tensor, qpos: torch.Tensor, action: torch.Tensor, is_pad: torch.Tensor) -> None:
        """Set the memory: (M, F) features, (M, S) qpos, (M, k, A) next actions, (M, k) pads."""
        if not len(features) == len(qpos) == len(action) == len(is_pad) > 0:
            raise ValueError("VINN.fit needs the same positive number of features, qpos, actions and pads")
        self.mem_features, self.mem_qpos = features.float(), qpos.float()
        self.mem_action, self.mem_is_pad = action[:, : self.chunk_size].float(), is_pad[:, : self.chunk_size]
        self._index = None

    def index(self) -> Any:
        """The exact nearest-neighbour index over the memory's keys (built on first use)."""
        if self._index is None:
            from sklearn.neighbors import NearestNeighbors

            if len(self.mem_features) == 0:
                raise ValueError("VINN has no memory: call fit with the training frames first")
            self._index = NearestNeighbors(algorithm="brute").fit(self.keys(self.mem_features, self.mem_qpos))
        return self._index

    def neighbours(self, features: torch.Tensor, qpos: torch.Tensor, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Distances and memory indices (B, k) of the k nearest frames, nearest first."""
        k = min(k, len(self.mem_features))
        return self.index().kneighbors(self.keys(features, qpos), n_neighbors=k)

    def average(self, distances: np.ndarray, indices: np.ndarray) -> torch.Tensor:
        """softmax(-distance)-weighted mean of the neighbours' chunks, padded steps left out: (B, k, A)."""
        weights = torch.softmax(-torch.from_numpy(distances), dim=1).float()  # (B, n)
        idx = torch.from_numpy(indices)
        valid = (~self.mem_is_pad[idx]).float() * weights[..., None]  # (B, n, k)
        total = (valid[..., None] * self.mem_action[idx]).sum(dim=1)  # (B, k, A)
        # a step padded in every neighbour gets 0, the mean action (all its weights are 0)
        return total / valid.sum(dim=1).clamp_min(1e-12)[..., None]

    def forward(self, batch: dict[str, torch.Tensor], k: int | None = None) -> dict[str, torch.Tensor]:
        """batch "qpos" (B, S), "images" (B, N, 3, H, W) uint8 (or "features" (B, F)) -> {"action": (B, k, A)}."""
        features = batch["features"] if "features" in batch else self.encoder(batch["images"])
        distances, indices = self.neighbours(features, batch["qpos"], int(self.k) if k is None else k)
        return {"action": self.average(distances, indices)}

    @torch.no_grad()
    def choose_k(self, validation: dict[str, torch.Tensor], candidates: tuple[int, ...],
                 cfg: VINNConfig) -> dict[int, float]:
        """Set `k` to the candidate with the lowest validation L1; return {k: loss}.

        Args:
            validation: A batch of validation frames (not in the memory): "qpos",
                "images" or "features", "action", "is_pad".
        """
        if "features" not in validation:
            validation = {**validation, "features": self.encoder(validation["images"])}
        losses = {k: chunk_l1_loss(self(validation, k=k), validation, cfg)[0].item() for k in candidates}
        self.k.fill_(min(losses, key=losses.get))
        return losses

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        # the memory's size is the dataset's: take the saved shapes before loading
        for name in MEMORY:
            if prefix + name in state_dict:
                saved = state_dict[prefix + name]
                setattr(self, name, torch.empty_like(saved))
        self._index = None
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)


def build_vinn(cfg: VINNConfig) -> VINN:
    """An empty VINN of `cfg` (the only reader of VINNConfig): load the BYOL encoder into
    `model.encoder`, then `fit` (the training frames' features, qpos and next actions) and `choose_k`."""
    encoder = ImageEncoder(len(cfg.cameras))
    return VINN(encoder, cfg.state_dim, cfg.action_dim, cfg.chunk_size, cfg.state_weight, cfg.k)


vinn_loss = chunk_l1_loss  # validation loss; VINN is not trained by gradient


class VINNPolicy(ChunkPolicy):
    """VINN behind the `Policy` interface (`ChunkPolicy`'s arguments); the paper ran its chunked
    variant without temporal ensembling (Figure 8b: ensembling hurt VINN)."""
