"""ACT (Zhao et al. 2023): a conditional VAE over action chunks with a transformer policy.

Training: a transformer encoder over ``[CLS, state, a_1 .. a_horizon]`` (the CVAE's encoder,
used only in training) gives the posterior q(z | state, chunk) of a ``act_latent_dim`` latent;
z is drawn with the reparameterisation trick. The policy's transformer encoder reads
``[z, state, image tokens]`` — the image tokens are the spatial feature map of the RGB-D CNN
(the same backbones as DP, without their pooling head) of the newest frame, one token per
cell, with a fixed 2-D sine position embedding — and its decoder turns ``horizon`` learned
queries into the chunk. Loss = L1(chunk) + ``act_kl_weight`` x KL(q || N(0, I)).
At test z = 0 (the prior's mean), so ``predict_action`` is deterministic and ignores its
``generator``. ACT sees one camera frame and the newest state only, as in the paper: the older
frames of the history are unused. Temporal ensembling is left out: the evaluator executes chunks.
Transformer layers are pre-norm (more stable from scratch than DETR's post-norm).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from anyview.data.background import BackgroundRemoval
from anyview.data.dataset import Normalizer
from anyview.errors import BadConfigError, UnknownNameError
from anyview.nn.encoders import CropAugment, ResNet18GN, RgbdEncoder, SmallCNN, newest_frames
from anyview.policies.base import Policy, PolicyConfig
from anyview.policies.dp.modeling import ENCODERS
from anyview.policies.objectives import randn


class _FeatureMap(nn.Sequential):
    """A backbone's convolutional trunk: [N,4,H,W] -> [N,C,h,w] (``out_dim`` = C)."""

    def __init__(self, *layers: nn.Module, channels: int) -> None:
        super().__init__(*layers)
        self.out_dim = int(channels)


def spatial_backbone(config: PolicyConfig) -> _FeatureMap:
    """The configured RGB-D backbone without its pooling and projection head."""
    if config.encoder not in ENCODERS:
        raise UnknownNameError("encoder", config.encoder, ENCODERS)
    net = ENCODERS[config.encoder](4, config.encoder_dim)
    if isinstance(net, SmallCNN):
        return _FeatureMap(*net.features, channels=net.pool.to_maps.in_channels)
    if isinstance(net, ResNet18GN):
        return _FeatureMap(net.stem, net.layers, channels=net.proj.in_features)
    raise BadConfigError(f"encoder {config.encoder} has no spatial feature map for ACT")


def sine_pos_2d(h: int, w: int, dim: int, device: torch.device) -> Tensor:
    """[h*w, dim] fixed embedding: half the channels encode the row, half the column (DETR-like)."""
    if dim % 4:
        raise BadConfigError(f"act_width must be a multiple of 4, got {dim}")
    quarter = dim // 4
    freq = torch.exp(torch.arange(quarter, device=device) * (-math.log(10000.0) / quarter))
    ys = torch.arange(h, device=device, dtype=torch.float32)[:, None] * freq  # [h, q]
    xs = torch.arange(w, device=device, dtype=torch.float32)[:, None] * freq  # [w, q]
    y = torch.cat([ys.sin(), ys.cos()], dim=-1)[:, None].expand(h, w, 2 * quarter)
    x = torch.cat([xs.sin(), xs.cos()], dim=-1)[None].expand(h, w, 2 * quarter)
    return torch.cat([y, x], dim=-1).reshape(h * w, dim)


def _encoder(config: PolicyConfig, layers: int) -> nn.TransformerEncoder:
    layer = nn.TransformerEncoderLayer(
        config.act_width, config.act_heads, config.act_ff_dim, config.act_dropout,
        activation="relu", batch_first=True, norm_first=True,
    )  # fmt: skip
    return nn.TransformerEncoder(layer, layers, norm=nn.LayerNorm(config.act_width), enable_nested_tensor=False)


class ACTPolicy(Policy):
    def __init__(self, config: PolicyConfig, normalizer: Normalizer | None = None) -> None:
        super().__init__()
        self.config = config
        self.normalizer = normalizer
        w, c = config.act_width, config
        if w % 4:
            raise BadConfigError(f"act_width must be a multiple of 4 (the 2-D sine embedding), got {w}")
        if w % c.act_heads:
            raise BadConfigError(f"act_width {w} is not divisible by act_heads {c.act_heads}")
        if c.crop is not None and c.crop > c.image_size:
            raise BadConfigError(f"crop {c.crop} is larger than image_size {c.image_size}")
        feat = spatial_backbone(c)
        self.rgbd = RgbdEncoder(feat, CropAugment(c.crop) if c.crop else None)
        self.background = BackgroundRemoval.from_config(c)
        self.input_proj = nn.Conv2d(feat.out_dim, w, 1)
        self.state_proj = nn.Linear(c.state_dim, w)
        self.latent_proj = nn.Linear(c.act_latent_dim, w)
        self.extra_pos = nn.Parameter(torch.randn(1, 2, w) * 0.02)  # the z and state tokens
        self.encoder = _encoder(c, c.act_enc_layers)
        dec = nn.TransformerDecoderLayer(
            w, c.act_heads, c.act_ff_dim, c.act_dropout, activation="relu", batch_first=True, norm_first=True
        )
        self.decoder = nn.TransformerDecoder(dec, c.act_dec_layers, norm=nn.LayerNorm(w))
        self.queries = nn.Parameter(torch.randn(1, c.horizon, w) * 0.02)
        self.action_head = nn.Linear(w, c.action_dim)
        # CVAE posterior encoder (training only)
        self.cvae_cls = nn.Parameter(torch.randn(1, 1, w) * 0.02)
        self.cvae_state = nn.Linear(c.state_dim, w)
        self.cvae_action = nn.Linear(c.action_dim, w)
        self.cvae_pos = nn.Parameter(torch.randn(1, 2 + c.horizon, w) * 0.02)
        self.cvae_encoder = _encoder(c, c.act_cvae_layers)
        self.cvae_out = nn.Linear(w, 2 * c.act_latent_dim)

    def posterior(self, state: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """mu, logvar [B, latent] of q(z | newest state, action chunk)."""
        b = state.shape[0]
        tokens = torch.cat(
            [self.cvae_cls.expand(b, -1, -1), self.cvae_state(state)[:, None], self.cvae_action(action)], 1
        )
        h = self.cvae_encoder(tokens + self.cvae_pos)[:, 0]
        mu, logvar = self.cvae_out(h).chunk(2, dim=-1)
        return mu, logvar

    def decode(self, batch: dict[str, Tensor], z: Tensor) -> Tensor:
        """The normalised chunk [B, horizon, action_dim] for latent z [B, latent]."""
        rgb, depth = newest_frames(batch, 1, self.background)
        state = batch["state"][:, -1].float()
        fmap = self.input_proj(self.rgbd(rgb, depth))  # [B, width, h, w]
        b, w, fh, fw = fmap.shape
        img = fmap.flatten(2).transpose(1, 2) + sine_pos_2d(fh, fw, w, fmap.device)
        extra = torch.stack([self.latent_proj(z), self.state_proj(state)], dim=1) + self.extra_pos
        memory = self.encoder(torch.cat([extra, img], dim=1))
        h = self.decoder(self.queries.expand(b, -1, -1), memory)
        return self.action_head(h)

    def compute_loss(self, batch: dict[str, Tensor], generator: torch.Generator | None = None) -> Tensor:
        action = batch["action"].float()
        mu, logvar = self.posterior(batch["state"][:, -1].float(), action)
        z = mu + (0.5 * logvar).exp() * randn(tuple(mu.shape), generator, mu.device)
        l1 = F.l1_loss(self.decode(batch, z), action)
        kl = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(-1).mean()
        return l1 + self.config.act_kl_weight * kl

    @torch.no_grad()
    def predict_action(self, obs: dict[str, Tensor], generator: torch.Generator | None = None) -> Tensor:
        if self.normalizer is None:
            raise BadConfigError("predict_action needs the normaliser the policy was trained with")
        obs = dict(obs, state=self.normalizer.normalize("state", obs["state"].float()))
        z = obs["state"].new_zeros(obs["state"].shape[0], self.config.act_latent_dim)
        x = self.decode(obs, z).clamp(-1.0, 1.0)  # the training range, like DP's clipped samples
        return self.normalizer.unnormalize("action", x)

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]
