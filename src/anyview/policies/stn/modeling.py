"""STN + DP and STN + BC-T: ManiWhere's spatial transformer as a free-view baseline (paper A.5).

The image backbone of DP / BC-T is split at its spatial feature map (the small CNN's map before
the spatial-softmax keypoints, ResNet-18's before the average pool). A spatial transformer
(Jaderberg et al. 2015) sits there: a small localisation network reads the free-view map and
predicts a 2-D affine transform, initialised to the identity, with which the map is resampled
(``F.affine_grid`` / ``F.grid_sample``) before the backbone's head turns it into features.

Training adds an alignment term to the policy's own loss (DP's diffusion loss, BC-T's NLL): the
MSE between the STN-aligned free-view feature maps and the feature maps of the same frames seen
from the store's fixed canonical camera (``anyview generate --canonical-view``), computed by the
same CNN without gradient (the canonical branch is a target, not a second input). The policy
therefore learns to warp any view's features towards the canonical view's. At test only the
free view is used: the STN is part of the backbone, ``predict_action`` is the base policy's.
"""

from __future__ import annotations

from dataclasses import replace

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from anyview.data.dataset import Normalizer
from anyview.errors import BadConfigError
from anyview.nn.encoders import ResNet18GN, RgbdEncoder, SmallCNN
from anyview.policies.base import PolicyConfig
from anyview.policies.bct.modeling import BCTransformerPolicy
from anyview.policies.dp.modeling import DiffusionPolicy
from anyview.policies.stn.configuration import STNSettings

IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)  # the 2x3 affine matrix of "no change", row-major


class SpatialTransformer(nn.Module):
    """Feature map [N,C,h,w] -> the same map resampled by a predicted affine transform."""

    def __init__(self, channels: int, hidden: int = 32) -> None:
        super().__init__()
        self.loc = nn.Sequential(
            nn.Conv2d(channels, hidden, 3, padding=1), nn.ReLU(inplace=True),
            nn.AdaptiveAvgPool2d(1), nn.Flatten(),
            nn.Linear(hidden, hidden), nn.ReLU(inplace=True),
        )  # fmt: skip
        self.to_theta = nn.Linear(hidden, 6)
        # Zero weights and an identity bias: at init every map passes unchanged, and the
        # transform departs from the identity only as far as the losses ask.
        nn.init.zeros_(self.to_theta.weight)
        with torch.no_grad():
            self.to_theta.bias.copy_(torch.tensor(IDENTITY))

    def theta(self, fmap: Tensor) -> Tensor:
        """The affine transforms [N,2,3] (normalised coordinates, output -> input)."""
        return self.to_theta(self.loc(fmap)).view(-1, 2, 3)

    def forward(self, fmap: Tensor) -> Tensor:
        theta = self.theta(fmap).to(fmap.dtype)
        grid = F.affine_grid(theta, list(fmap.shape), align_corners=False)
        return F.grid_sample(fmap, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


class STNBackbone(nn.Module):
    """A backbone with a spatial transformer on its feature map; same input, same ``out_dim``.

    While ``keep_aligned`` is set, ``forward`` keeps the aligned maps of its last call for the
    alignment loss (so the free-view frames go through the CNN only once per batch).
    """

    def __init__(self, inner: nn.Module, hidden: int = 32) -> None:
        super().__init__()
        if isinstance(inner, SmallCNN):
            channels = inner.pool.to_maps.in_channels
        elif isinstance(inner, ResNet18GN):
            channels = inner.proj.in_features
        else:
            raise BadConfigError(
                f"the STN policies support the small_cnn and resnet18_gn encoders, not {type(inner).__name__}"
            )
        self.inner = inner
        self.stn = SpatialTransformer(channels, hidden)
        self.out_dim: int = int(inner.out_dim)
        self.keep_aligned = False
        self._aligned: Tensor | None = None

    def feature_map(self, x: Tensor) -> Tensor:
        """The backbone's spatial feature map [N,C,h,w] of preprocessed images [N,4,H,W]."""
        m = self.inner
        if isinstance(m, SmallCNN):
            if m.channels_last:
                x = x.contiguous(memory_format=torch.channels_last)
            return m.features(x)
        return m.layers(m.stem(x))

    def head(self, fmap: Tensor) -> Tensor:
        """Feature map -> the backbone's feature vector [N, out_dim]."""
        m = self.inner
        if isinstance(m, SmallCNN):
            return m.proj(m.pool(fmap))
        return m.proj(fmap.mean(dim=(2, 3)))

    def forward(self, x: Tensor) -> Tensor:
        aligned = self.stn(self.feature_map(x))
        if self.keep_aligned:
            self._aligned = aligned
        return self.head(aligned)

    def pop_aligned(self) -> Tensor:
        a, self._aligned = self._aligned, None
        if a is None:
            raise RuntimeError("no aligned feature map kept: the backbone did not run with keep_aligned set")
        return a


def _install(encoder: RgbdEncoder, settings: STNSettings) -> STNBackbone:
    encoder.backbone = STNBackbone(encoder.backbone, settings.hidden)
    return encoder.backbone


class _STNAlignment:
    """The alignment term on top of a base policy's ``compute_loss`` (mixed in before it)."""

    stn_settings: STNSettings
    last_losses: dict[str, float]

    def _stn_parts(self) -> tuple[RgbdEncoder, STNBackbone, int]:
        raise NotImplementedError

    def canonical_feature_map(self, batch: dict[str, Tensor]) -> Tensor:
        """Feature maps [B*n_images, C, h, w] of the canonical frames, in the order the base
        policy feeds its free-view frames to the CNN (newest n_images of each sample), no grad."""
        encoder, backbone, k = self._stn_parts()
        rgb, depth = batch["canonical_rgb"][:, -k:].flatten(0, 1), batch["canonical_depth"][:, -k:].flatten(0, 1)
        crop = encoder.crop
        was_training = crop.training if crop is not None else False
        try:
            if crop is not None:
                crop.eval()  # the target is the centred canonical view, not a random window of it
            with torch.no_grad():
                return backbone.feature_map(encoder.preprocess(rgb, depth))
        finally:
            if crop is not None:
                crop.train(was_training)

    def compute_loss(self, batch: dict[str, Tensor], generator: torch.Generator | None = None) -> Tensor:
        if "canonical_rgb" not in batch or "canonical_depth" not in batch:
            raise BadConfigError(
                f"{self.config.policy} trains on canonical-view frames and the batch has none: "
                "generate the store with `anyview generate ... --canonical-view`"
            )
        _, backbone, _ = self._stn_parts()
        backbone.keep_aligned = True
        try:
            policy_loss = super().compute_loss(batch, generator)
        finally:
            backbone.keep_aligned = False
        aligned = backbone.pop_aligned()
        target = self.canonical_feature_map(batch)
        if aligned.shape != target.shape:
            raise ValueError(
                f"aligned free-view maps {tuple(aligned.shape)} and canonical maps {tuple(target.shape)} differ"
            )
        align = F.mse_loss(aligned, target)
        self.last_losses = {"policy": float(policy_loss.detach()), "align": float(align.detach())}
        return policy_loss + self.stn_settings.align_weight * align


class STNDiffusionPolicy(_STNAlignment, DiffusionPolicy):
    """DP with a spatial transformer on its image features (``stn_dp``)."""

    def __init__(self, config: PolicyConfig, normalizer: Normalizer | None = None) -> None:
        settings = STNSettings.from_config(config)
        # DP's objective is picked by policy name: build it as plain DP, then keep our name.
        super().__init__(replace(config, policy="dp"), normalizer)
        self.config = config
        self.stn_settings = settings
        self.last_losses = {}
        _install(self.obs_encoder.rgbd_encoder, settings)

    def _stn_parts(self) -> tuple[RgbdEncoder, STNBackbone, int]:
        enc = self.obs_encoder.rgbd_encoder
        return enc, enc.backbone, self.obs_encoder.n_images


class STNBCTPolicy(_STNAlignment, BCTransformerPolicy):
    """BC-T with a spatial transformer on its image features (``stn_bct``)."""

    def __init__(self, config: PolicyConfig, normalizer: Normalizer | None = None) -> None:
        settings = STNSettings.from_config(config)
        super().__init__(config, normalizer)
        self.stn_settings = settings
        self.last_losses = {}
        _install(self.rgbd_encoder, settings)

    def _stn_parts(self) -> tuple[RgbdEncoder, STNBackbone, int]:
        return self.rgbd_encoder, self.rgbd_encoder.backbone, self.n_images
