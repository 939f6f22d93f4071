"""The routine on the three pull_drawer development cameras (seeds 100002, 100017, 100039) whose
fit refused, the robot's mesh drawn through the TRUE camera:

    MUJOCO_GL=egl python docs/results/markerless/pull_drawer_misses_picture.py
"""

import imageio.v3 as iio
import numpy as np

from anyview.markerless import RobotMesh, draw_estimate, tile_grid
from anyview.sim.calibration_routine import routine_frames
from anyview.sim.env import FreeViewEnv

env = FreeViewEnv("pull_drawer", image_size=64)
robot = RobotMesh.from_scene(env.scene)
tiles = []
for seed in (100002, 100017, 100039):
    obs, _ = env.reset(seed)
    truth = obs["extrinsics"].astype(np.float64)
    tiles.append(draw_estimate(obs["rgb"], obs["joints"], truth, obs["intrinsics"], robot, caption=str(seed)))
    tiles += [draw_estimate(f.rgb, f.joints, truth, obs["intrinsics"], robot) for f in routine_frames(env, 5)]
iio.imwrite("docs/results/markerless/pull_drawer_dev_misses.png", tile_grid(tiles, cols=6))
