"""The top-down view: each frame's lifted points splatted into one virtual camera over the workspace.

The workspace view (:mod:`anyview.nn.workspace_view`) gives every camera the workspace at one
place and scale, but a camera from the side still sees it from the side: the CNN meets a
rotated, foreshortened table it never saw in training. Through the calibration every pixel is a
point in the robot's base frame, so the frame can be drawn again from any camera. This module
draws it from one fixed orthographic camera looking straight down on the workspace box (as RVT
re-renders its point cloud from fixed virtual views): a top-down image whose pixel (row, col)
is a fixed patch of the table, whatever camera took the frame. What the camera did not see
stays a hole (validity 0), and what it saw lands where it is.

- The grid: ``size`` x ``size`` square cells of side ``max(hi_x - lo_x, hi_y - lo_y) / size``,
  centred on the box; row 0 is the box's far side (+x), column 0 its left (+y), as a person
  behind the robot looking forward would draw the table.
- Each cell shows its highest point (a z-buffer on base-frame z), so the top of an object hides
  the table under it, as a camera above would see. Among points of equal height the one with
  the largest pixel index wins, so the output is the same for any thread count.
- Points outside the grid's square or the box's heights are left out (the arm above the box,
  the floor, walls), with ``below`` of slack under the box's floor so the table top (the floor
  in every task) is not lost to depth noise. Along the box's shorter side the square reaches a
  little past it (pick_cube's 0.5 m of x in a 0.6 m square), and those points stay.
- ``fill`` passes of a 3x3 neighbourhood fill empty cells with their highest neighbour's point:
  a camera low over the table samples it sparsely along its line of sight (from 10 deg of
  elevation a pixel covers ~6x its width along the ground), which leaves stripes of empty cells.
- Every output point is one of the frame's own lifted points, bit for bit, with its colour; a
  filled cell carries its neighbour's point, so its xyz says where it truly lies.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor
from torch.nn import functional as F

_Z_STEP = 1e-4  # metres: heights closer than this count as equal in the z-buffer


def top_down_cells(lo: Tensor, hi: Tensor, size: int) -> tuple[Tensor, float]:
    """The grid's origin (the x, y of the edge of row 0 and of column 0: ``hi_x``-side and
    ``hi_y``-side edges, centred on the box) and its cell side, metres."""
    lo, hi = lo.float(), hi.float()
    cell = float(torch.maximum(hi[0] - lo[0], hi[1] - lo[1])) / size
    centre = (lo[:2] + hi[:2]) / 2
    return centre + cell * size / 2, cell


def top_down_view(
    rgb: Tensor, xyz: Tensor, valid: Tensor, lo: Tensor, hi: Tensor, size: int, fill: int = 2, below: float = 0.02
) -> tuple[Tensor, Tensor, Tensor]:
    """Frames rgb [N, 3, H, W] with their base-frame point maps xyz [N, 3, H, W] (metres) and
    validity [N, 1, H, W] drawn top-down over the box ``lo..hi`` [3]: rgb [N, 3, size, size]
    (the input's dtype), xyz [N, 3, size, size] and validity [N, 1, size, size] (bool); empty
    cells are 0 in all three."""
    if rgb.shape[-2:] != xyz.shape[-2:] or valid.shape[-2:] != xyz.shape[-2:]:
        raise ValueError(
            f"rgb {tuple(rgb.shape)}, xyz {tuple(xyz.shape)} and valid {tuple(valid.shape)} differ in size"
        )
    if size < 1 or fill < 0:
        raise ValueError(f"size must be >= 1 and fill >= 0, got {size} and {fill}")
    n, _, h, w = xyz.shape
    p = xyz.float().flatten(2)  # [N, 3, P]
    lo_f, hi_f = lo.float().to(p.device), hi.float().to(p.device)
    (x0, y0), cell = top_down_cells(lo_f, hi_f, size)
    row = torch.floor((x0 - p[:, 0]) / cell)
    col = torch.floor((y0 - p[:, 1]) / cell)
    floor = lo_f[2] - below
    height = p[:, 2] - floor
    keep = (
        valid.flatten(1) & (row >= 0) & (row < size) & (col >= 0) & (col < size) & (height >= 0) & (p[:, 2] <= hi_f[2])
    )
    # One key per point orders it by height (0.1 mm steps), then by pixel index, and says which
    # pixel it is: a cell's largest key is its highest point, ties to the last pixel, the same for
    # any thread count. The fill compares the same keys.
    steps = int(float(hi_f[2] - floor) / _Z_STEP) + 1
    pixels = h * w
    key = torch.where(
        keep, (height / _Z_STEP).long().clamp_(0, steps) * pixels + torch.arange(pixels, device=p.device), -1
    )
    cells = size * size
    target = torch.where(keep, (row * size + col).long().clamp_(0, cells - 1), cells)  # cells: a bin for the rest
    best = torch.full((n, cells + 1), -1, dtype=torch.long, device=p.device)
    best.scatter_reduce_(1, target, key, reduce="amax")
    best = best[:, :cells].view(n, 1, size, size)
    best = _fill_from_highest(best, fill)
    ok = best >= 0
    return _take_points(rgb, xyz, best.clamp_min(0) % pixels, ok)


def _take_points(rgb: Tensor, xyz: Tensor, take: Tensor, ok: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Each cell's point [N,C,s,s] from the source pixels ``take`` [N,1,s,s] (flat indices into
    rgb's and xyz's last two dimensions), 0 where ``ok`` [N,1,s,s] is false; and ``ok``."""
    n, _, s, _ = take.shape
    flat = take.flatten(1)[:, None]
    out_xyz = xyz.flatten(2).gather(2, flat.expand(-1, 3, -1)).view(n, 3, s, s)
    out_rgb = rgb.flatten(2).gather(2, flat.expand(-1, rgb.shape[1], -1)).view(n, rgb.shape[1], s, s)
    return out_rgb * ok.to(out_rgb.dtype), out_xyz * ok.to(out_xyz.dtype), ok


def _fill_from_highest(key: Tensor, passes: int, fillable: Tensor | None = None) -> Tensor:
    """Cell keys [N,1,s,s] (-1: empty) after ``passes`` passes in which every empty cell (of
    ``fillable``, if given) takes the largest key of its 3x3 neighbourhood."""
    s = key.shape[-1]
    for _ in range(passes):
        empty = key < 0 if fillable is None else fillable & (key < 0)
        if not empty.any():
            break
        # the 3x3 neighbourhood's largest key, as nine shifted maxima (max_pool2d has no int64 kernel)
        padded = F.pad(key, (1, 1, 1, 1), value=-1)
        near = key.clone()
        for dr in range(3):
            for dc in range(3):
                torch.maximum(near, padded[..., dr : dr + s, dc : dc + s], out=near)
        key = torch.where(empty, near, key)
    return key


# Where cast_shadows' virtual cameras stand when training draws them: the `wide` view space's
# elevations (degrees above the table), all around the table.
SHADOW_ELEVATION_DEG = (10.0, 75.0)
_SHADOW_TOL = 0.005  # metres: an occluder must stand this far above the ray (depth rounding, a flat table)
# Metres above the view's lowest point (the table): only cells up to this height cast shadows.
# A height map stores top surfaces only, so it cannot tell an object standing on the table from
# the arm hovering over it; a camera sees under the arm, so a hovering link casting a solid
# shadow down to the table would hide far more than any camera does. The tasks' objects on the
# table stand lower than this.
SHADOW_OCCLUDER_M = 0.10


def cast_shadows(
    rgb: Tensor, xyz: Tensor, valid: Tensor, cell: float, azimuth: Tensor, elevation: Tensor, fill: int = 2
) -> tuple[Tensor, Tensor, Tensor]:
    """A top-down view (:func:`top_down_view`'s rgb [N,3,s,s], xyz [N,3,s,s], validity
    [N,1,s,s]) as seen by a second camera as well: every cell that a camera far away in the
    direction ``azimuth`` [N] (radians, from +x towards +y, as the view spaces measure it) at
    ``elevation`` [N] (radians above the table) would not see, because a higher cell between it
    and that camera stands above its line of sight, is emptied, as a frame from that camera would
    leave it; then ``fill`` passes fill the new holes from their highest neighbour, as
    :func:`top_down_view` fills a frame's holes. The heights are the view's own (each cell's
    highest point), so this is the 2.5-D shadow of the height map, cast by the cells up to
    ``SHADOW_OCCLUDER_M`` above each view's lowest point (the objects on the table, not the arm
    over it): what a training frame's view would lack from another direction, for a policy to
    meet occlusions it never saw. A training augmentation (pm_dp's ``pm_view_shadow``); the
    input is not changed."""
    n, _, s, _ = xyz.shape
    if azimuth.shape != (n,) or elevation.shape != (n,):
        raise ValueError(f"azimuth and elevation must be [{n}], got {tuple(azimuth.shape)}, {tuple(elevation.shape)}")
    dev = xyz.device
    ok = valid[:, 0].bool()
    neg = torch.tensor(float("-inf"), device=dev)
    zc = torch.where(ok, xyz[:, 2].float(), neg)  # [N, s, s]
    # The grid turned so that the light runs down its rows: row i of the turned grid lies i cells
    # from its edge on the camera's side. Its cells sample the nearest cell of the view (nearest
    # both ways, so a shadow's edge may move by a cell; exact along the grid's axes).
    # one cell towards the camera (row 0 is +x, column 0 +y)
    u = torch.stack([-torch.cos(azimuth.float()), -torch.sin(azimuth.float())], 1).to(dev)
    w = torch.stack([-u[:, 1], u[:, 0]], 1)  # across it
    big = s + 2 * math.ceil(s * (math.sqrt(2) - 1) / 2)  # the turned grid covers the view whatever the angle
    t = torch.arange(big, device=dev, dtype=torch.float32) - (big - 1) / 2
    ti, tj = t.view(1, big, 1), t.view(1, 1, big)
    # turned (i, j) -> the view's (row, col): i runs away from the camera
    src_r = (s - 1) / 2 - ti * u[:, 0, None, None] + tj * w[:, 0, None, None]
    src_c = (s - 1) / 2 - ti * u[:, 1, None, None] + tj * w[:, 1, None, None]
    r, c = torch.round(src_r).long(), torch.round(src_c).long()
    inside = (r >= 0) & (r < s) & (c >= 0) & (c < s)
    idx = (r.clamp(0, s - 1) * s + c.clamp(0, s - 1)).flatten(1)
    zt = torch.where(inside, zc.flatten(1).gather(1, idx).view(n, big, big), neg)
    floor = torch.where(ok, zc, float("inf")).amin((1, 2)).view(n, 1, 1)  # each view's table
    occluder = torch.where(zt - floor <= SHADOW_OCCLUDER_M, zt, neg)
    # The horizon: the highest line of sight from the camera's side, falling by `slope` a cell.
    slope = (torch.tan(elevation.float()) * cell).to(dev).view(n, 1)  # metres of rise per cell of ground
    horizon = torch.full((n, big), float("-inf"), device=dev)
    shade = torch.zeros((n, big, big), dtype=torch.bool, device=dev)
    for i in range(1, big):
        horizon = torch.maximum(horizon, occluder[:, i - 1]) - slope
        shade[:, i] = horizon > zt[:, i] + _SHADOW_TOL
    # each view cell reads its turned cell
    rr = torch.arange(s, device=dev, dtype=torch.float32).view(1, s, 1) - (s - 1) / 2
    cc = torch.arange(s, device=dev, dtype=torch.float32).view(1, 1, s) - (s - 1) / 2
    back_i = torch.round(-(rr * u[:, 0, None, None] + cc * u[:, 1, None, None]) + (big - 1) / 2).long()
    back_j = torch.round(rr * w[:, 0, None, None] + cc * w[:, 1, None, None] + (big - 1) / 2).long()
    back = (back_i.clamp(0, big - 1) * big + back_j.clamp(0, big - 1)).flatten(1)
    hidden = shade.flatten(1).gather(1, back).view(n, s, s)
    new = hidden & ok  # the cells this camera saw and the other would not
    keep = ok & ~new
    # The fill: a new hole takes its highest neighbour's point (among the cells seen), `fill` times,
    # through one key per cell as top_down_view's fill (height in 0.1 mm steps, then the cell).
    cells = s * s
    lowest = zc[keep].min() if keep.any() else torch.tensor(0.0, device=dev)
    level = ((zc - lowest) / _Z_STEP).clamp(0, 2**40).long()
    key = torch.where(keep, level * cells + torch.arange(cells, device=dev).view(1, s, s), -1)[:, None]
    key = _fill_from_highest(key, fill, new[:, None])
    return _take_points(rgb, xyz, key.clamp_min(0) % cells, key >= 0)
