"""Observation encoders: RGB-D images and robot state -> the policy's global condition vector.

The policies condition on the features of every observation frame concatenated (diffusion_policy's
``obs_as_global_cond``).  Images pass through :class:`RgbdEncoder`, which owns the pixel
normalisation so that every caller feeds raw dataset tensors (rgb uint8, depth in metres).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

# ImageNet statistics: the usual choice for ResNets even when trained from scratch; harmless for
# the small CNN because GroupNorm follows its first conv.
_RGB_MEAN = (0.485, 0.456, 0.406)
_RGB_STD = (0.229, 0.224, 0.225)


def _gn(channels: int) -> nn.GroupNorm:
    # diffusion_policy's BatchNorm -> GroupNorm swap: 16 channels per group. BatchNorm misbehaves
    # with EMA weights and the small, correlated batches of a frame history.
    return nn.GroupNorm(max(1, channels // 16), channels)


class CropAugment(nn.Module):
    """Random crop while training, centre crop in eval; rgb and depth of an image share the window.

    Every image of the batch gets its own window, drawn from torch's global RNG so that runs
    seeded with ``torch.manual_seed`` repeat exactly.
    """

    def __init__(self, crop_size: int | tuple[int, int]):
        super().__init__()
        self.crop_h, self.crop_w = (crop_size, crop_size) if isinstance(crop_size, int) else tuple(crop_size)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n, _, h, w = rgb.shape
        if depth.shape[-2:] != (h, w):
            raise ValueError(f"rgb is {h}x{w} but depth is {tuple(depth.shape[-2:])}")
        corners = self.windows(n, h, w)
        return self.crop_at(rgb, corners), self.crop_at(depth, corners)

    def windows(self, n: int, h: int, w: int) -> tuple[torch.Tensor, torch.Tensor] | tuple[int, int]:
        """The crop windows' corners for ``n`` images of ``h`` x ``w``: per-image (top [N],
        left [N]) drawn from torch's global RNG in training, the centre (top, left) as two ints
        in eval. Tensors that must share the windows (rgb and depth, or pm_dp's inputs) are each
        cropped with :meth:`crop_at` at the same corners."""
        ch, cw = self.crop_h, self.crop_w
        if ch > h or cw > w:
            raise ValueError(f"crop {ch}x{cw} is larger than the image {h}x{w}")
        if not self.training:
            return (h - ch) // 2, (w - cw) // 2
        return torch.randint(0, h - ch + 1, (n,)), torch.randint(0, w - cw + 1, (n,))

    def crop_at(self, x: torch.Tensor, corners) -> torch.Tensor:
        """``x`` [N,C,H,W] cropped at :meth:`windows`' corners."""
        top, left = corners
        if isinstance(top, int):
            return x[..., top : top + self.crop_h, left : left + self.crop_w]
        return self._gather(x, top, left)

    def _gather(self, x: torch.Tensor, top: torch.Tensor, left: torch.Tensor) -> torch.Tensor:
        return crop_windows(x, top, left, self.crop_h, self.crop_w)

    def extra_repr(self) -> str:
        return f"crop_size=({self.crop_h}, {self.crop_w})"


def shift_intrinsics(intrinsics: torch.Tensor, corners) -> torch.Tensor:
    """Intrinsics [N,4] (fx, fy, cx, cy) of the crops at ``corners`` (:meth:`CropAugment.windows`):
    a crop of a pinhole image is the same camera with its principal point moved by the corner."""
    top, left = corners
    dev = intrinsics.device
    top = torch.as_tensor(top, dtype=torch.float32, device=dev)
    left = torch.as_tensor(left, dtype=torch.float32, device=dev)
    out = intrinsics.float().clone()
    out[:, 2] -= left
    out[:, 3] -= top
    return out


def crop_windows(x: torch.Tensor, top: torch.Tensor, left: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """``x`` [N,C,H,W] cropped to one ``height`` x ``width`` window per image, its corner at
    (``top[i]``, ``left[i]``) [N]."""
    if x.device.type == "cpu" and x.shape[0] > 0:
        # On CPU, stacking N basic slices is ~4x faster than one advanced-indexing gather (the
        # same values: both only copy). On a GPU the gather stays: one kernel, no host sync.
        corners = zip(top.tolist(), left.tolist())
        return torch.stack([x[i, :, t : t + height, c : c + width] for i, (t, c) in enumerate(corners)])
    return gather_windows(x, top, left, height, width)


def gather_windows(x: torch.Tensor, top: torch.Tensor, left: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """:func:`crop_windows` as one advanced-indexing gather (any device)."""
    dev = x.device
    rows = (top.to(dev)[:, None] + torch.arange(height, device=dev))[:, :, None]  # [N,h,1]
    cols = (left.to(dev)[:, None] + torch.arange(width, device=dev))[:, None, :]  # [N,1,w]
    batch = torch.arange(x.shape[0], device=dev)[:, None, None]
    # Advanced indices split by the channel slice put the indexed dims first: [N,h,w,C].
    return x[batch, :, rows, cols].permute(0, 3, 1, 2).contiguous()


class RgbdEncoder(nn.Module):
    """rgb uint8 [B,3,H,W] + depth metres [B,1,H,W] -> features [B, out_dim].

    Depth becomes a 4th channel clipped to ``[0, max_depth]`` and divided by it, so that invalid
    pixels (0, or non-finite) stay exactly 0 and valid ones fall in (0, 1].
    """

    def __init__(self, backbone: nn.Module, crop: CropAugment | None = None, max_depth: float = 3.0):
        super().__init__()
        self.backbone = backbone
        self.crop = crop
        self.max_depth = float(max_depth)
        self.out_dim: int = int(backbone.out_dim)
        mean, std = torch.tensor(_RGB_MEAN).view(1, 3, 1, 1), torch.tensor(_RGB_STD).view(1, 3, 1, 1)
        # (x - mean) / std folded into one multiply-add; uint8 input also folds in the / 255.
        self.register_buffer("rgb_scale", 1.0 / std, persistent=False)
        self.register_buffer("rgb_scale_u8", 1.0 / (255.0 * std), persistent=False)
        self.register_buffer("rgb_shift", -mean / std, persistent=False)

    def preprocess(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """The backbone's 4-channel float input, after the (optional) crop."""
        if self.crop is not None:
            rgb, depth = self.crop(rgb, depth)
        # One output buffer filled in place: this runs on every frame of every batch, and on
        # 2 CPU cores the temporaries of the naive expression cost a third of the small CNN's time.
        n, _, h, w = rgb.shape
        x = torch.empty((n, 4, h, w), dtype=torch.float32, device=rgb.device, memory_format=torch.channels_last)
        scale = self.rgb_scale_u8 if rgb.dtype == torch.uint8 else self.rgb_scale
        x[:, :3].copy_(rgb).mul_(scale).add_(self.rgb_shift)
        x[:, 3:].copy_(depth).nan_to_num_(nan=0.0, posinf=0.0, neginf=0.0).clamp_(0.0, self.max_depth)
        x[:, 3:].mul_(1.0 / self.max_depth)
        return x

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        return self.backbone(self.preprocess(rgb, depth))


# --- ResNet-18 with GroupNorm ---------------------------------------------------------------


class _BasicBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.norm1 = _gn(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.norm2 = _gn(c_out)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.shortcut = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), _gn(c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.norm1(self.conv1(x)), inplace=True)
        y = self.norm2(self.conv2(y))
        return F.relu(y + self.shortcut(x), inplace=True)


class ResNet18GN(nn.Module):
    """torchvision's resnet18 layout (same parameter shapes) with GroupNorm, avg-pool, projection."""

    def __init__(self, in_channels: int = 4, out_dim: int = 512):
        super().__init__()
        self.out_dim = out_dim
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, 64, 7, 2, 3, bias=False), _gn(64), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2, 1)
        )
        layers, c_in = [], 64
        for c_out, stride in ((64, 1), (128, 2), (256, 2), (512, 2)):
            layers.append(nn.Sequential(_BasicBlock(c_in, c_out, stride), _BasicBlock(c_out, c_out, 1)))
            c_in = c_out
        self.layers = nn.Sequential(*layers)
        self.proj = nn.Linear(512, out_dim)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        # Zero the last norm of each residual branch so every block starts as the identity,
        # which keeps early training stable without BatchNorm's statistics.
        for m in self.modules():
            if isinstance(m, _BasicBlock):
                nn.init.zeros_(m.norm2.weight)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.layers(self.stem(x))
        return self.proj(x.mean(dim=(2, 3)))


def resnet18_gn(in_channels: int = 4, out_dim: int = 512) -> ResNet18GN:
    """The paper preset's image backbone (256x256 input)."""
    return ResNet18GN(in_channels, out_dim)


# --- small CNN for the cpu preset ---------------------------------------------------------------


class SpatialSoftmax(nn.Module):
    """Feature map -> expected (x, y) image coordinates in [-1, 1] of ``n_keypoints`` heat maps."""

    def __init__(self, in_channels: int, n_keypoints: int):
        super().__init__()
        self.to_maps = nn.Conv2d(in_channels, n_keypoints, 1)
        self.out_dim = 2 * n_keypoints

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        maps = self.to_maps(x)
        n, k, h, w = maps.shape
        attn = maps.flatten(2).softmax(dim=-1).view(n, k, h, w)
        ys = torch.linspace(-1.0, 1.0, h, device=x.device, dtype=attn.dtype)
        xs = torch.linspace(-1.0, 1.0, w, device=x.device, dtype=attn.dtype)
        ex = (attn.sum(dim=2) * xs).sum(dim=-1)
        ey = (attn.sum(dim=3) * ys).sum(dim=-1)
        return torch.cat([ex, ey], dim=-1)


class SmallCNN(nn.Module):
    """A 4x4 patchify stem (64 px -> 16x16), two 3x3 convs to an 8x8 map, spatial-softmax keypoints.

    Sized for the cpu preset's 2 cores: the patchify stem avoids full-resolution activations,
    which dominate CPU time (GroupNorm and activations are memory-bound), and channels-last
    layout roughly halves oneDNN's convolution time. Keypoints rather than average pooling
    because manipulation needs *where* things are, which a global average throws away.
    """

    def __init__(
        self,
        in_channels: int = 4,
        out_dim: int = 128,
        width: int = 32,
        n_keypoints: int = 32,
        channels_last: bool = True,
    ):
        super().__init__()
        self.out_dim = out_dim
        self.channels_last = channels_last
        w = width
        self.features = nn.Sequential(
            nn.Conv2d(in_channels, w, 4, 4, bias=False), _gn(w), nn.ReLU(inplace=True),
            nn.Conv2d(w, 2 * w, 3, 2, 1, bias=False), _gn(2 * w), nn.ReLU(inplace=True),
            nn.Conv2d(2 * w, 2 * w, 3, 1, 1, bias=False), _gn(2 * w), nn.ReLU(inplace=True),
        )  # fmt: skip
        self.pool = SpatialSoftmax(2 * w, n_keypoints)
        self.proj = nn.Linear(self.pool.out_dim, out_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return self.proj(self.pool(self.features(x)))


def small_cnn(in_channels: int = 4, out_dim: int = 128) -> SmallCNN:
    """The cpu preset's image backbone (64x64 input)."""
    return SmallCNN(in_channels, out_dim)


# --- state and the full observation encoder -----------------------------------------------------


class StateMLP(nn.Module):
    def __init__(self, in_dim: int = 9, hidden: int = 64, out_dim: int = 64):
        super().__init__()
        self.out_dim = out_dim
        self.net = nn.Sequential(nn.Linear(in_dim, hidden), nn.Mish(), nn.Linear(hidden, out_dim))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.net(state)


class ObsEncoder(nn.Module):
    """Batch dict (rgb [B,T,3,H,W], depth [B,T,1,H,W], state [B,T,S]) -> [B, n_images*rgbd + T*state].

    All B*n_images frames go through the CNN in one call: far faster on CPU than a loop over
    frames. ``n_images`` < T feeds only the latest n_images frames to the CNN (the CNN is most of
    the training time on CPU); the state MLP always sees all T states.

    ``rgbd_encoder=None`` (``policy.encoder=none``): no image features at all, a state-only
    encoder -> [B, T*state]; rgb and depth are neither needed nor read.
    """

    def __init__(
        self,
        rgbd_encoder: RgbdEncoder | None,
        state_mlp: StateMLP,
        n_obs: int,
        n_images: int | None = None,
        background: nn.Module | None = None,
    ):
        super().__init__()
        self.rgbd_encoder = rgbd_encoder
        # Optional anyview.data.background.BackgroundRemoval, run on the frames the CNN sees.
        self.background = background
        self.state_mlp = state_mlp
        self.n_obs = int(n_obs)
        if rgbd_encoder is None:  # state only
            self.n_images = 0
            self.frame_dim = int(state_mlp.out_dim)
            self.out_dim = self.n_obs * int(state_mlp.out_dim)
            return
        self.n_images = self.n_obs if n_images is None else int(n_images)
        if not 1 <= self.n_images <= self.n_obs:
            raise ValueError(f"n_images must be in 1..{self.n_obs}, got {self.n_images}")
        self.frame_dim: int = int(rgbd_encoder.out_dim + state_mlp.out_dim)
        self.out_dim: int = self.n_images * int(rgbd_encoder.out_dim) + self.n_obs * int(state_mlp.out_dim)

    @property
    def image_feature_dim(self) -> int | None:
        """The width of one frame's image features (None without an image encoder)."""
        return None if self.rgbd_encoder is None else int(self.rgbd_encoder.out_dim)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.encode(batch)[0]

    def encode(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The condition vector and the newest frame's image features [B, rgbd] (None without an
        image encoder), for an auxiliary head. Returned, not kept on the module: a stored
        non-leaf tensor would break deep copies of the model (the EMA's)."""
        if self.rgbd_encoder is None:
            return self._state_only(batch["state"]), None
        b, t = check_history(batch, self.n_obs)
        img = self.rgbd_encoder(*self.images(batch))
        cond = join_features(img, self.state_mlp(batch["state"].float()), b, t, self.n_images)
        return cond, img.view(b, self.n_images, -1)[:, -1]

    def _state_only(self, state: torch.Tensor) -> torch.Tensor:
        b, t = state.shape[:2]
        if t != self.n_obs:
            raise ValueError(f"expected {self.n_obs} observation frames, got state {tuple(state.shape)}")
        return self.state_mlp(state.float()).view(b, t, -1).flatten(1)

    def images(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """What the RGB-D encoder gets: see :func:`newest_frames`."""
        return newest_frames(batch, self.n_images, self.background)


def check_history(batch: dict[str, torch.Tensor], n_obs: int) -> tuple[int, int]:
    """(B, T) of a batch's observation history, refused unless rgb, depth and state all hold
    ``n_obs`` frames of the same B samples."""
    rgb, depth, state = batch["rgb"], batch["depth"], batch["state"]
    b, t = rgb.shape[:2]
    if t != n_obs or depth.shape[:2] != (b, t) or state.shape[:2] != (b, t):
        raise ValueError(
            f"expected {n_obs} observation frames, got rgb {tuple(rgb.shape)}, "
            f"depth {tuple(depth.shape)}, state {tuple(state.shape)}"
        )
    return b, t


def join_features(img: torch.Tensor, st: torch.Tensor, b: int, t: int, n_images: int) -> torch.Tensor:
    """The global condition from image features [B*n_images, D] and state features [B*T, S]:
    per-frame [image, state] when every frame has an image, else all images then all states."""
    if n_images == t:
        return torch.cat([img.view(b, t, -1), st.view(b, t, -1)], dim=-1).flatten(1)
    return torch.cat([img.view(b, -1), st.view(b, -1)], dim=-1)


def newest_frames(
    batch: dict[str, torch.Tensor], k: int, background: nn.Module | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """The newest ``k`` frames of each sample as rgb [B*k,3,H,W] and depth [B*k,1,H,W], with the
    background removed when ``background`` (anyview.data.background.BackgroundRemoval) is given:
    the one path from a batch to every image policy's RGB-D encoder, in training and inference."""
    rgb, depth = batch["rgb"][:, -k:].flatten(0, 1), batch["depth"][:, -k:].flatten(0, 1)
    if background is not None:
        rgb, depth = background(rgb, depth, batch["intrinsics"], batch["calib"])
    return rgb, depth
