"""The top-down view (issue 35): lifted points drawn again from one camera over the workspace.

Hand-placed points land in their cells, the highest wins, what lies outside the box is left
out, holes are filled from neighbours as far as asked, every output point is an input point,
the bits do not depend on the thread count; two cameras of one simulated scene, from the front
and from the side, give the same picture of the table; pm_dp takes it as its input."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from policy_helpers import TINY_DIFFUSION, fit_one_batch, predict, tiny_normalizer

from anyview import geometry as geo
from anyview.errors import BadConfigError
from anyview.nn.point_maps import point_map
from anyview.nn.top_down_view import top_down_cells, top_down_view
from anyview.policies import make_policy
from anyview.sim.camera import Camera
from anyview.sim.env import FreeViewEnv
from anyview.sim.tasks import TASKS

pytestmark = pytest.mark.usefixtures("one_thread")

LO, HI = torch.tensor([0.3, -0.3, -0.1]), torch.tensor([0.8, 0.3, 0.3])  # a 0.6 m square grid: 8 cells of 7.5 cm


def _cell_centre(row: int, col: int, size: int = 8) -> tuple[float, float]:
    (x0, y0), cell = top_down_cells(LO, HI, size)
    return float(x0) - (row + 0.5) * cell, float(y0) - (col + 0.5) * cell


def _frame(points: list[tuple[float, float, float]], colours: list[int]):
    """One 1 x P 'image' of the given base-frame points, each a grey level."""
    xyz = torch.tensor(points, dtype=torch.float32).T.reshape(1, 3, 1, -1)
    rgb = torch.tensor(colours, dtype=torch.uint8).expand(3, -1).reshape(1, 3, 1, -1).contiguous()
    return rgb, xyz, torch.ones(1, 1, 1, len(points), dtype=torch.bool)


def test_points_land_in_their_cells_and_the_highest_wins():
    x, y = _cell_centre(2, 5)
    xo, yo = _cell_centre(6, 1)
    rgb, xyz, valid = _frame(
        [(x, y, 0.0), (x + 0.01, y - 0.01, 0.12), (x, y, 0.05),  # three in one cell: the 12 cm one wins
         (xo, yo, -0.11),  # 1 cm under the floor: kept (the table under depth noise)
         (xo, yo + 0.08, -0.15),  # 5 cm under it: left out
         (xo, yo - 0.08, 0.31),  # above the box: left out (the arm over the workspace)
         (0.0, 0.0, 0.0)],  # off the grid
        [10, 200, 30, 40, 50, 60, 70],
    )  # fmt: skip
    out_rgb, out_xyz, ok = top_down_view(rgb, xyz, valid, LO, HI, 8, fill=0)
    assert out_rgb.shape == (1, 3, 8, 8) and out_rgb.dtype == torch.uint8 and ok.dtype == torch.bool
    assert ok[0, 0].nonzero().tolist() == [[2, 5], [6, 1]]
    assert out_rgb[0, 0, 2, 5] == 200 and torch.equal(out_xyz[0, :, 2, 5], xyz[0, :, 0, 1])
    assert out_rgb[0, 0, 6, 1] == 40
    assert (out_rgb[0][:, ~ok[0, 0]] == 0).all() and (out_xyz[0][:, ~ok[0, 0]] == 0).all()
    # a pixel marked invalid is never drawn, wherever its point lies
    valid[0, 0, 0, 1] = False
    out_rgb, _, _ = top_down_view(rgb, xyz, valid, LO, HI, 8, fill=0)
    assert out_rgb[0, 0, 2, 5] == 30


def test_holes_are_filled_from_neighbours_as_far_as_asked():
    x, y = _cell_centre(4, 4)
    rgb, xyz, valid = _frame([(x, y, 0.0)], [99])
    for fill, side in ((0, 1), (1, 3), (2, 5)):
        out_rgb, out_xyz, ok = top_down_view(rgb, xyz, valid, LO, HI, 8, fill=fill)
        rows, cols = ok[0, 0].nonzero().T
        assert int(ok.sum()) == side * side and int(rows.min()) == 4 - fill and int(cols.max()) == 4 + fill
        # a filled cell carries its neighbour's point and colour, never a made-up one
        assert (out_rgb[0, 0][ok[0, 0]] == 99).all() and (out_xyz[0][:, ok[0, 0]] == xyz[0, :, 0, :1]).all()


def test_every_output_point_is_an_input_point_and_the_bits_do_not_depend_on_threads():
    g = torch.Generator().manual_seed(0)
    n, h = 3, 40
    xyz = torch.rand(n, 3, h, h, generator=g) * torch.tensor([0.7, 0.8, 0.5]).view(1, 3, 1, 1)
    xyz += torch.tensor([0.2, -0.4, -0.12]).view(1, 3, 1, 1)
    xyz[:, 2, :, :20] = 0.05  # a flat patch: many points of one height, ties broken by pixel index
    rgb = torch.randint(0, 256, (n, 3, h, h), generator=g, dtype=torch.uint8)
    valid = torch.rand(n, 1, h, h, generator=g) > 0.1
    outs = []
    for threads in (1, 2):
        torch.set_num_threads(threads)
        outs.append(top_down_view(rgb, xyz, valid, LO, HI, 24))
    torch.set_num_threads(1)
    for a, b in zip(*outs):
        assert torch.equal(a, b)
    out_rgb, out_xyz, ok = outs[0]
    assert ok.float().mean() > 0.5
    for i in range(n):
        src = torch.cat([xyz[i], rgb[i].float()]).flatten(1).T[valid[i].flatten()]
        out = torch.cat([out_xyz[i], out_rgb[i].float()]).flatten(1).T[ok[i].flatten()]
        assert (out[:, None] == src[None]).all(-1).any(1).all()


def _top_down_of(env: FreeViewEnv, eye, fovy: float, size: int = 96):
    ws = TASKS["pick_cube"].workspace
    obs, _ = env.reset(0, camera=Camera(np.asarray(eye, dtype=float), np.asarray(ws.center), fovy, size, size))
    rgb = torch.as_tensor(obs["rgb"]).permute(2, 0, 1)[None]
    depth = torch.as_tensor(geo.depth_from_mm(obs["depth"])).reshape(1, 1, size, size)
    xyz, valid = point_map(
        depth, torch.tensor(obs["intrinsics"])[None].float(), torch.tensor(obs["calib"])[None].float()
    )
    return top_down_view(rgb, xyz, valid, torch.tensor(ws.lo), torch.tensor(ws.hi), 48)


def test_two_cameras_of_one_scene_give_the_same_top_down_picture():
    """pick_cube seed 0 from the front at 40 deg and from the robot's left at 15 deg, 2.4 m away
    with a narrow lens: where both see the table, >= 90% of the cells agree within 24/255 in every
    colour channel (measured: 94% here; 95-97% at 128 px on a 64 grid), and the cube's green cells
    lie within 2 cells (2.5 cm) of each other (measured: 0.25 cells)."""
    env = FreeViewEnv("pick_cube", image_size=96)
    c = np.asarray(TASKS["pick_cube"].workspace.center)
    front = _top_down_of(env, c + 1.4 * np.array([np.cos(0.70), 0.0, np.sin(0.70)]), 45.0)
    side = _top_down_of(env, c + 2.4 * np.array([0.0, np.cos(0.26), np.sin(0.26)]), 25.0)
    env.close()
    (r0, _, v0), (r1, _, v1) = front, side
    both = (v0 & v1)[0, 0]
    assert both.float().mean() > 0.8
    diff = (r0[0].int() - r1[0].int()).abs().amax(0)[both]
    assert (diff <= 24).float().mean() >= 0.9, float((diff <= 24).float().mean())

    def green(r, v):
        return torch.nonzero((r[0, 1].int() - r[0, 0].int() > 60) & v[0, 0]).float()

    g0, g1 = green(r0, v0), green(r1, v1)
    assert len(g0) >= 4 and len(g1) >= 4  # the cube (5 cm) is seen from both
    assert float((g0.mean(0) - g1.mean(0)).norm()) <= 2.0


# ---------------------------------------------------------------- pm_dp with it

BASE = replace(
    TINY_DIFFUSION, policy="pm_dp", image_size=48, crop=None, extra={"pm_box_lo": LO.tolist(), "pm_box_hi": HI.tolist()}
)


def _policy(extra: dict, **kw):
    torch.manual_seed(0)
    return make_policy(replace(BASE, extra={**BASE.extra, **extra}, **kw), tiny_normalizer()).eval()


def _batch(b: int = 3, size: int = 48) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    cams = [Camera(np.array([1.4, 0.3 * i - 0.3, 0.8]), np.array([0.55, 0.0, 0.0]), 45.0, size, size) for i in range(b)]
    return {
        "rgb": torch.randint(0, 256, (b, 2, 3, size, size), generator=g, dtype=torch.uint8),
        "depth": 1.0 + torch.rand(b, 2, 1, size, size, generator=g) * 0.6,
        "state": torch.rand(b, 2, 9, generator=g) * 2 - 1,
        "action": torch.rand(b, 8, 9, generator=g) * 2 - 1,
        "calib": torch.tensor(np.stack([c.calib for c in cams]), dtype=torch.float32),
        "intrinsics": torch.tensor(np.stack([c.intrinsics for c in cams]), dtype=torch.float32),
    }


def test_pm_dp_takes_the_top_down_view_at_its_own_size_and_refuses_bad_settings():
    policy = _policy({"pm_view": "top_down", "pm_view_size": 24}, crop=20)
    enc = policy.obs_encoder.frame_encoder
    assert "view=top_down, view_size=24" in repr(enc)
    batch = _batch()
    x = enc.preprocess(batch["rgb"][:, -1], batch["depth"][:, -1], batch["intrinsics"], batch["calib"])
    assert x.shape == (3, 7, 20, 20)  # the 48 px frames drawn on a 24 px grid, cropped to 20
    a = predict(policy, batch)
    assert a.shape == (3, 8, 9) and torch.isfinite(a).all()
    losses = fit_one_batch(_policy({"pm_view": "top_down", "pm_view_size": 24}, crop=20), _batch(), 60, 3e-3)
    assert losses[-1] < losses[0] / 3, (losses[0], losses[-1])
    # the workspace view takes the size too
    enc = _policy({"pm_view": "workspace", "pm_view_size": 24}).obs_encoder.frame_encoder
    assert (
        enc.preprocess(batch["rgb"][:, -1], batch["depth"][:, -1], batch["intrinsics"], batch["calib"]).shape[-1] == 24
    )
    for extra, kw, msg in (
        ({"pm_view_size": 24}, {}, "pm_view is camera"),
        ({"pm_view": "top_down", "pm_view_size": 16}, {"crop": 20}, "larger than"),
        ({"pm_view": "top_down", "pm_view_size": 24.5}, {}, "whole number"),
        ({"pm_view": "top_down", "pm_view_fill": True}, {}, "pm_view_fill"),
        ({"pm_view": "top_down", "pm_view_fill": 9}, {}, "pm_view_fill"),
    ):
        with pytest.raises(BadConfigError, match=msg):
            _policy(extra, **kw)
