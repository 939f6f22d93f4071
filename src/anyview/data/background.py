"""Background removal for RGB-D frames (paper appendix A.4, Table 13): blank what is not the task.

Two filters, both batched torch functions of the frames the policies see (rgb uint8 [N,3,H,W],
depth metres [N,1,H,W], intrinsics [N,4], calib [N,7]; SPEC §3):

- :func:`workspace_mask` back-projects every pixel with the intrinsics and the calibration into
  the robot base frame (:func:`anyview.geometry.depth_to_base_points`, as DP3 and pm_dp do) and
  keeps the pixels whose point lies in the workspace box. Pixels without a depth reading cannot
  be placed, so they are removed.
- :func:`colour_mask` marks the pixels whose colour lies *inside* an RGB range; the filter
  removes them (a chroma key: the range names the background's colour, e.g. a green cloth).

:func:`remove_background` sets removed pixels to 0 in rgb and depth (0 is already "no reading"
for depth, and the RGB-D encoder maps it to 0). :class:`BackgroundRemoval` is the same transform
as a module built from a :class:`~anyview.policies.base.PolicyConfig`: the image policies run it
on every frame before their RGB-D encoder, in training and at inference alike, so a checkpoint
carries its setting to ``anyview eval``. The mask uses the calibration the policy is *told*:
with ``--calib-noise`` the box moves in the image as it would on a miscalibrated robot.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from anyview.errors import BadConfigError
from anyview.geometry import depth_to_base_points

MODES = ("none", "workspace", "workspace+colour")
# Policies whose input is not (only) the free-view frames this module sees: DP3 crops its cloud
# to its own box already; the STN baselines align to canonical frames whose calibration is not
# in the batch, so their target would stay unmasked while the input is masked.
UNSUPPORTED = ("dp3", "stn_dp", "stn_bct")


def workspace_mask(
    depth: Tensor, intrinsics: Tensor, calib: Tensor, lo: Tensor | Sequence[float], hi: Tensor | Sequence[float]
) -> Tensor:
    """bool [N,1,H,W]: True where the pixel's back-projected point lies in the box ``lo <= p <= hi``
    (robot base frame, metres) and its depth is valid (finite, > 0)."""
    if depth.dim() != 4 or depth.shape[1] != 1:
        raise ValueError(f"depth must be [N,1,H,W], got {tuple(depth.shape)}")
    n, _, h, w = depth.shape
    pts, valid = depth_to_base_points(depth[:, 0], intrinsics, calib)
    lo_t = torch.as_tensor(lo, dtype=pts.dtype, device=pts.device)
    hi_t = torch.as_tensor(hi, dtype=pts.dtype, device=pts.device)
    # Per coordinate rather than dp3's in_box over [..., 3]: the same test, ~3x faster on CPU.
    keep = valid
    for i, c in enumerate(pts.unbind(-1)):
        keep = keep & (c >= lo_t[i]) & (c <= hi_t[i])
    return keep.view(n, 1, h, w)


def colour_mask(rgb: Tensor, lo_rgb: Tensor | Sequence[float], hi_rgb: Tensor | Sequence[float]) -> Tensor:
    """bool [N,1,H,W]: True where every channel of the pixel lies in ``[lo_rgb, hi_rgb]``
    (0-255, inclusive) — the colours to *remove* in :func:`remove_background`."""
    if rgb.dim() != 4 or rgb.shape[1] != 3:
        raise ValueError(f"rgb must be [N,3,H,W], got {tuple(rgb.shape)}")
    lo = torch.as_tensor(lo_rgb, dtype=torch.float32, device=rgb.device).view(1, 3, 1, 1)
    hi = torch.as_tensor(hi_rgb, dtype=torch.float32, device=rgb.device).view(1, 3, 1, 1)
    x = rgb.float()
    return ((x >= lo) & (x <= hi)).all(dim=1, keepdim=True)


def remove_background(
    rgb: Tensor,
    depth: Tensor,
    intrinsics: Tensor,
    calib: Tensor,
    mode: str,
    box_lo: Sequence[float] | None = None,
    box_hi: Sequence[float] | None = None,
    colour_lo: Sequence[float] | None = None,
    colour_hi: Sequence[float] | None = None,
) -> tuple[Tensor, Tensor]:
    """rgb and depth with the background set to 0 (new tensors; the inputs are not changed).

    ``mode``: ``none`` (returns the inputs), ``workspace`` (removes pixels outside the box
    ``box_lo..box_hi``), ``workspace+colour`` (also removes pixels whose colour lies in
    ``colour_lo..colour_hi``)."""
    check_mode(mode)
    if mode == "none":
        return rgb, depth
    if box_lo is None or box_hi is None:
        raise BadConfigError(f"background removal {mode!r} needs the workspace box (box_lo, box_hi)")
    keep = workspace_mask(depth, intrinsics, calib, box_lo, box_hi)
    if mode == "workspace+colour":
        if colour_lo is None or colour_hi is None:
            raise BadConfigError("background removal 'workspace+colour' needs a colour range (colour_lo, colour_hi)")
        keep &= ~colour_mask(rgb, colour_lo, colour_hi)
    # A multiply for rgb (exact: by 0 or 1, ~3x faster than where on uint8); masked_fill for depth,
    # whose NaNs a multiply would keep.
    return rgb * keep, depth.masked_fill(~keep, 0.0)


# ---------------------------------------------------------------- the policies' transform


def check_mode(mode: str) -> None:
    if mode not in MODES:
        raise BadConfigError(f"unknown background removal mode {mode!r}; valid modes: {', '.join(MODES)}")


def _triple(name: str, v, lo: float | None = None, hi: float | None = None) -> tuple[float, float, float]:
    try:
        t = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        t = ()
    if len(t) != 3 or (lo is not None and min(t) < lo) or (hi is not None and max(t) > hi):
        rng = f" in {lo:g}..{hi:g}" if lo is not None and hi is not None else ""
        raise BadConfigError(f"policy.{name} must be 3 numbers{rng}, got {v}")
    return t  # type: ignore[return-value]


def check_config(config) -> None:
    """Refuse a background setting of a :class:`PolicyConfig` that cannot work (one line)."""
    mode = config.background_removal
    check_mode(mode)
    if mode == "none":
        return
    if config.policy in UNSUPPORTED:
        raise BadConfigError(f"background removal applies to the image policies, not {config.policy}")
    if config.bg_box_lo is None or config.bg_box_hi is None:
        raise BadConfigError(
            "background removal needs policy.bg_box_lo/bg_box_hi (`anyview train` fills them from the store's task workspace)"
        )
    lo, hi = _triple("bg_box_lo", config.bg_box_lo), _triple("bg_box_hi", config.bg_box_hi)
    if not all(a < b for a, b in zip(lo, hi)):
        raise BadConfigError(f"policy.bg_box_lo {list(lo)} must be below bg_box_hi {list(hi)} on every axis")
    if not config.bg_margin >= 0:
        raise BadConfigError(f"policy.bg_margin must be >= 0 metres, got {config.bg_margin}")
    if mode == "workspace+colour":
        if config.bg_colour_lo is None or config.bg_colour_hi is None:
            raise BadConfigError(
                "background removal 'workspace+colour' needs policy.bg_colour_lo/bg_colour_hi (RGB 0-255)"
            )
        clo = _triple("bg_colour_lo", config.bg_colour_lo, 0, 255)
        chi = _triple("bg_colour_hi", config.bg_colour_hi, 0, 255)
        if not all(a <= b for a, b in zip(clo, chi)):
            raise BadConfigError(f"policy.bg_colour_lo {list(clo)} must not exceed bg_colour_hi {list(chi)}")


class BackgroundRemoval(nn.Module):
    """The configured removal as a module: ``(rgb [N,3,H,W], depth [N,1,H,W], intrinsics [B,4],
    calib [B,7]) -> (rgb, depth)``, where N = B*k frames of B samples (each sample's k frames
    consecutive, as ``x[:, -k:].flatten(0, 1)`` orders them) share their sample's camera.
    It holds no parameters or buffers, so it changes no checkpoint's state dict."""

    def __init__(self, mode: str, box_lo, box_hi, margin: float = 0.0, colour_lo=None, colour_hi=None) -> None:
        super().__init__()
        check_mode(mode)
        self.mode = mode
        m = float(margin)
        self.box_lo = tuple(float(a) - m for a in box_lo)
        self.box_hi = tuple(float(b) + m for b in box_hi)
        self.colour_lo = None if colour_lo is None else tuple(float(c) for c in colour_lo)
        self.colour_hi = None if colour_hi is None else tuple(float(c) for c in colour_hi)

    @classmethod
    def from_config(cls, config) -> BackgroundRemoval | None:
        """The module of a policy config, or None for ``background_removal: none``."""
        check_config(config)
        if config.background_removal == "none":
            return None
        return cls(config.background_removal, config.bg_box_lo, config.bg_box_hi, config.bg_margin,
                   config.bg_colour_lo, config.bg_colour_hi)  # fmt: skip

    def forward(self, rgb: Tensor, depth: Tensor, intrinsics: Tensor, calib: Tensor) -> tuple[Tensor, Tensor]:
        n, b = rgb.shape[0], calib.shape[0]
        if n % b:
            raise ValueError(f"{n} frames do not split over {b} samples")
        k = n // b
        if k > 1:
            intrinsics, calib = intrinsics.repeat_interleave(k, dim=0), calib.repeat_interleave(k, dim=0)
        return remove_background(
            rgb, depth, intrinsics, calib, self.mode, self.box_lo, self.box_hi, self.colour_lo, self.colour_hi
        )

    def extra_repr(self) -> str:
        s = f"mode={self.mode}, box_lo={self.box_lo}, box_hi={self.box_hi}"
        return s + (
            f", colour_lo={self.colour_lo}, colour_hi={self.colour_hi}" if self.mode == "workspace+colour" else ""
        )
