"""BeT: a GPT over a history of frozen BYOL features and qpos, predicting a k-means action bin
and a continuous offset from its centre (the paper, Sec. VI and Appendix, Table V).

Actions (normalized, 14-d) are clustered into n_bins k-means centres (scikit-learn) with
`fit_bins` before training. For each step of the window the GPT (causal) gives bin logits
(B, h, n_bins) and one offset per bin (B, h, n_bins, A). Loss: focal loss (gamma 2) on the
bin of the true action plus offset_loss_scale x the MSE of the true bin's offset, over
all unpadded steps of the window. Acting: the bin of the last step is sampled (or argmax)
and its centre plus offset is the action (no chunking, as the paper says of BeT).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from alohakit.policies.baselines.configs import BeTConfig
from alohakit.policies.baselines.byol import ImageEncoder, frozen
from alohakit.policies.baselines.history import ObservationHistory, ObsPreprocessor


def causal_mask(n: int, device: torch.device) -> torch.Tensor:
    """(n, n) bool, True where a step may NOT attend (the future)."""
    return torch.ones(n, n, dtype=torch.bool, device=device).triu(1)


class BeT(nn.Module):
    """The BeT model; `build_bet(cfg)` makes one.

    Args:
        encoder: Frozen (BYOL-trained) image encoder.
        gpt: Causal transformer over (B, h, d_model) tokens.
        state_dim, action_dim, history, d_model, n_bins: Shapes.
    """

    def __init__(self, encoder: ImageEncoder, gpt: nn.Module, state_dim: int, action_dim: int, history: int,
                 d_model: int, n_bins: int) -> None:
        super().__init__()
        self.encoder = frozen(encoder)
        self.gpt = gpt
        self.history = history
        self.n_bins = n_bins
        self.action_dim = action_dim
        self.obs_proj = nn.Linear(encoder.feature_dim + state_dim, d_model)
        self.pos = nn.Parameter(torch.zeros(1, history, d_model))
        nn.init.normal_(self.pos, std=0.02)
        self.norm = nn.LayerNorm(d_model)
        self.head = nn.Linear(d_model, n_bins * (1 + action_dim))
        self.register_buffer("centers", torch.zeros(n_bins, action_dim))  # (n_bins, A), set by fit_bins

    def train(self, mode: bool = True) -> BeT:
        super().train(mode)
        self.encoder.eval()
        return self

    def fit_bins(self, actions: np.ndarray, seed: int = 0) -> None:
        """k-means the (M, A) normalized training actions into the n_bins centres."""
        from sklearn.cluster import KMeans

        if len(actions) < self.n_bins:
            raise ValueError(f"BeT needs at least n_bins={self.n_bins} actions to fit its bins, got {len(actions)}")
        km = KMeans(n_clusters=self.n_bins, n_init=4, random_state=seed).fit(np.asarray(actions, np.float64))
        self.centers.copy_(torch.from_numpy(km.cluster_centers_).float())

    def discretize(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(..., A) actions -> nearest centre (...) long and offset from it (..., A)."""
        bins = torch.cdist(actions.reshape(-1, self.action_dim), self.centers).argmin(dim=1)
        bins = bins.reshape(actions.shape[:-1])
        return bins, actions - self.centers[bins]

    def features(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """(B, h, F) frozen features: batch "history_features", or encoded "history_images"."""
        if "history_features" in batch:
            return batch["history_features"]
        images = batch["history_images"]  # (B, h, N, 3, H, W)
        with torch.no_grad():
            return self.encoder(images.flatten(0, 1)).reshape(*images.shape[:2], -1)

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """batch "history_qpos" (B, h, S) and features/images -> "logits" (B, h, n_bins),
        "offsets" (B, h, n_bins, A); with "history_action" (B, h, A) also its "target_bins"
        (B, h) and "target_offsets" (B, h, A)."""
        qpos = batch["history_qpos"]
        b, h = qpos.shape[:2]
        if h != self.history:
            raise ValueError(f"BeT was built for a history of {self.history} steps, got {h}")
        x = self.obs_proj(torch.cat((self.features(batch), qpos), dim=-1)) + self.pos  # (B, h, D)
        hidden = self.norm(self.gpt(x, mask=causal_mask(h, x.device), is_causal=True))
        out = self.head(hidden)  # (B, h, n_bins * (1 + A))
        logits, offsets = out.split((self.n_bins, self.n_bins * self.action_dim), dim=-1)
        result = {"logits": logits, "offsets": offsets.reshape(b, h, self.n_bins, self.action_dim)}
        if "history_action" in batch:  # training: the targets' bins and offsets, for bet_loss
            result["target_bins"], result["target_offsets"] = self.discretize(batch["history_action"])
        return result

    def act(self, out: dict[str, torch.Tensor], generator: torch.Generator | None) -> torch.Tensor:
        """The last step's action (B, A): a sampled bin (argmax without a generator) plus its offset."""
        logits = out["logits"][:, -1].float()  # (B, n_bins)
        if generator is None:
            bins = logits.argmax(dim=1)
        else:
            bins = torch.multinomial(logits.softmax(dim=1), 1, generator=generator)[:, 0]
        offsets = out["offsets"][:, -1][torch.arange(len(bins)), bins]  # (B, A)
        return self.centers[bins] + offsets


def build_bet(cfg: BeTConfig) -> BeT:
    """The BeT model of `cfg` (the only reader of BeTConfig): load the BYOL encoder into
    `model.encoder` and call `fit_bins` on the training actions before training."""
    layer = nn.TransformerEncoderLayer(cfg.d_model, cfg.n_heads, 4 * cfg.d_model, cfg.dropout,
                                       activation="gelu", batch_first=True, norm_first=True)
    gpt = nn.TransformerEncoder(layer, cfg.n_layers, enable_nested_tensor=False)
    encoder = ImageEncoder(len(cfg.cameras))
    return BeT(encoder, gpt, cfg.state_dim, cfg.action_dim, cfg.history, cfg.d_model, cfg.n_bins)


def focal_loss(logits: torch.Tensor, target: torch.Tensor, gamma: float) -> torch.Tensor:
    """Per-element softmax focal loss -(1 - p_t)^gamma log p_t: logits (M, C), target (M,) -> (M,)."""
    logp = F.log_softmax(logits.float(), dim=-1).gather(1, target[:, None])[:, 0]
    return -((1 - logp.exp()) ** gamma) * logp


def bet_loss(out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor],
             cfg: BeTConfig) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Focal loss on the bins plus offset_loss_scale x offset MSE over the unpadded window steps.

    Args:
        out: `BeT.forward` output of a batch with "history_action" (its target bins, offsets).
        batch: Holds "history_pad" (B, h).
        cfg: Gives focal_gamma and offset_loss_scale.
    """
    keep = ~batch["history_pad"].reshape(-1)  # (B*h,)
    bins, offsets = out["target_bins"], out["target_offsets"]  # (B, h), (B, h, A)
    bins, offsets = bins.reshape(-1)[keep], offsets.reshape(-1, offsets.shape[-1])[keep]
    logits = out["logits"].reshape(-1, out["logits"].shape[-1])[keep]
    pred = out["offsets"].reshape(-1, *out["offsets"].shape[-2:])[keep]  # (M, n_bins, A)
    focal = focal_loss(logits, bins, cfg.focal_gamma).mean()
    offset = F.mse_loss(pred[torch.arange(len(bins)), bins].float(), offsets)
    loss = focal + cfg.offset_loss_scale * offset
    return loss, {"focal": focal.detach(), "offset_mse": offset.detach(), "loss": loss.detach()}


class BeTPolicy:
    """BeT behind the `Policy` interface, keeping the window of the rollout's last h steps.

    Args:
        model: The trained BeT (copied, eval mode).
        cfg: Its config.
        stats: The run's normalization stats.
        seed: Seed of the bin sampling, restarted by `reset()` (cfg.sample_bins False: argmax).
        device: Torch device.
    """

    def __init__(self, model: BeT, cfg: BeTConfig, stats: dict[str, dict[str, list[float]]], seed: int = 0,
                 device: str = "cpu") -> None:
        import copy

        self.model = copy.deepcopy(model).eval().to(device)
        self.io = ObsPreprocessor(cfg.cameras, cfg.image_size, cfg.state_dim, stats, device)
        self.window = ObservationHistory(cfg.history)
        self.seed = seed
        self.generator = torch.Generator(device) if cfg.sample_bins else None
        self.reset()

    def reset(self) -> None:
        """Start a new rollout: empty window, sampling restarted from the seed."""
        self.window.reset()
        if self.generator is not None:
            self.generator.manual_seed(self.seed)

    def select_action(self, obs: dict[str, Any]) -> np.ndarray:
        """The (14,) float64 action for this step (see `Policy.select_action`)."""
        qpos = self.io.qpos(obs)  # (1, S)
        with torch.inference_mode():
            features = self.model.encoder(self.io.images(obs))  # (1, F)
            step, _ = self.window.push(torch.cat((features, qpos), dim=1)[0])  # (h, F+S)
            f = self.model.encoder.feature_dim
            out = self.model({"history_features": step[None, :, :f], "history_qpos": step[None, :, f:]})
            return self.io.action(self.model.act(out, self.generator)[0])
