"""pm_dp: Diffusion Policy that sees in the robot's frame, through calibrated point maps.

Cal. DP hands the calibration to the network as seven numbers; pm_dp uses it the way geometry
does. Every frame's depth is back-projected through the intrinsics and the calibration the
policy is *told* (``batch["calib"]``; :func:`anyview.geometry.depth_to_point_map`, the image layout of DP3's and
the background removal) into each pixel's 3-D point in the robot base frame. The image encoder
sees 7 channels: RGB (normalised as :class:`~anyview.nn.encoders.RgbdEncoder` does), the point
scaled by the task's workspace box into [-1, 1] (clamped to ``pm_clip``; 0 where the depth is
invalid) and the validity mask. The point map is computed at full resolution and then cropped
with RGB and the mask through one window (``policy.crop``). With ``pm_depth: plane`` the depth
image is not read: each pixel's depth is where its ray meets the table plane, from the
calibration alone (a camera without depth).

The keypoint head reads positions from that map: each of its spatial-softmax attention maps
yields the expected scaled base-frame point under it, the attention renormalised over the
feature-map cells holding a valid pixel and the point map average-pooled with its validity
down to the feature map's resolution. Where two cameras attend to the same physical point the
keypoint is the same: view-invariant by construction. ``pm_keypoints: xyz+uv`` adds the usual
image-plane keypoints of the same maps; ``pm_relative`` makes the points relative to the current
gripper tool point (the newest state's xyz).

Backbones: the cpu preset's small CNN (4x4 stride-4 patchify stem, two 3x3 convs, 32 keypoints)
with 7 input channels; the paper preset's ResNet-18-GN with its average pool beside the same
keypoint head on its last map. The rest is DP: the newest ``n_obs_images`` frames' features and
all ``n_obs`` states' features condition the ConditionalUnet1D, trained in one stage with the
DDPM objective, sampled with DDIM or DDPM.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from anyview.data.background import BackgroundRemoval
from anyview.data.dataset import Normalizer
from anyview.errors import BadConfigError
from anyview.geometry import depth_to_point_map, plane_depth, quat_to_mat_torch
from anyview.nn.encoders import (
    _RGB_MEAN,
    _RGB_STD,
    CropAugment,
    ResNet18GN,
    SmallCNN,
    StateMLP,
    check_history,
    join_features,
    newest_frames,
    shift_intrinsics,
)
from anyview.nn.point_maps import expected_points, expected_uv, pool_point_map, scale_points_
from anyview.nn.top_down_view import SHADOW_ELEVATION_DEG, cast_shadows, top_down_cells, top_down_view
from anyview.nn.workspace_view import workspace_view
from anyview.policies.base import PolicyConfig
from anyview.policies.dp.modeling import DiffusionPolicy
from anyview.policies.objectives import randn
from anyview.policies.pm_dp.configuration import PointMapSettings

N_KEYPOINTS = 32
IN_CHANNELS = 7  # RGB, scaled XYZ, validity
# The gripper's tool point (base frame, metres) [B, 3], put into the batch by the policy for the
# end-effector-centred variant: the newest state's xyz, un-normalised.
ORIGIN_KEY = "pm_origin"
# A training batch's precomputed views of its frames ([B, n_obs, ...] each; PointMapEncoder.frame_view).
VIEW_KEYS = ("view_rgb", "view_xyz", "view_valid")


class PointMapKeypoints(nn.Module):
    """Feature map [N,C,h,w] + scaled point map [N,3,H,W] + validity [N,1,H,W] -> keypoints
    [N, K*3] (``xyz``) or [N, K*3 + 2K] (``xyz+uv``)."""

    def __init__(
        self, in_channels: int, n_keypoints: int = N_KEYPOINTS, uv: bool = False, anchor: bool = False
    ) -> None:
        super().__init__()
        self.to_maps = nn.Conv2d(in_channels, n_keypoints, 1)
        self.uv = bool(uv)
        # pm_anchor: keypoint 0 is the anchor (trained onto the gripper), the others are given
        # relative to it; the anchor itself is kept for the policy's loss, not handed on.
        self.anchor = bool(anchor)
        self.anchor_points: Tensor | None = None  # [N, 3] of the last forward (scaled units)
        self.out_dim = n_keypoints * (5 if uv else 3) - (3 if anchor else 0)

    def points(self, fmap: Tensor, xyz: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
        """The xyz keypoints [N,K,3] (scaled point-map units) and the attention logits [N,K,h,w]."""
        logits = self.to_maps(fmap).float()
        cells, ok = pool_point_map(xyz.float(), valid, tuple(logits.shape[-2:]))
        return expected_points(logits, cells, ok), logits

    def forward(self, fmap: Tensor, xyz: Tensor, valid: Tensor) -> Tensor:
        kp, logits = self.points(fmap, xyz, valid)
        if self.anchor:
            self.anchor_points = kp[:, 0]
            kp = kp[:, 1:] - kp[:, :1]
        out = kp.flatten(1)
        if self.uv:
            out = torch.cat([out, expected_uv(logits)], dim=-1)
        return out


class PointMapCNN(nn.Module):
    """The cpu preset's small CNN on the 7-channel input, with the point-map keypoint head."""

    def __init__(self, out_dim: int = 128, uv: bool = False, width: int = 32, n_keypoints: int = N_KEYPOINTS,
                 anchor: bool = False) -> None:  # fmt: skip
        super().__init__()
        self.out_dim = int(out_dim)
        self.features = SmallCNN(IN_CHANNELS, out_dim, width, n_keypoints).features  # the same layers
        self.head = PointMapKeypoints(2 * width, n_keypoints, uv, anchor)
        self.proj = nn.Linear(self.head.out_dim, out_dim)

    def feature_map(self, x: Tensor) -> Tensor:
        return self.features(x.contiguous(memory_format=torch.channels_last))

    def forward(self, x: Tensor, xyz: Tensor, valid: Tensor) -> Tensor:
        return self.proj(self.head(self.feature_map(x), xyz, valid))


class PointMapResNet(nn.Module):
    """ResNet-18-GN on the 7-channel input: its average pool beside the keypoint head on its last map."""

    def __init__(
        self, out_dim: int = 512, uv: bool = False, n_keypoints: int = N_KEYPOINTS, anchor: bool = False
    ) -> None:
        super().__init__()
        self.out_dim = int(out_dim)
        r = ResNet18GN(IN_CHANNELS, out_dim)
        self.stem, self.layers = r.stem, r.layers  # its own projection is replaced below
        self.head = PointMapKeypoints(512, n_keypoints, uv, anchor)
        self.proj = nn.Linear(512 + self.head.out_dim, out_dim)

    def feature_map(self, x: Tensor) -> Tensor:
        return self.layers(self.stem(x))

    def forward(self, x: Tensor, xyz: Tensor, valid: Tensor) -> Tensor:
        fmap = self.feature_map(x)
        return self.proj(torch.cat([fmap.mean(dim=(2, 3)), self.head(fmap, xyz, valid)], dim=-1))


class PointMapEncoder(nn.Module):
    """rgb uint8 [N,3,H,W] + depth metres [N,1,H,W] + intrinsics [N,4] + calib [N,7] (+ origin
    [N,3] when relative) -> features [N, out_dim]."""

    def __init__(
        self, backbone: nn.Module, settings: PointMapSettings, crop: CropAugment | None = None, frames_per_sample: int = 1
    ) -> None:
        super().__init__()
        self.backbone = backbone
        self.crop = crop
        self.relative = settings.relative
        self.clip = float(settings.clip)
        self.depth_source, self.plane_z = settings.depth, float(settings.plane_z)
        self.view, self.view_margin = settings.view, float(settings.view_margin)
        self.view_size, self.view_fill = settings.view_size, int(settings.view_fill)
        self.view_shadow = float(settings.view_shadow)
        # Frames per sample, in the order the observation encoder flattens them: a sample's frames
        # come from one camera, so they share one virtual camera's shadows (``pm_view_shadow``).
        self.frames_per_sample = int(frames_per_sample)
        self.out_dim: int = int(backbone.out_dim)
        self.register_buffer("box_lo", torch.tensor(settings.box_lo, dtype=torch.float32), persistent=False)
        self.register_buffer("box_hi", torch.tensor(settings.box_hi, dtype=torch.float32), persistent=False)
        mean, std = torch.tensor(_RGB_MEAN).view(1, 3, 1, 1), torch.tensor(_RGB_STD).view(1, 3, 1, 1)
        self.register_buffer("rgb_scale", 1.0 / std, persistent=False)
        self.register_buffer("rgb_scale_u8", 1.0 / (255.0 * std), persistent=False)
        self.register_buffer("rgb_shift", -mean / std, persistent=False)

    def preprocess(
        self,
        rgb: Tensor,
        depth: Tensor,
        intrinsics: Tensor,
        calib: Tensor,
        origin: Tensor | None = None,
        view: tuple[Tensor, Tensor, Tensor] | None = None,
    ) -> Tensor:
        """The backbone's input [N,7,h,w] (RGB, scaled XYZ, validity), after the (optional) crop.
        ``view``: the frames' :meth:`frame_view`, drawn before (the training loop's cache), for
        ``pm_view`` workspace or top_down; the frames themselves are then not read."""
        if rgb.shape[-2:] != depth.shape[-2:]:
            raise ValueError(f"rgb is {tuple(rgb.shape[-2:])} but depth is {tuple(depth.shape[-2:])}")
        if self.relative and origin is None:
            raise ValueError("the end-effector-centred point map needs the gripper's position (origin)")
        n, _, h, w = rgb.shape
        if self.view != "camera":
            if view is None:
                view = self.frame_view(rgb, depth, intrinsics, calib)
            return self._view_input(view, origin)
        if view is not None:
            raise ValueError("a precomputed view was given to the camera input (pm_view=camera draws none)")
        if self.depth_source == "plane":  # no sensor: where each pixel's ray meets the table
            depth = plane_depth(intrinsics, calib, h, w, self.plane_z)[:, None]
        if self.crop is not None:
            # Crop first, then lift: a crop is the same camera with a shifted principal point, so
            # the crop's points are the full map's points under the window (the same bits), for a
            # third less lifting and a crop of 4 small channels instead of 7 float ones.
            corners = self.crop.windows(n, h, w)
            rgb, depth = self.crop.crop_at(rgb, corners), self.crop.crop_at(depth, corners)
            intrinsics = shift_intrinsics(intrinsics, corners)
        x = self._with_rgb(rgb)
        _, valid = depth_to_point_map(depth, intrinsics, calib, out=x[:, 3:6])
        return self._with_points(x, valid, origin)

    def frame_view(self, rgb: Tensor, depth: Tensor, intrinsics: Tensor, calib: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``pm_view`` workspace or top_down of whole frames, before the crop: rgb [N,3,s,s] (the
        input's dtype), base-frame xyz [N,3,s,s] (metres) and validity [N,1,s,s] (bool), ``s``
        = ``pm_view_size`` (unset: the frame's side). Lifted at the source resolution, then
        resampled to the workspace window or drawn top-down. A function of each frame alone (its
        pixels, intrinsics and told calibration), the same bits whatever else is in the batch,
        so the training loop may draw every frame's view once (``TrainConfig.view_cache``)."""
        if self.view == "camera":
            raise ValueError("pm_view=camera draws no view")
        if self.depth_source == "plane":  # no sensor: where each pixel's ray meets the table
            depth = plane_depth(intrinsics, calib, *rgb.shape[-2:], self.plane_z)[:, None]
        xyz, valid = depth_to_point_map(depth, intrinsics, calib)
        size = self.view_size or rgb.shape[-1]
        if self.view == "workspace":
            return workspace_view(rgb, xyz, valid, intrinsics, calib, self.box_lo, self.box_hi, self.view_margin, size)
        return top_down_view(rgb, xyz, valid, self.box_lo, self.box_hi, size, self.view_fill)

    def _view_input(self, view: tuple[Tensor, Tensor, Tensor], origin: Tensor | None) -> Tensor:
        """:meth:`preprocess` of a :meth:`frame_view`: the usual crop, then the backbone's input."""
        rgb, xyz, valid = view
        size = self.view_size
        if size is not None and (rgb.shape[-2:] != (size, size) or xyz.shape[-2:] != (size, size)):
            raise ValueError(f"the view is {tuple(rgb.shape[-2:])}, not pm_view_size {size}")
        if self.training and self.view_shadow > 0 and self.view == "top_down":
            rgb, xyz, valid = self._shadowed(rgb, xyz, valid)
        if self.crop is not None:
            corners = self.crop.windows(*rgb.shape[:1], *rgb.shape[-2:])
            rgb, xyz, valid = (self.crop.crop_at(t, corners) for t in (rgb, xyz, valid))
        x = self._with_rgb(rgb)
        x[:, 3:6].copy_(xyz)
        return self._with_points(x, valid, origin)

    def _shadowed(self, rgb: Tensor, xyz: Tensor, valid: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Training's ``pm_view_shadow``: each sample, with that probability, has its top-down
        views seen by a second, virtual camera too (:func:`~anyview.nn.top_down_view.cast_shadows`),
        from any azimuth and an elevation in ``SHADOW_ELEVATION_DEG``, drawn from torch's global RNG
        as the crop is; what that camera would not see is emptied. The other samples pass as
        they are."""
        k = self.frames_per_sample
        if len(rgb) % k:
            raise ValueError(f"{len(rgb)} frames are not whole samples of {k}")
        b = len(rgb) // k
        chosen = torch.rand(b) < self.view_shadow
        lo, hi = (math.radians(d) for d in SHADOW_ELEVATION_DEG)
        azimuth = (torch.rand(b) * 2 - 1) * math.pi
        elevation = lo + torch.rand(b) * (hi - lo)
        if not chosen.any():
            return rgb, xyz, valid
        frames = (torch.nonzero(chosen)[:, 0, None] * k + torch.arange(k)).flatten().to(rgb.device)
        cell = top_down_cells(self.box_lo, self.box_hi, rgb.shape[-1])[1]
        shadowed = cast_shadows(rgb[frames], xyz[frames], valid[frames], cell,
                                azimuth[chosen].repeat_interleave(k), elevation[chosen].repeat_interleave(k),
                                self.view_fill)  # fmt: skip
        out = [t.clone() for t in (rgb, xyz, valid)]
        for o, t in zip(out, shadowed):
            o[frames] = t.to(o.dtype)
        return out[0], out[1], out[2]

    def _with_rgb(self, rgb: Tensor) -> Tensor:
        """A new backbone input [N,7,h,w] with its normalised RGB written; the caller writes the
        base-frame points (metres) into channels 3-5."""
        x = torch.empty((rgb.shape[0], IN_CHANNELS, *rgb.shape[-2:]), dtype=torch.float32, device=rgb.device)
        scale = self.rgb_scale_u8 if rgb.dtype == torch.uint8 else self.rgb_scale
        x[:, :3].copy_(rgb).mul_(scale).add_(self.rgb_shift)
        return x

    def _with_points(self, x: Tensor, valid: Tensor, origin: Tensor | None) -> Tensor:
        """``x`` with its points scaled by the workspace box (in place) and its validity channel."""
        scale_points_(x[:, 3:6], valid, self.box_lo, self.box_hi, self.clip, origin if self.relative else None)
        x[:, 6:] = valid
        return x

    def forward(
        self,
        rgb: Tensor,
        depth: Tensor,
        intrinsics: Tensor,
        calib: Tensor,
        origin: Tensor | None = None,
        view: tuple[Tensor, Tensor, Tensor] | None = None,
    ) -> Tensor:
        x = self.preprocess(rgb, depth, intrinsics, calib, origin, view)
        return self.backbone(x, x[:, 3:6], x[:, 6:] > 0.5)

    def keypoints(
        self, rgb: Tensor, depth: Tensor, intrinsics: Tensor, calib: Tensor, origin: Tensor | None = None
    ) -> Tensor:
        """The xyz keypoints [N,K,3] of the frames, in scaled point-map units (what the features see)."""
        x = self.preprocess(rgb, depth, intrinsics, calib, origin)
        return self.backbone.head.points(self.backbone.feature_map(x), x[:, 3:6], x[:, 6:] > 0.5)[0]

    def extra_repr(self) -> str:
        plane = f", plane_z={self.plane_z}" if self.depth_source == "plane" else ""
        size = f", view_size={self.view_size}" if self.view_size else ""
        return f"relative={self.relative}, clip={self.clip}, depth={self.depth_source}{plane}, view={self.view}{size}"


class PointMapObsEncoder(nn.Module):
    """Batch dict -> [B, n_images*frame + T*state], in :class:`~anyview.nn.encoders.ObsEncoder`'s
    layout. The newest ``n_images`` frames (background removed when configured) become point maps
    with their sample's intrinsics and told calibration."""

    def __init__(
        self,
        frame_encoder: PointMapEncoder,
        state_mlp: StateMLP,
        n_obs: int,
        n_images: int,
        background: nn.Module | None = None,
    ) -> None:
        super().__init__()
        self.frame_encoder = frame_encoder
        self.state_mlp = state_mlp
        self.background = background
        self.n_obs, self.n_images = int(n_obs), int(n_images)
        self.out_dim = self.n_images * frame_encoder.out_dim + self.n_obs * int(state_mlp.out_dim)

    @property
    def image_feature_dim(self) -> int:
        return int(self.frame_encoder.out_dim)

    def forward(self, batch: dict[str, Tensor]) -> Tensor:
        return self.encode(batch)[0]

    def encode(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """The condition vector and the newest frame's features [B, frame] (for the auxiliary head)."""
        b, t = check_history(batch, self.n_obs)
        k = self.n_images
        frames_rgb, frames_depth = newest_frames(batch, k, self.background)
        intr = batch["intrinsics"].repeat_interleave(k, dim=0)
        calib = batch["calib"].repeat_interleave(k, dim=0)
        origin = batch.get(ORIGIN_KEY)
        if origin is not None:
            origin = origin.float().repeat_interleave(k, dim=0)
        view = None
        if VIEW_KEYS[0] in batch:  # the frames' views, drawn once per store by the training loop
            view = tuple(batch[key][:, -k:].flatten(0, 1) for key in VIEW_KEYS)
        img = self.frame_encoder(frames_rgb, frames_depth, intr, calib, origin, view)
        cond = join_features(img, self.state_mlp(batch["state"].float()), b, t, k)
        return cond, img.view(b, k, -1)[:, -1]


def make_point_map_encoder(config: PolicyConfig, settings: PointMapSettings) -> PointMapObsEncoder:
    if config.crop is not None and config.crop > config.image_size:
        raise BadConfigError(f"crop {config.crop} is larger than image_size {config.image_size}")
    n_images = config.n_obs if config.n_obs_images is None else config.n_obs_images
    if not 1 <= n_images <= config.n_obs:
        raise BadConfigError(f"n_obs_images must be in 1..n_obs={config.n_obs}, got {config.n_obs_images}")
    anchor = settings.anchor != "none"
    if config.encoder == "small_cnn":
        backbone: nn.Module = PointMapCNN(config.encoder_dim, settings.uv, anchor=anchor)
    else:
        backbone = PointMapResNet(config.encoder_dim, settings.uv, anchor=anchor)
    crop = CropAugment(config.crop) if config.crop else None
    frame = PointMapEncoder(backbone, settings, crop, frames_per_sample=n_images)
    state_mlp = StateMLP(config.state_dim, config.state_embed_dim, config.state_embed_dim)
    return PointMapObsEncoder(frame, state_mlp, config.n_obs, n_images, BackgroundRemoval.from_config(config))


# ---------------------------------------------------------------- the policy


class PointMapDiffusionPolicy(DiffusionPolicy):
    """DP with the point-map observation encoder; the UNet, objective and sampling are DP's."""

    def __init__(self, config: PolicyConfig, normalizer: Normalizer | None = None) -> None:
        self.settings = PointMapSettings.from_config(config)
        super().__init__(config, normalizer)

    # Its features are base-frame points already: the auxiliary head asks one keypoint to sit on
    # the object, which is where the actions go, whatever the camera.
    AUX_AUTO_FRAME = "base"

    def _make_obs_encoder(self, config: PolicyConfig) -> nn.Module:
        return make_point_map_encoder(config, self.settings)

    def view_cache(self, ds, chunk: int = 256) -> dict[str, np.ndarray] | None:
        """Every frame of the dataset ``ds`` (a :class:`~anyview.data.dataset.FreeViewDataset`)
        drawn once through ``pm_view``: ``VIEW_KEYS`` -> [N_frames, ...] arrays for
        ``FreeViewDataset.attach_frames``, so that a training step reads its frames' views
        instead of lifting and splatting every frame again (at a 128 px source most of the
        encoder's time). The same bits as drawing them in the step: a frame's view is a function
        of the frame alone, and the dataset hands the step these very pixels, intrinsics and
        calibration. None where the view depends on more than the frame: the camera input (it
        crops before lifting), background removal (its own crop and masks), and calibration
        noise in training (``policy.calib_noise``, the store's ``calib_error``)."""
        enc = self.obs_encoder.frame_encoder
        if (
            enc.view == "camera"
            or self.obs_encoder.background is not None
            or self.config.calib_noise > 0
            or getattr(ds, "calib_error", None) is not None
        ):
            return None
        dev = enc.box_lo.device
        ep = ds.frame_episode
        out: dict[str, np.ndarray] = {}
        with torch.no_grad():
            for s in range(0, len(ds.rgb), chunk):
                rows = slice(s, s + chunk)
                rgb, depth = ds.frames(rows)  # as the dataset hands them to the step
                intr, calib = torch.from_numpy(ds.intrinsics[ep[rows]]), torch.from_numpy(ds.calib[ep[rows]])
                view = enc.frame_view(*(t.to(dev) for t in (rgb, depth, intr, calib)))
                for key, v in zip(VIEW_KEYS, view):
                    a = v.cpu().numpy()
                    out.setdefault(key, np.empty((len(ds.rgb), *a.shape[1:]), a.dtype))[rows] = a
        return out

    def _inputs(self, batch: dict[str, Tensor], training: bool, generator: torch.Generator | None) -> dict[str, Tensor]:
        # Training batches carry normalised states and get the calibration noise; observations do not.
        out = self._with_inputs(batch, training, generator if training else False)
        if training and self.settings.anchor != "none" and self.demo_head is not None and self.demo_key == "demo_base":
            # The features see the scene relative to the gripper, so the head learns where the
            # demonstration goes relative to it too (the gripper's true position, from the state).
            target = batch[self.demo_key].float()  # [B, 3 * components]
            g = self._true_state(batch)[:, -1, :3]
            out[self.demo_key] = (target.view(len(target), -1, 3) - g[:, None]).flatten(1)
        return out

    def _true_state(self, batch: dict[str, Tensor]) -> Tensor:
        """A training batch's states [B, T, 9], un-normalised (metres, quaternion, fingers)."""
        if self.normalizer is None:
            raise BadConfigError("pm_anchor needs the normaliser the policy is trained with")
        return self.normalizer.unnormalize("state", batch["state"].float())

    def compute_loss(self, batch: dict[str, Tensor], generator: torch.Generator | None = None) -> Tensor:
        loss = super().compute_loss(batch, generator)
        if self.settings.anchor == "none":
            return loss
        return loss + self.settings.anchor_weight * F.mse_loss(self.obs_encoder.frame_encoder.backbone.head.anchor_points,
                                                               self.anchor_target(batch))  # fmt: skip

    def anchor_target(self, batch: dict[str, Tensor]) -> Tensor:
        """Where the anchor keypoint should sit [B*k, 3] (scaled point-map units): each encoded
        frame's true tool point, mapped through the camera as it truly is and lifted back
        through the told calibration, i.e. where the frame's lifted points show the gripper."""
        k = self.obs_encoder.n_images
        g = self._true_state(batch)[:, -k:, :3].flatten(0, 1)  # [B*k, 3], the encoder's frame order
        told = batch["calib"].float().repeat_interleave(k, dim=0)
        true = batch.get("calib_true", batch["calib"]).float().repeat_interleave(k, dim=0)
        r_true, r_told = quat_to_mat_torch(true[:, 3:7]), quat_to_mat_torch(told[:, 3:7])
        cam = torch.einsum("nij,nj->ni", r_true, g) + true[:, :3]
        seen = torch.einsum("nji,nj->ni", r_told, cam - told[:, :3])
        enc = self.obs_encoder.frame_encoder  # scaled as the encoder scales its points
        ok = torch.ones((len(seen), 1, 1, 1), dtype=torch.bool, device=seen.device)
        return scale_points_(seen.view(-1, 3, 1, 1), ok, enc.box_lo, enc.box_hi, enc.clip).view(-1, 3)

    def _with_inputs(
        self, batch: dict[str, Tensor], state_normalised: bool, noise: torch.Generator | None | bool
    ) -> dict[str, Tensor]:
        """``batch`` with the gripper's position (relative variant) and, in training with
        ``calib_noise``, a perturbed told calibration (``noise``: False = none, else the generator)."""
        out = dict(batch)
        if self.settings.relative:
            state = batch["state"][:, -1].float()
            if state_normalised:
                if self.normalizer is None:
                    raise BadConfigError("pm_relative needs the normaliser the policy was trained with")
                state = self.normalizer.unnormalize("state", state)
            out[ORIGIN_KEY] = state[:, :3]
        if noise is not False and self.config.calib_noise > 0:
            calib = batch["calib"].float()
            out["calib"] = calib + self.config.calib_noise * randn(tuple(calib.shape), noise, calib.device)
        return out
