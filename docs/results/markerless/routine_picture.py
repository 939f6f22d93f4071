"""The calibration routine's picture: for 4 pick_cube development cameras (seeds 100000+), the
episode's first frame and the routine's 5 poses, each with the robot's mesh points drawn through
the estimate fitted to the 5 routine frames (on the robot when it is right).

    MUJOCO_GL=egl python docs/results/markerless/routine_picture.py
"""

import imageio.v3 as iio
import numpy as np

from anyview.markerless import Frame, RobotMesh, draw_estimate, fit_episode, tile_grid
from anyview.policies.calib_est.modeling import calib_errors
from anyview.sim.calibration_routine import routine_frames
from anyview.sim.env import FreeViewEnv

env = FreeViewEnv("pick_cube", image_size=64)
robot = RobotMesh.from_scene(env.scene)
tiles = []
for seed in range(100000, 100004):
    obs, _ = env.reset(seed)
    shown = routine_frames(env, 5)
    r, _ = fit_episode([Frame(f.depth, f.joints, i) for i, f in enumerate(shown)], obs["intrinsics"], robot)
    e = calib_errors(np.asarray(r.calib), obs["calib"].astype(np.float64))
    tiles.append(draw_estimate(obs["rgb"], obs["joints"], r.extrinsics, obs["intrinsics"], robot,
                               caption=f"{seed} start {e['centre_mm']:.1f}mm"))  # fmt: skip
    tiles += [draw_estimate(f.rgb, f.joints, r.extrinsics, obs["intrinsics"], robot, caption=f"pose {i}") for i, f in enumerate(shown)]
iio.imwrite("docs/results/markerless/routine.png", tile_grid(tiles, cols=6))
