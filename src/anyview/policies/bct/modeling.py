"""BC-T: robomimic's BC-Transformer over the observation history, with a Gaussian-mixture head.

Each of the ``n_obs`` frames becomes one token: the RGB-D features of DP's encoder (the newest
``n_obs_images`` frames only; older frames get zeros there, their state still counts) and the
state MLP's, projected to the transformer width, plus a learned position embedding. A causal
transformer (robomimic's GPT-style backbone) runs over the tokens and the newest token's output
parameterises a mixture of ``bct_gmm_modes`` diagonal Gaussians over the whole flattened action
chunk (horizon x 9): robomimic predicts one action per token, the chunk keeps the evaluator's
chunk execution the same for every policy. Training minimises the negative log-likelihood
(per action dimension, so the loss scale does not grow with the horizon; it goes negative as the
mixture sharpens). At test the action is the mean of the most likely mode (the largest mixture
weight): deterministic, and robomimic's own ``low_noise_eval`` (std -> 1e-4) is the same up to
the mode choice, which it samples by weight. The ``generator`` of ``predict_action`` is
therefore unused. (The sharpest peak, weight x density, is no better a choice: an overfit
mixture keeps sharp components at other samples' actions.)
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from anyview.data.dataset import Normalizer
from anyview.errors import BadConfigError
from anyview.nn.encoders import newest_frames
from anyview.policies.base import Policy, PolicyConfig
from anyview.policies.dp.modeling import make_obs_encoder


class GMMHead(nn.Module):
    """Token -> mixture logits [B,K], means [B,K,D], stds [B,K,D] (softplus + floor, as robomimic)."""

    def __init__(self, width: int, out_dim: int, modes: int, min_std: float) -> None:
        super().__init__()
        self.modes, self.out_dim, self.min_std = int(modes), int(out_dim), float(min_std)
        self.proj = nn.Linear(width, self.modes * (1 + 2 * self.out_dim))

    def forward(self, h: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        b, k, d = h.shape[0], self.modes, self.out_dim
        out = self.proj(h)
        logits = out[:, :k]
        mean, raw_std = out[:, k:].view(b, k, 2, d).unbind(2)
        return logits, mean, F.softplus(raw_std) + self.min_std

    @staticmethod
    def log_prob(logits: Tensor, mean: Tensor, std: Tensor, x: Tensor) -> Tensor:
        """log p(x) [B] of targets x [B,D] under the mixture."""
        comp = torch.distributions.Normal(mean, std).log_prob(x[:, None]).sum(-1)  # [B,K]
        return torch.logsumexp(F.log_softmax(logits, dim=-1) + comp, dim=-1)


class BCTransformerPolicy(Policy):
    def __init__(self, config: PolicyConfig, normalizer: Normalizer | None = None) -> None:
        super().__init__()
        self.config = config
        self.normalizer = normalizer
        w, heads = config.bct_width, config.bct_heads
        if w % heads:
            raise BadConfigError(f"bct_width {w} is not divisible by bct_heads {heads}")
        if config.bct_gmm_modes < 1:
            raise BadConfigError(f"bct_gmm_modes must be >= 1, got {config.bct_gmm_modes}")
        obs = make_obs_encoder(config)  # validates encoder, crop and n_obs_images the same way as DP
        self.rgbd_encoder, self.state_mlp, self.n_images = obs.rgbd_encoder, obs.state_mlp, obs.n_images
        self.background = obs.background
        self.img_dim = self.rgbd_encoder.out_dim
        self.token = nn.Linear(self.img_dim + self.state_mlp.out_dim, w)
        self.pos = nn.Parameter(torch.randn(1, config.n_obs, w) * 0.02)
        layer = nn.TransformerEncoderLayer(
            w, heads, 4 * w, config.bct_dropout, activation="gelu", batch_first=True, norm_first=True
        )
        self.transformer = nn.TransformerEncoder(layer, config.bct_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(w)
        self.head = GMMHead(w, config.horizon * config.action_dim, config.bct_gmm_modes, config.bct_min_std)
        mask = torch.triu(torch.full((config.n_obs, config.n_obs), float("-inf")), diagonal=1)
        self.register_buffer("causal_mask", mask, persistent=False)

    def _features(self, batch: dict[str, Tensor]) -> Tensor:
        """The newest token's transformer output [B, width]."""
        rgb, state = batch["rgb"], batch["state"].float()
        b, t = state.shape[:2]
        if t != self.config.n_obs or rgb.shape[:2] != (b, t):
            raise ValueError(
                f"expected {self.config.n_obs} observation frames, got rgb {tuple(rgb.shape)}, state {tuple(state.shape)}"
            )
        k = self.n_images
        img = self.rgbd_encoder(*newest_frames(batch, k, self.background)).view(b, k, -1)
        if k < t:
            img = torch.cat([img.new_zeros(b, t - k, self.img_dim), img], dim=1)
        tokens = self.token(torch.cat([img, self.state_mlp(state)], dim=-1)) + self.pos
        h = self.transformer(tokens, mask=self.causal_mask)
        return self.norm(h[:, -1])

    def compute_loss(self, batch: dict[str, Tensor], generator: torch.Generator | None = None) -> Tensor:
        logits, mean, std = self.head(self._features(batch))
        target = batch["action"].float().flatten(1)
        return -GMMHead.log_prob(logits, mean, std, target).mean() / target.shape[1]

    @torch.no_grad()
    def predict_action(self, obs: dict[str, Tensor], generator: torch.Generator | None = None) -> Tensor:
        if self.normalizer is None:
            raise BadConfigError("predict_action needs the normaliser the policy was trained with")
        obs = dict(obs, state=self.normalizer.normalize("state", obs["state"].float()))
        logits, mean, _ = self.head(self._features(obs))
        best = mean[torch.arange(mean.shape[0], device=mean.device), logits.argmax(-1)]
        # Clamped to the training range like DP's clipped samples: a mode mean may overshoot it.
        x = best.view(-1, self.config.horizon, self.config.action_dim).clamp(-1.0, 1.0)
        return self.normalizer.unnormalize("action", x)

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]
