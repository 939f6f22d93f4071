"""The picture of `policy.extra.pm_view_shadow` in docs/results/wide/README.md: one pick_cube
training frame's top-down view (a `default` camera, 128 px frame, 64 px view) beside the same
view as a second camera would leave it too (`cast_shadows`), from four virtual cameras: what
stands on the table (up to 10 cm) hides what lies behind it from that camera, and the holes are
filled two cells deep as a frame's are.

    MUJOCO_GL=egl python docs/results/wide/shadow_picture.py
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw

from anyview.geometry import depth_from_mm
from anyview.nn.point_maps import point_map
from anyview.nn.top_down_view import cast_shadows, top_down_cells, top_down_view
from anyview.sim.env import FreeViewEnv
from anyview.sim.tasks import TASKS

SIZE, GRID, ZOOM = 128, 64, 3
VIRTUAL = ((90, 15), (-90, 15), (0, 10), (180, 45))  # azimuth (deg from the front), elevation (deg)


def main() -> None:
    torch.set_num_threads(1)
    ws = TASKS["pick_cube"].workspace
    lo, hi = torch.tensor(ws.lo), torch.tensor(ws.hi)
    cell = top_down_cells(lo, hi, GRID)[1]
    env = FreeViewEnv("pick_cube", image_size=SIZE, view_space="default")
    obs, _ = env.reset(0)
    rgb = torch.as_tensor(obs["rgb"]).permute(2, 0, 1)[None]
    depth = torch.as_tensor(depth_from_mm(obs["depth"])).reshape(1, 1, SIZE, SIZE)
    intr, calib = torch.tensor(obs["intrinsics"])[None].float(), torch.tensor(obs["calib"])[None].float()
    view = top_down_view(rgb, *point_map(depth, intr, calib), lo, hi, GRID)
    env.close()
    tiles = [("the frame's view", view[0][0])]
    for az, el in VIRTUAL:
        a, e = torch.tensor([math.radians(az)]), torch.tensor([math.radians(el)])
        tiles.append((f"+ az {az} el {el}", cast_shadows(*view, cell, a, e)[0][0]))
    row = []
    for label, t in tiles:
        im = Image.fromarray(t.permute(1, 2, 0).numpy().astype(np.uint8)).resize((GRID * ZOOM,) * 2, Image.NEAREST)
        ImageDraw.Draw(im).text((3, 2), label, fill=(255, 0, 255))
        row += [np.asarray(im), np.full((GRID * ZOOM, 4, 3), 255, np.uint8)]
    out = Path(__file__).with_name("shadow.png")
    Image.fromarray(np.concatenate(row[:-1], 1)).save(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
