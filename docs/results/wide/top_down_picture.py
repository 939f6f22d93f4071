"""The picture in docs/results/wide/README.md: one pick_cube scene from five cameras of the
`wide` space's range (front, side, low, near and wide, far and narrow), each camera's 128 px
frame beside pm_dp's top-down view of it (64 px, `policy.extra.pm_view=top_down`).

    MUJOCO_GL=egl python docs/results/wide/top_down_picture.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw

from anyview.geometry import depth_from_mm
from anyview.nn.point_maps import point_map
from anyview.nn.top_down_view import top_down_view
from anyview.sim.camera import Camera
from anyview.sim.env import FreeViewEnv
from anyview.sim.tasks import TASKS

SIZE, GRID = 128, 64
CAMERAS = (  # azimuth (deg from the front), elevation (deg), distance from the workspace centre (m), fovy (deg)
    (0, 40, 1.4, 45), (90, 15, 2.4, 25), (-110, 60, 0.8, 60), (45, 10, 1.0, 40), (-60, 30, 2.0, 30),
)  # fmt: skip


def main() -> None:
    torch.set_num_threads(1)
    ws = TASKS["pick_cube"].workspace
    lo, hi, centre = torch.tensor(ws.lo), torch.tensor(ws.hi), np.asarray(ws.center)
    env = FreeViewEnv("pick_cube", image_size=SIZE)
    rows = []
    for az, el, dist, fovy in CAMERAS:
        a, e = np.radians(az), np.radians(el)
        eye = centre + dist * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        obs, _ = env.reset(0, camera=Camera(eye, centre, fovy, SIZE, SIZE))
        rgb = torch.as_tensor(obs["rgb"]).permute(2, 0, 1)[None]
        depth = torch.as_tensor(depth_from_mm(obs["depth"])).reshape(1, 1, SIZE, SIZE)
        intr, calib = torch.tensor(obs["intrinsics"])[None].float(), torch.tensor(obs["calib"])[None].float()
        xyz, valid = point_map(depth, intr, calib)
        top, _, _ = top_down_view(rgb, xyz, valid, lo, hi, GRID)
        view = np.kron(top[0].permute(1, 2, 0).numpy(), np.ones((SIZE // GRID, SIZE // GRID, 1), dtype=np.uint8))
        row = Image.fromarray(np.concatenate([obs["rgb"], np.full((SIZE, 4, 3), 255, np.uint8), view], 1))
        ImageDraw.Draw(row).text((3, 2), f"az {az} el {el} {dist} m fovy {fovy}", fill=(255, 255, 0))
        rows.append(np.asarray(row))
    env.close()
    out = Path(__file__).with_name("top_down.png")
    Image.fromarray(np.concatenate(rows, 0)).save(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
