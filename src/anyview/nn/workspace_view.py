"""The workspace view: each frame resampled to the square window around its workspace's projection.

A camera 0.7 m from the table with a wide lens and one 2.5 m away with a narrow one see the
workspace at different places and scales in the image; a CNN's features depend on both. Cropping
a frame to the window that the workspace box's projection fills, and resampling the window to a
fixed size, gives every camera the workspace at one place and about one scale. A crop of a
pinhole image, resampled, is itself a pinhole image of the same camera pose: only the focal
lengths and the principal point change (:func:`window_intrinsics`), so the calibration stays
exact; pm_dp resamples its point map (lifted at the source resolution) with the colour, so every
point stays a source pixel's exact point.

Conventions (anyview.geometry): pixel centres at integer coordinates, so pixel ``i`` spans
``[i - 0.5, i + 0.5]``. A window is given by its top-left corner in those coordinates' edge
frame (``left``, ``top``: the continuous coordinate of its outer edge, ``u + 0.5``) and its side
``side`` in source pixels.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.nn import functional as F

from anyview.geometry import project_base_points_torch


def box_corners(lo: Tensor, hi: Tensor) -> Tensor:
    """The 8 corners [8, 3] of the axis-aligned box ``lo..hi`` [3]."""
    idx = torch.tensor([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], device=lo.device)
    return torch.where(idx.bool(), hi.float(), lo.float())


def workspace_windows(
    intrinsics: Tensor, calib: Tensor, lo: Tensor, hi: Tensor, margin: float = 1.1, min_side: float = 4.0
) -> tuple[Tensor, Tensor, Tensor]:
    """Per frame, the square window (``left`` [N], ``top`` [N], ``side`` [N], source pixels, edge
    coordinates) centred on the bounding box of the workspace box's projected corners, its side
    ``margin`` times the bounding box's longer side (at least ``min_side``). Corners behind the
    camera are left out; a frame that sees none gets the window of its whole image's height
    around the principal point."""
    uv, z = project_base_points_torch(box_corners(lo, hi), intrinsics, calib)
    front = z > 1e-3  # [N, 8]
    big = torch.finfo(uv.dtype).max
    umin = torch.where(front, uv[..., 0], big).amin(1)
    umax = torch.where(front, uv[..., 0], -big).amax(1)
    vmin = torch.where(front, uv[..., 1], big).amin(1)
    vmax = torch.where(front, uv[..., 1], -big).amax(1)
    seen = front.any(1)
    cu = torch.where(seen, (umin + umax) / 2, intrinsics[:, 2].float()) + 0.5
    cv = torch.where(seen, (vmin + vmax) / 2, intrinsics[:, 3].float()) + 0.5
    extent = torch.where(seen, torch.maximum(umax - umin, vmax - vmin), 2 * (intrinsics[:, 3].float() + 0.5))
    side = (margin * extent).clamp_min(min_side)
    return cu - side / 2, cv - side / 2, side


def window_intrinsics(intrinsics: Tensor, left: Tensor, top: Tensor, side: Tensor, size: int) -> Tensor:
    """Intrinsics [N, 4] of the windows resampled to ``size`` x ``size`` pixels. With ``k = side /
    size`` source pixels per output pixel, output pixel ``j``'s centre is source coordinate
    ``left - 0.5 + (j + 0.5) k``, so ``f' = f / k`` and ``c' = (c + 0.5 - left) / k - 0.5``."""
    k = side.float() / size
    out = intrinsics.float().clone()
    out[:, 0] /= k
    out[:, 1] /= k
    out[:, 2] = (out[:, 2] + 0.5 - left) / k - 0.5
    out[:, 3] = (out[:, 3] + 0.5 - top) / k - 0.5
    return out


def resample_windows(x: Tensor, left: Tensor, top: Tensor, side: Tensor, size: int, mode: str) -> Tensor:
    """``x`` [N, C, H, W] resampled in each frame's window to [N, C, size, size] (``mode``:
    bilinear for colour, nearest for depth, which must never blend two surfaces); 0 outside the
    image (black, and depth 0: invalid)."""
    n, _, h, w = x.shape
    j = (torch.arange(size, device=x.device, dtype=torch.float32) + 0.5) / size  # [size], in (0, 1)
    k = side.float()[:, None]
    u_edge = left.float()[:, None] + j[None] * k  # [N, size]: edge coordinates of the samples
    v_edge = top.float()[:, None] + j[None] * k
    # grid_sample, align_corners=False: -1 and 1 are the image's outer edges.
    gx = (2 * u_edge / w - 1)[:, None, :].expand(n, size, size)
    gy = (2 * v_edge / h - 1)[:, :, None].expand(n, size, size)
    grid = torch.stack([gx, gy], dim=-1)
    out = F.grid_sample(x.float(), grid, mode=mode, padding_mode="zeros", align_corners=False)
    if x.dtype == torch.uint8:
        out = out.round().clamp_(0, 255).to(torch.uint8)
    return out


def workspace_view(
    rgb: Tensor,
    xyz: Tensor,
    valid: Tensor,
    intrinsics: Tensor,
    calib: Tensor,
    lo: Tensor,
    hi: Tensor,
    margin: float = 1.1,
    size: int | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """Frames rgb [N, 3, H, W] with their point maps xyz [N, 3, H, W] and validity [N, 1, H, W]
    (:func:`anyview.nn.point_maps.point_map`, lifted at the source resolution) resampled to their
    workspace windows at ``size`` x ``size`` (unset: the frames' own H x W): colour bilinear,
    points and validity nearest, so every output point is a source pixel's exact point
    (re-lifting resampled depth along the output pixels' rays would move points by up to half a
    source pixel's footprint)."""
    h, w = rgb.shape[-2:]
    if h != w:
        raise ValueError(f"the workspace view needs square frames, got {h}x{w}")
    size = h if size is None else int(size)
    left, top, side = workspace_windows(intrinsics, calib, lo, hi, margin)
    ok = resample_windows(valid.to(torch.float32), left, top, side, size, "nearest") > 0.5
    return (
        resample_windows(rgb, left, top, side, size, "bilinear"),
        resample_windows(xyz, left, top, side, size, "nearest"),
        ok,
    )
