"""ACT: the CVAE action-chunking transformer (Zhao et al. 2023, Section IV; tonyzhaozh/act
detr/models/detr_vae.py), and its loss.

Training: a CVAE encoder reads [CLS, qpos, a_t..a_t+k-1] (padded actions masked) and gives
a 32-d Gaussian z. The policy (the CVAE decoder) encodes [z, qpos, (env_state), image
tokens] with a transformer encoder and decodes k learned queries into k actions.
Inference: z = 0. All cameras go through the shared ResNet18 as one batch.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from alohakit.policies.backbone import BACKBONE_CHANNELS, Backbone, build_backbone, feature_size
from alohakit.policies.config import ACTConfig
from alohakit.policies.position_encoding import sine_table_1d, sine_table_2d
from alohakit.policies.transformer import Decoder, Encoder, build_decoder, build_encoder


class ACT(nn.Module):
    """The ACT model; `build_act(cfg)` is the way to make one.

    Args:
        backbone: Shared image backbone, or None for a policy without cameras.
        encoder: Policy transformer encoder.
        decoder: Transformer decoder.
        vae_encoder: CVAE encoder, or None when the CVAE is ablated (use_vae False).
        n_cameras: Number of camera images per sample.
        image_size: (H, W) every camera image must have.
        state_dim: qpos size.
        action_dim: Action size.
        env_state_dim: Size of the env_state token input; 0 for none.
        chunk_size: k.
        d_model: Model width.
        latent_dim: Size of z.
    """

    def __init__(
        self,
        backbone: Backbone | None,
        encoder: Encoder,
        decoder: Decoder,
        vae_encoder: Encoder | None,
        n_cameras: int,
        image_size: tuple[int, int],
        state_dim: int,
        action_dim: int,
        env_state_dim: int,
        chunk_size: int,
        d_model: int,
        latent_dim: int,
    ) -> None:
        super().__init__()
        self.backbone = backbone
        self.encoder = encoder
        self.decoder = decoder
        self.vae_encoder = vae_encoder
        self.n_cameras = n_cameras
        self.image_size = image_size
        self.chunk_size = chunk_size
        self.latent_dim = latent_dim

        # Policy inputs: one token each for z, qpos (and env_state), with learned positions.
        self.latent_proj = nn.Linear(latent_dim, d_model)
        self.qpos_proj = nn.Linear(state_dim, d_model)
        self.env_state_proj = nn.Linear(env_state_dim, d_model) if env_state_dim > 0 else None
        n_extra = 3 if env_state_dim > 0 else 2
        self.extra_pos = nn.Embedding(n_extra, d_model)
        self.query_pos = nn.Embedding(chunk_size, d_model)
        self.action_head = nn.Linear(d_model, action_dim)
        if backbone is not None:
            self.input_proj = nn.Conv2d(BACKBONE_CHANNELS, d_model, kernel_size=1)
            fh, fw = (feature_size(n, backbone.dilation) for n in image_size)
            self.feature_hw = (fh, fw)
            # Every camera gets the same 2-D table (as the original, which computes it per camera).
            table = sine_table_2d(fh, fw, d_model).repeat(n_cameras, 1)  # (N*h*w, D)
            self.register_buffer("image_pos", table[None], persistent=False)  # (1, N*h*w, D)

        # CVAE encoder over [CLS, qpos, actions]; fixed 1-D sine positions.
        if vae_encoder is not None:
            self.cls_embed = nn.Embedding(1, d_model)
            self.vae_qpos_proj = nn.Linear(state_dim, d_model)
            self.vae_action_proj = nn.Linear(action_dim, d_model)
            self.latent_head = nn.Linear(d_model, 2 * latent_dim)  # -> (mu, logvar)
            self.register_buffer("vae_pos", sine_table_1d(chunk_size + 2, d_model)[None], persistent=False)

    def encode_latent(
        self, qpos: torch.Tensor, action: torch.Tensor, is_pad: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """CVAE encoder: qpos (B, S), action (B, k, A), is_pad (B, k) -> z, mu, logvar (B, Z)."""
        b = qpos.shape[0]
        action_tokens = self.vae_action_proj(action)  # (B, k, D)
        tokens = torch.cat(
            (
                # the projections' dtype (bf16 under autocast): a fp32 CLS would promote all
                self.cls_embed.weight.to(action_tokens.dtype).expand(b, 1, -1),  # (B, 1, D)
                self.vae_qpos_proj(qpos)[:, None],  # (B, 1, D)
                action_tokens,
            ),
            dim=1,
        )  # (B, k+2, D)
        key_pad = F.pad(is_pad, (2, 0), value=False)  # (B, k+2): CLS and qpos never padded
        cls_out = self.vae_encoder(tokens, self.vae_pos, key_pad)[:, 0]  # (B, D)
        mu, logvar = self.latent_head(cls_out).float().chunk(2, dim=-1)  # (B, Z) each
        z = mu + (0.5 * logvar).exp() * torch.randn_like(mu)  # reparameterization
        return z, mu, logvar

    def image_tokens(self, images: torch.Tensor) -> torch.Tensor:
        """images (B, N, 3, H, W) uint8 -> tokens (B, N*h*w, D), all cameras in one backbone pass."""
        b, n = images.shape[:2]
        if n != self.n_cameras or tuple(images.shape[3:]) != self.image_size or images.shape[2] != 3:
            raise ValueError(
                f"ACT expects images of shape (B, {self.n_cameras}, 3, {self.image_size[0]}, "
                f"{self.image_size[1]}), got {tuple(images.shape)}; the config's cameras/image_size "
                f"must match the data"
            )
        features = self.input_proj(self.backbone(images.flatten(0, 1)))  # (B*N, D, h, w)
        # (B*N, D, h, w) -> (B*N, h, w, D) -> (B, N*h*w, D): a view when channels-last
        return features.permute(0, 2, 3, 1).reshape(b, -1, features.shape[1])

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Predict an action chunk.

        Args:
            batch: "qpos" (B, S) float normalized; "images" (B, N, 3, H, W) uint8 when the
                model has cameras; "env_state" (B, E) float normalized when env_state_dim > 0;
                for training "action" (B, k, A) float normalized and "is_pad" (B, k) bool.

        Returns:
            "action": (B, k, A) normalized prediction. When the batch holds "action" and the
            model has a CVAE encoder, also "mu" and "logvar": (B, latent_dim) float32.
            Without "action" (inference), z = 0.
        """
        qpos = batch["qpos"]
        b = qpos.shape[0]
        out: dict[str, torch.Tensor] = {}
        if self.vae_encoder is not None and "action" in batch:
            z, out["mu"], out["logvar"] = self.encode_latent(qpos, batch["action"], batch["is_pad"])
        else:
            z = qpos.new_zeros(b, self.latent_dim)  # (B, Z): the prior mean at test time

        tokens = [self.latent_proj(z)[:, None], self.qpos_proj(qpos)[:, None]]  # (B, 1, D) each
        if self.env_state_proj is not None:
            tokens.append(self.env_state_proj(batch["env_state"])[:, None])
        pos = self.extra_pos.weight[None]  # (1, n_extra, D)
        if self.backbone is not None:
            tokens.append(self.image_tokens(batch["images"]))  # (B, N*h*w, D)
            pos = torch.cat((pos, self.image_pos), dim=1)  # (1, L, D), broadcast over the batch
        memory = self.encoder(torch.cat(tokens, dim=1), pos)  # (B, L, D)
        hidden = self.decoder(self.query_pos.weight[None], memory, pos)  # (B, k, D)
        out["action"] = self.action_head(hidden)  # (B, k, A)
        return out

    def param_groups(self, lr: float, lr_backbone: float, weight_decay: float) -> list[dict]:
        """AdamW parameter groups: the backbone in its own group (tonyzhaozh/act detr/main.py,
        ``build_ACT_model_and_optimizer``: ``lr_backbone`` for the "backbone" parameters)."""
        backbone_ids = set() if self.backbone is None else {id(p) for p in self.backbone.parameters()}
        trainable = [(n, p) for n, p in self.named_parameters() if p.requires_grad]
        groups = [
            {"params": [p for _, p in trainable if id(p) not in backbone_ids], "lr": lr,
             "weight_decay": weight_decay},
        ]
        if backbone_ids:
            groups.append({"params": [p for _, p in trainable if id(p) in backbone_ids], "lr": lr_backbone,
                           "weight_decay": weight_decay})
        return groups


def _reset_transformer_parameters(module: nn.Module) -> None:
    """Xavier-uniform init of every matrix, as DETR's Transformer._reset_parameters."""
    for p in module.parameters():
        if p.dim() > 1:
            nn.init.xavier_uniform_(p)


def build_act(cfg: ACTConfig) -> ACT:
    """Build the ACT model described by `cfg` (the only place reading ACTConfig for it)."""
    layer_args = (cfg.d_model, cfg.n_heads, cfg.dim_feedforward, cfg.dropout, cfg.pre_norm)
    encoder = build_encoder(*layer_args, n_layers=cfg.enc_layers)
    decoder = build_decoder(*layer_args, n_layers=cfg.dec_layers, output_layer=cfg.decoder_output_layer)
    vae_encoder = build_encoder(*layer_args, n_layers=cfg.vae_enc_layers) if cfg.use_vae else None
    for part in (encoder, decoder, vae_encoder):
        if part is not None:
            _reset_transformer_parameters(part)
    backbone = build_backbone(cfg.backbone_weights, cfg.backbone_norm, cfg.backbone_dilation) if cfg.cameras else None
    return ACT(
        backbone=backbone,
        encoder=encoder,
        decoder=decoder,
        vae_encoder=vae_encoder,
        n_cameras=len(cfg.cameras),
        image_size=cfg.image_size,
        state_dim=cfg.state_dim,
        action_dim=cfg.action_dim,
        env_state_dim=cfg.env_state_dim,
        chunk_size=cfg.chunk_size,
        d_model=cfg.d_model,
        latent_dim=cfg.latent_dim,
    )


def act_loss(
    out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], cfg: ACTConfig
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """ACT's training loss (Zhao et al. 2023, Section IV-B; tonyzhaozh/act policy.py, ``ACTPolicy.__call__``).

    L1 between prediction and target, zeroed where `is_pad`, averaged over B x k x A (the
    original's mean, padded entries counting as zeros), plus kl_weight * KL(q(z|.) || N(0,I))
    summed over the latent and averaged over the batch (0 without the CVAE).

    Args:
        out: `ACT.forward` output ("action", optionally "mu"/"logvar").
        batch: Holds "action" (B, k, A) and "is_pad" (B, k).
        cfg: Gives kl_weight.

    Returns:
        (loss, logs): the scalar loss; logs "l1", "kl", "loss" as detached scalar tensors
        (no .item(), so no device sync here).
    """
    pred = out["action"].float()  # (B, k, A); fp32 even under bf16 autocast
    target = batch["action"]
    pad = batch["is_pad"][..., None]  # (B, k, 1)
    # where, not a product: a padded target holding inf/nan must not leak into the loss
    l1 = torch.where(pad, 0.0, (pred - target).abs()).mean()
    if "mu" in out:
        mu, logvar = out["mu"], out["logvar"]
        kl = (-0.5 * (1 + logvar - mu.square() - logvar.exp())).sum(dim=1).mean()
    else:
        kl = pred.new_zeros(())
    loss = l1 + cfg.kl_weight * kl
    return loss, {"l1": l1.detach(), "kl": kl.detach(), "loss": loss.detach()}
