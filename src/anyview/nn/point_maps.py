"""The point map: every pixel lifted into the robot base frame through the calibration, and
the building blocks that read positions from it. pm_dp and the lifted Cal. DP share them.

- :func:`point_map` back-projects depth images (:func:`anyview.geometry.depth_to_point_map`);
- :func:`scale_points` maps the points into [-1, 1] by the task's workspace box;
- :func:`pool_point_map` averages them, with their validity, down to a feature map's grid;
- :func:`expected_points` gives each spatial-softmax attention map's expected 3-D point;
- the box's settings live in ``policy.extra`` (``pm_box_lo``, ``pm_box_hi``, ``pm_clip``,
  ``pm_plane_z``; :data:`POINT_MAP_DEFAULTS`, :func:`workspace_box`, :func:`with_box`).
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.nn import functional as F

from anyview.errors import BadConfigError
from anyview.geometry import depth_to_point_map

# The box settings (base frame, metres) every point-map reader takes from policy.extra; unset
# boxes are filled by `anyview train` from the store's task workspace.
POINT_MAP_DEFAULTS: dict = {"pm_box_lo": None, "pm_box_hi": None, "pm_clip": 1.0, "pm_plane_z": None}


def point_map(depth: Tensor, intrinsics: Tensor, calib: Tensor) -> tuple[Tensor, Tensor]:
    """Base-frame points [N,3,H,W] (metres) and validity [N,1,H,W] of depth images [N,1,H,W]
    (metres, 0 = no reading), intrinsics [N,4] and calibrations [N,7] (``T_cam_from_base``)."""
    if depth.dim() != 4 or depth.shape[1] != 1:
        raise ValueError(f"depth must be [N,1,H,W], got {tuple(depth.shape)}")
    return depth_to_point_map(depth, intrinsics, calib)


def scale_points(
    xyz: Tensor, valid: Tensor, lo: Tensor, hi: Tensor, clip: float = 1.0, origin: Tensor | None = None
) -> Tensor:
    """Points [N,3,H,W] scaled by the box ``lo..hi`` [3]: without ``origin`` the box onto
    [-1, 1]^3; with ``origin`` [N,3], ``(p - origin) / (hi - lo)``. Clamped to [-clip, clip],
    0 where invalid."""
    return scale_points_(xyz.clone(), valid, lo, hi, clip, origin)


def scale_points_(
    xyz: Tensor, valid: Tensor, lo: Tensor, hi: Tensor, clip: float = 1.0, origin: Tensor | None = None
) -> Tensor:
    """:func:`scale_points` in place on ``xyz`` (which may be a view into the encoder's input)."""
    lo, hi = lo.view(1, 3, 1, 1), hi.view(1, 3, 1, 1)
    if origin is None:
        xyz.sub_((lo + hi) * 0.5).div_((hi - lo) * 0.5)
    else:
        xyz.sub_(origin.view(-1, 3, 1, 1)).div_(hi - lo)
    return xyz.clamp_(-clip, clip).masked_fill_(~valid, 0.0)


def pool_point_map(xyz: Tensor, valid: Tensor, size: tuple[int, int]) -> tuple[Tensor, Tensor]:
    """The mean point of each cell's valid pixels [N,3,h,w] and whether the cell has one
    [N,1,h,w], on the ``size`` grid (adaptive average pooling; exact blocks where it divides)."""
    m = valid.to(xyz.dtype)
    count = F.adaptive_avg_pool2d(m, size)
    total = F.adaptive_avg_pool2d(xyz * m, size)
    ok = count > 0
    return torch.where(ok, total / count.clamp_min(1e-12), torch.zeros_like(total)), ok


def expected_points(logits: Tensor, xyz: Tensor, ok: Tensor) -> Tensor:
    """Keypoints [N,K,3]: the expected point of cell points ``xyz`` [N,3,h,w] under each softmax
    attention map of ``logits`` [N,K,h,w], renormalised over the cells where ``ok`` [N,1,h,w].
    An image without a valid cell gives 0."""
    n, k = logits.shape[:2]
    flat_ok = ok.flatten(2)  # [N,1,hw]
    flat_ok = flat_ok | ~flat_ok.any(dim=-1, keepdim=True)  # none valid: plain softmax, points are 0
    attn = logits.flatten(2).masked_fill(~flat_ok, float("-inf")).softmax(dim=-1)  # [N,K,hw]
    return attn @ xyz.flatten(2).transpose(1, 2)  # [N,K,3]


def expected_uv(logits: Tensor) -> Tensor:
    """The image-plane keypoints [N, 2K] of :class:`~anyview.nn.encoders.SpatialSoftmax`."""
    n, k, h, w = logits.shape
    attn = logits.flatten(2).softmax(dim=-1).view(n, k, h, w)
    ys = torch.linspace(-1.0, 1.0, h, device=logits.device, dtype=attn.dtype)
    xs = torch.linspace(-1.0, 1.0, w, device=logits.device, dtype=attn.dtype)
    return torch.cat([(attn.sum(dim=2) * xs).sum(dim=-1), (attn.sum(dim=3) * ys).sum(dim=-1)], dim=-1)


# ---------------------------------------------------------------- the box


def number(v) -> float:
    """``v`` as a float, NaN if it is not a number (so one range check refuses both)."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def _box(name: str, v) -> tuple[float, float, float]:
    try:
        t = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        t = ()
    if len(t) != 3:
        raise BadConfigError(f"policy.extra.{name} must be 3 numbers (base frame, metres), got {v}")
    return t  # type: ignore[return-value]


def workspace_box(extra: dict, who: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(lo, hi) of the point-map box ``pm_box_lo`` / ``pm_box_hi`` in ``extra``, checked; ``who``
    (the policy needing it) names it in the error."""
    if extra.get("pm_box_lo") is None or extra.get("pm_box_hi") is None:
        raise BadConfigError(
            f"{who} needs the workspace box policy.extra.pm_box_lo/pm_box_hi "
            "(`anyview train` fills them from the store's task workspace)"
        )
    lo, hi = _box("pm_box_lo", extra["pm_box_lo"]), _box("pm_box_hi", extra["pm_box_hi"])
    if not all(a < b for a, b in zip(lo, hi)):
        raise BadConfigError(f"policy.extra.pm_box_lo {list(lo)} must be below pm_box_hi {list(hi)} on every axis")
    return lo, hi


def with_box(extra: dict | None, lo, hi) -> dict:
    """``extra`` with ``pm_box_lo`` / ``pm_box_hi`` set to ``lo`` / ``hi`` (a task's workspace)
    where they are unset; explicit values stay."""
    out = dict(extra or {})
    for key, v in (("pm_box_lo", lo), ("pm_box_hi", hi)):
        if out.get(key) is None:
            out[key] = [float(x) for x in v]
    return out
