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
from anyview.nn.top_down_view import cast_shadows, top_down_cells, top_down_view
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
        ({"pm_view": "top_down", "pm_view_shadow": 1.5}, {}, "pm_view_shadow"),
        ({"pm_view": "workspace", "pm_view_shadow": 0.5}, {}, "shades the top_down view"),
    ):
        with pytest.raises(BadConfigError, match=msg):
            _policy(extra, **kw)


def _block_view(size: int = 16, cell: float = 0.01, height: float = 0.05, cols: tuple[int, int] = (6, 8)):
    """A flat table (z 0) of ``size`` x ``size`` cells with a block of ``height`` at rows 6-7 and
    columns ``cols`` (from, to), as a top-down view: each cell's point at its centre, grey = 10 +
    its index."""
    r, c = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
    z = torch.zeros(size, size)
    z[6:8, cols[0] : cols[1]] = height
    xyz = torch.stack([-(r + 0.5) * cell, -(c + 0.5) * cell, z])[None].float()
    rgb = (10 + r * size + c).clamp(max=255).to(torch.uint8).expand(3, -1, -1)[None].contiguous()
    return rgb, xyz, torch.ones(1, 1, size, size, dtype=torch.bool)


def test_shadows_hide_what_a_second_camera_would_not_see():
    """A camera in front (+x, i.e. towards row 0) at 45 deg: a 5 cm block on 1 cm cells hides the
    5 cells behind it (rows 8-12; the cell at 5 cells rises 5 cm, which the tolerance keeps out
    of the shadow, so rows 8-11) and nothing in front of it or beside it."""
    rgb, xyz, valid = _block_view()
    a, e = torch.tensor([0.0]), torch.tensor([np.pi / 4])
    out_rgb, out_xyz, ok = cast_shadows(rgb, xyz, valid, 0.01, a, e, fill=0)
    hidden = (~ok[0, 0]).nonzero().tolist()
    assert hidden == [[r, c] for r in range(8, 12) for c in (6, 7)], hidden
    assert (out_rgb[0][:, ~ok[0, 0]] == 0).all() and (out_xyz[0][:, ~ok[0, 0]] == 0).all()
    assert torch.equal(out_xyz[0][:, ok[0, 0]], xyz[0][:, ok[0, 0]])  # the rest as it was
    # lower: longer shadows (at 30 deg the ray rises 5.8 mm a cell: 7 cells behind row 7 stay
    # under the block's 5 cm by more than the tolerance, the 8th does not)
    ok30 = cast_shadows(rgb, xyz, valid, 0.01, a, torch.tensor([np.pi / 6]), fill=0)[2]
    assert sorted({r for r, _ in (~ok30[0, 0]).nonzero().tolist()}) == list(range(8, 15))
    # from the robot's left (+y, azimuth 90 deg: towards column 0) the shadow falls on columns 8+
    ok_left = cast_shadows(rgb, xyz, valid, 0.01, torch.tensor([np.pi / 2]), e, fill=0)[2]
    assert {c for _, c in (~ok_left[0, 0]).nonzero().tolist()} == set(range(8, 12))
    # a link hovering 20 cm over the table casts none: a camera sees under it, a height map cannot tell
    assert cast_shadows(*_block_view(height=0.2), 0.01, a, e, fill=0)[2].all()
    # a flat table casts none, from anywhere
    flat = _block_view(height=0.0)
    for az in (0.0, 1.0, -2.5):
        assert cast_shadows(*flat, 0.01, torch.tensor([az]), torch.tensor([0.2]), fill=0)[2].all()


def test_shadows_are_filled_as_far_as_asked_from_the_views_own_points():
    # a wall of 12 columns seen from the front at 30 deg: its shadow (rows 8-14, columns 2-13) is
    # filled from its edges inwards, one cell a pass (the wall above it, the table around it)
    rgb, xyz, valid = _block_view(cols=(2, 14))
    a, e = torch.tensor([0.0]), torch.tensor([np.pi / 6])
    assert (~cast_shadows(rgb, xyz, valid, 0.01, a, e, fill=0)[2]).sum() == 7 * 12
    _, out_xyz, ok = cast_shadows(rgb, xyz, valid, 0.01, a, e, fill=1)
    hidden = (~ok[0, 0]).nonzero().tolist()
    assert hidden == [[r, c] for r in range(9, 14) for c in range(3, 13)], hidden
    # row 8's cells took their highest neighbour: a wall cell (5 cm), one of the view's points
    assert (out_xyz[0, 2, 8, 2:14] == 0.05).all()
    hidden2 = (~cast_shadows(rgb, xyz, valid, 0.01, a, e, fill=2)[2][0, 0]).nonzero().tolist()
    assert hidden2 == [[r, c] for r in range(10, 13) for c in range(4, 12)], hidden2
    pts = xyz[0].flatten(1).T
    for p in out_xyz[0][:, ok[0, 0]].T:
        assert (pts == p).all(1).any()
    # an original hole stays a hole and is not filled (its frame's fill already ran)
    valid2 = valid.clone()
    valid2[0, 0, 0, 0] = False
    assert not cast_shadows(rgb, xyz, valid2, 0.01, a, e, fill=2)[2][0, 0, 0, 0]


def test_pm_dp_shadows_only_in_training_and_one_camera_per_sample():
    extra = {"pm_view": "top_down", "pm_view_size": 24, "pm_view_shadow": 1.0}
    batch = _batch(b=2)
    plain = _policy({"pm_view": "top_down", "pm_view_size": 24})
    enc, enc0 = _policy(extra).obs_encoder.frame_encoder, plain.obs_encoder.frame_encoder
    assert enc.frames_per_sample == plain.config.n_obs  # the tiny config encodes every frame
    rgb, depth = batch["rgb"].flatten(0, 1), batch["depth"].flatten(0, 1)
    intr, calib = (batch[k].repeat_interleave(2, 0) for k in ("intrinsics", "calib"))
    view = enc0.frame_view(rgb, depth, intr, calib)
    # in eval: as without it
    same = enc.preprocess(rgb, depth, intr, calib, view=view)
    assert torch.equal(same, enc0.preprocess(rgb, depth, intr, calib, view=view))
    # in training: a sample's frames share one virtual camera (8 samples of a table with a 9 cm
    # block, each sample's two frames alike), and the samples' cameras differ
    twin = tuple(t.repeat(16, 1, 1, 1) for t in _block_view(size=24, cell=0.025, height=0.09, cols=(6, 18)))
    enc.train()
    torch.manual_seed(3)
    s_rgb, _, s_ok = enc._shadowed(*twin)
    assert all(torch.equal(s_ok[i], s_ok[i + 1]) and torch.equal(s_rgb[i], s_rgb[i + 1]) for i in range(0, 16, 2))
    assert s_ok.sum() < twin[2].sum()  # something was hidden
    assert len({tuple(s_ok[i].flatten().tolist()) for i in range(0, 16, 2)}) > 2
    torch.manual_seed(3)
    assert torch.equal(enc._shadowed(*twin)[2], s_ok)  # torch's global RNG: a seeded run repeats
    with pytest.raises(ValueError, match="whole samples"):
        enc._shadowed(*(t[:3] for t in twin))
