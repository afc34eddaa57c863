"""RT-1 (the paper, Sec. VI and Appendix, Table VII) from robotic-transformer-pytorch's blocks.

A window of h frames (all cameras) goes through MaxViT, FiLM-conditioned on an instruction
embedding; TokenLearner cuts each image to num_tokens tokens; a causal transformer (frames
attend to their own and earlier frames) with FiLM in every layer reads them, and each
frame's pooled token gives 256-bin logits per action dimension.

There is no language here, so the instruction is one learned embedding (instruction_dim)
shared by every sample; the library's RT1 class cannot be used as it is because its
TextConditioner builds a T5 encoder from the hub. With probability cond_drop_prob the
instruction is swapped for a learned null embedding in training (the table's
"cond drop prob"), as the library does with text. One qpos token per frame is added
when use_qpos (ALOHA's joint-space actions need the joint positions; RT-1 has none).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from alohakit.policies.baselines.configs import RT1Config
from alohakit.policies.baselines.history import ObservationHistory, ObsPreprocessor


class InstructionFiLM(nn.Module):
    """FiLM functions from a fixed learned instruction embedding, one per conditioned layer.

    Args:
        instruction_dim: Size of the embedding.
        hidden_dims: Width of each conditioned layer.
        channel_first: Per layer, whether its hiddens are (B, C, ...) (MaxViT) or (B, n, C).
        cond_drop_prob: Chance per sample of the null embedding in training.
    """

    def __init__(self, instruction_dim: int, hidden_dims: list[int], channel_first: list[bool],
                 cond_drop_prob: float) -> None:
        super().__init__()
        from classifier_free_guidance_pytorch.classifier_free_guidance_pytorch import FiLM

        self.instruction = nn.Parameter(torch.randn(instruction_dim))
        self.null = nn.Parameter(torch.randn(instruction_dim))
        self.stem = nn.Sequential(nn.Linear(instruction_dim, 2 * instruction_dim), nn.SiLU())
        self.films = nn.ModuleList(FiLM(2 * instruction_dim, d) for d in hidden_dims)
        self.channel_first = channel_first
        self.cond_drop_prob = cond_drop_prob

    def forward(self, batch_size: int, repeats: list[int], first: int = 0) -> tuple[Any, ...]:
        """The functions of layers first, first + 1, ...: one per entry of `repeats`, layer
        first + i's hiddens having batch batch_size * repeats[i]."""
        embed = self.instruction.expand(batch_size, -1)
        if self.training and self.cond_drop_prob > 0:
            drop = torch.rand(batch_size, 1, device=embed.device) < self.cond_drop_prob
            embed = torch.where(drop, self.null, embed)
        cond = self.stem(embed)  # (B, 2 * instruction_dim)
        layers = zip(self.films[first:], repeats, self.channel_first[first:])
        return tuple(self._fn(film, cond.repeat_interleave(r, dim=0), channels) for film, r, channels in layers)

    @staticmethod
    def _fn(film: nn.Module, cond: torch.Tensor, channel_first: bool) -> Any:
        if not channel_first:
            return lambda x: film(cond, x)
        # (B, C, H, W) -> (B, H*W, C) for FiLM, and back
        return lambda x: film(cond, x.flatten(2).transpose(1, 2)).transpose(1, 2).reshape(x.shape)


class RT1(nn.Module):
    """The RT-1 model; `build_rt1(cfg)` makes one.

    Args:
        vit: robotic-transformer-pytorch MaxViT.
        film: `InstructionFiLM` for the MaxViT stages, then each transformer sub-layer.
        token_learner, transformer: robotic-transformer-pytorch's TokenLearner, Transformer.
        n_cameras, state_dim, action_dim, history, action_bins, use_qpos: Shapes.
    """

    def __init__(self, vit: nn.Module, film: InstructionFiLM, token_learner: nn.Module, transformer: nn.Module,
                 n_cameras: int, state_dim: int, action_dim: int, history: int, action_bins: int,
                 use_qpos: bool) -> None:
        super().__init__()
        self.vit, self.film, self.token_learner, self.transformer = vit, film, token_learner, transformer
        self.n_cameras, self.history, self.action_bins = n_cameras, history, action_bins
        dim = vit.embed_dim
        self.qpos_proj = nn.Linear(state_dim, dim) if use_qpos else None
        self.to_logits = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, action_dim * action_bins))
        # per-dimension range of the normalized actions, set from the data by fit_bins
        self.register_buffer("action_low", torch.full((action_dim,), -3.0))
        self.register_buffer("action_high", torch.full((action_dim,), 3.0))

    def fit_bins(self, actions: np.ndarray) -> None:
        """Set each dimension's bin range to the min..max of the (M, A) normalized training actions."""
        actions = torch.as_tensor(np.asarray(actions), dtype=torch.float32)
        self.action_low.copy_(actions.min(dim=0).values)
        self.action_high.copy_(torch.maximum(actions.max(dim=0).values, self.action_low + 1e-6))

    def discretize(self, actions: torch.Tensor) -> torch.Tensor:
        """(..., A) -> (..., A) long bins, uniform over [low, high], clamped."""
        unit = (actions - self.action_low) / (self.action_high - self.action_low)
        return (unit * (self.action_bins - 1)).round().clamp(0, self.action_bins - 1).long()

    def undiscretize(self, bins: torch.Tensor) -> torch.Tensor:
        """(..., A) bins -> (..., A) bin centres."""
        return self.action_low + bins.float() / (self.action_bins - 1) * (self.action_high - self.action_low)

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """batch "history_images" (B, h, N, 3, H, W) uint8, "history_qpos" (B, h, S) ->
        {"logits": (B, h, A, action_bins)}, one action per frame (causal); with
        "history_action" (B, h, A) also its "target_bins" (B, h, A)."""
        images = batch["history_images"]
        b, h, n = images.shape[:3]
        if h != self.history or n != self.n_cameras:
            raise ValueError(f"RT-1 was built for {self.history} frames of {self.n_cameras} cameras, got "
                             f"history_images {tuple(images.shape)}")
        n_vit = self._n_vit()
        cond = self.film(b, [h * n] * n_vit + [1] * (len(self.film.films) - n_vit))
        tokens = self._frame_tokens(images.flatten(0, 1), cond[:n_vit]).reshape(b, h, -1, self.vit.embed_dim)
        out = {"logits": self._logits(tokens, batch["history_qpos"], cond[n_vit:])}
        if "history_action" in batch:  # training: each frame's target bins, for rt1_loss
            out["target_bins"] = self.discretize(batch["history_action"])  # (B, h, A)
        return out

    def frame_tokens(self, images: torch.Tensor) -> torch.Tensor:
        """Eval: (B, N, 3, H, W) uint8, one frame of each sample -> its (B, N*T, D) tokens. A frame's
        tokens do not depend on the other frames (MaxViT and TokenLearner run per image, the
        FiLM instruction is fixed), so a rollout computes each frame's once (RT1Policy)."""
        n_vit = self._n_vit()
        return self._frame_tokens(images, self.film(images.shape[0], [images.shape[1]] * n_vit))

    def logits_from_tokens(self, tokens: torch.Tensor, qpos: torch.Tensor) -> torch.Tensor:
        """Eval: (B, h, N*T, D) frame tokens and (B, h, S) qpos -> (B, h, A, action_bins)."""
        n_vit = self._n_vit()
        cond = self.film(tokens.shape[0], [1] * (len(self.film.films) - n_vit), first=n_vit)
        return self._logits(tokens, qpos, cond)

    def _n_vit(self) -> int:  # FiLM layers of the MaxViT; the transformer's come after them
        return len(self.film.films) - 2 * len(self.transformer.layers)

    def _frame_tokens(self, images: torch.Tensor, cond: tuple[Any, ...]) -> torch.Tensor:
        """(F, N, 3, H, W) uint8 frames -> (F, N*T, D): MaxViT maps, TokenLearner's T tokens each."""
        f, n = images.shape[:2]
        maps = self.vit(images.flatten(0, 1).float() / 255.0, cond_fns=cond, return_embeddings=True)
        tokens = self.token_learner(maps)  # (F*N, D, T)
        return tokens.reshape(f, n, *tokens.shape[1:]).permute(0, 1, 3, 2).flatten(1, 2)  # (F, N*T, D)

    def _logits(self, tokens: torch.Tensor, qpos: torch.Tensor, cond: tuple[Any, ...]) -> torch.Tensor:
        """(B, h, N*T, D) frame tokens, (B, h, S) qpos -> (B, h, A, action_bins), causal over frames."""
        from robotic_transformer_pytorch.robotic_transformer_pytorch import posemb_sincos_1d

        b, h = tokens.shape[:2]
        if self.qpos_proj is not None:
            tokens = torch.cat((tokens, self.qpos_proj(qpos)[:, :, None]), dim=2)
        per_frame = tokens.shape[2]
        tokens = tokens + posemb_sincos_1d(h, tokens.shape[-1], dtype=tokens.dtype, device=tokens.device)[:, None]
        frame = torch.arange(h, device=tokens.device).repeat_interleave(per_frame)
        allowed = frame[:, None] >= frame[None, :]  # a token sees its own frame and earlier ones
        hidden = self.transformer(tokens.flatten(1, 2), cond_fns=cond, attn_mask=allowed)
        pooled = hidden.reshape(b, h, per_frame, -1).mean(dim=2)  # (B, h, D)
        return self.to_logits(pooled).reshape(b, h, -1, self.action_bins)


def build_rt1(cfg: RT1Config) -> RT1:
    """The RT-1 model of `cfg` (the only reader of RT1Config); call `fit_bins` before training."""
    from robotic_transformer_pytorch import MaxViT
    from robotic_transformer_pytorch.robotic_transformer_pytorch import TokenLearner, Transformer

    vit = MaxViT(num_classes=1, dim=cfg.vit_dim, depth=cfg.vit_depth, dim_head=cfg.vit_dim_head,
                 dim_conv_stem=cfg.vit_dim_conv_stem, window_size=cfg.window_size,
                 mbconv_expansion_rate=cfg.mbconv_expansion_rate, mbconv_shrinkage_rate=cfg.mbconv_shrinkage_rate,
                 dropout=cfg.vit_dropout)
    vit.mlp_head = nn.Identity()  # classifier head unused: RT-1 reads the feature maps
    n_vit = len(vit.cond_hidden_dims)
    film = InstructionFiLM(cfg.instruction_dim, [*vit.cond_hidden_dims, *[vit.embed_dim] * (2 * cfg.depth)],
                           [True] * n_vit + [False] * (2 * cfg.depth), cfg.cond_drop_prob)
    token_learner = TokenLearner(dim=vit.embed_dim, num_output_tokens=cfg.num_tokens)
    transformer = Transformer(dim=vit.embed_dim, dim_head=cfg.dim_head, heads=cfg.heads, depth=cfg.depth)
    return RT1(vit, film, token_learner, transformer, len(cfg.cameras), cfg.state_dim, cfg.action_dim,
               cfg.history, cfg.action_bins, cfg.use_qpos)


def rt1_loss(out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor],
             cfg: RT1Config) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Cross-entropy of every unpadded frame's action bins (out["target_bins"]); batch "history_pad" (B, h)."""
    keep = ~batch["history_pad"]  # (B, h)
    logits = out["logits"][keep].float()  # (M, A, bins)
    target = out["target_bins"][keep]  # (M, A)
    ce = F.cross_entropy(logits.flatten(0, 1), target.flatten())
    return ce, {"ce": ce.detach(), "loss": ce.detach()}


class RT1Policy:
    """RT-1 behind the `Policy` interface, keeping the tokens of the rollout's last h frames
    (each frame through MaxViT once, not h times); the action is the centre of the most
    likely bin of the current frame.

    Args:
        model: The trained RT-1 (copied, eval mode).
        cfg: Its config.
        stats: The run's normalization stats.
        device: Torch device.
    """

    def __init__(self, model: RT1, cfg: RT1Config, stats: dict[str, dict[str, list[float]]],
                 device: str = "cpu") -> None:
        import copy

        self.model = copy.deepcopy(model).eval().to(device)
        self.io = ObsPreprocessor(cfg.cameras, cfg.image_size, cfg.state_dim, stats, device)
        self.tokens = ObservationHistory(cfg.history)
        self.qpos = ObservationHistory(cfg.history)

    def reset(self) -> None:
        """Start a new rollout: forget the frames."""
        self.tokens.reset()
        self.qpos.reset()

    def select_action(self, obs: dict[str, Any]) -> np.ndarray:
        """The (14,) float64 action for this step (see `Policy.select_action`)."""
        with torch.inference_mode():
            tokens, _ = self.tokens.push(self.model.frame_tokens(self.io.images(obs))[0])  # (h, N*T, D)
            qpos, _ = self.qpos.push(self.io.qpos(obs)[0])  # (h, S)
            logits = self.model.logits_from_tokens(tokens[None], qpos[None])
            return self.io.action(self.model.undiscretize(logits[0, -1].argmax(dim=-1)))
