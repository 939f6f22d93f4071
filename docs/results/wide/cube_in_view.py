# Issue 35, a probe (docs/results/wide/README.md); from the repository root, MUJOCO_GL=egl.
# For each `wide` test seed of pick_cube (the cameras of the default-trained top-down run's
# evaluation), run the expert for 40 steps and measure, in pm_dp's 64 px top-down view of a 128 px
# frame, how much of the 3x3 cells around the cube is seen (valid) and how much shows the cube
# itself (its highest point within 3 cm of the cube's height). Writes cube_in_view.json.
import json
from pathlib import Path

import numpy as np
import torch
import yaml

from anyview.geometry import depth_from_mm
from anyview.nn.point_maps import point_map
from anyview.nn.top_down_view import top_down_cells, top_down_view
from anyview.sim.env import FreeViewEnv

HERE = Path("docs/results/wide")
RUN = HERE / "pm_dp-pick_cube-default-top_down"
rows = json.loads((RUN / "eval-wide-200000/eval_info.json").read_text())["per_episode"]
cfg = yaml.safe_load((RUN / "config.yaml").read_text())
extra = cfg["policy"]["extra"]  # the run's own box and view size (its fill is top_down_view's default, 2)
lo, hi, size = torch.tensor(extra["pm_box_lo"]), torch.tensor(extra["pm_box_hi"]), extra["pm_view_size"]
env = FreeViewEnv("pick_cube", image_size=cfg["policy"]["image_size"], view_space="wide")
(x0, y0), cell = top_down_cells(lo, hi, size)
out = []
for r in rows:
    obs, _ = env.reset(r["seed"])
    seen, cube = [], []
    for _ in range(40):
        depth = torch.as_tensor(depth_from_mm(obs["depth"]))[None, None]
        xyz, ok = point_map(depth, torch.as_tensor(obs["intrinsics"])[None], torch.as_tensor(obs["calib"])[None])
        rgb = torch.as_tensor(obs["rgb"]).permute(2, 0, 1)[None].float()
        _, vxyz, vok = top_down_view(rgb, xyz, ok, lo, hi, size)
        p = env.task.key_points(env.scene)["cube"].position
        rr, cc = int((x0 - p[0]) / cell), int((y0 - p[1]) / cell)
        win = vok[0, 0, max(rr - 1, 0) : rr + 2, max(cc - 1, 0) : cc + 2]
        z = vxyz[0, 2, max(rr - 1, 0) : rr + 2, max(cc - 1, 0) : cc + 2]
        seen.append(float(win.float().mean()))
        cube.append(float(((z > p[2] - 0.03) & (z < p[2] + 0.03) & win).float().mean()))
        obs, *_ = env.step(env.expert.act(obs))
    cam = r["camera"]
    steep_right = cam["elevation_deg"] > 55 and cam["azimuth_deg"] < 0
    out.append({"seed": r["seed"], "success": r["success"], "steep_right": steep_right, "seen": seen, "cube": cube})
for group in (True, False):
    for won in (True, False):
        s = [o for o in out if o["steep_right"] == group and o["success"] == won]
        if s:
            curve = np.round(np.mean([o["cube"] for o in s], axis=0)[0:16:2], 2)
            name = "steep_right" if group else "elsewhere"
            print(f"{name:12s} {'won' if won else 'failed':6s} n={len(s):2d} seen {np.mean([o['seen'] for o in s]):.2f} "
                  f"cube shown, steps 0-14 by 2: {curve}")
(HERE / "cube_in_view.json").write_text(json.dumps(out, indent=1))
