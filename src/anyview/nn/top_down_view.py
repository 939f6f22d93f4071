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
    for _ in range(fill):
        empty = best < 0
        if not empty.any():
            break
        # the 3x3 neighbourhood's largest key, as nine shifted maxima (max_pool2d has no int64 kernel)
        padded = F.pad(best, (1, 1, 1, 1), value=-1)
        near = best.clone()
        for dr in range(3):
            for dc in range(3):
                torch.maximum(near, padded[..., dr : dr + size, dc : dc + size], out=near)
        best = torch.where(empty, near, best)
    ok = best >= 0
    take = (best.clamp_min(0) % pixels).flatten(1)  # [N, size*size]: each cell's source pixel
    out_xyz = xyz.flatten(2).gather(2, take[:, None].expand(-1, 3, -1)).view(n, 3, size, size)
    out_rgb = rgb.flatten(2).gather(2, take[:, None].expand(-1, rgb.shape[1], -1)).view(n, rgb.shape[1], size, size)
    return out_rgb * ok.to(out_rgb.dtype), out_xyz * ok.to(out_xyz.dtype), ok
