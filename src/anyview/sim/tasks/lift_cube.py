"""The simple scene: a table and a red cube to lift. It exists so the simulator, the dataset and
the policies run end to end; the paper's eight tasks build on the same pieces."""

from __future__ import annotations

import numpy as np
from robosuite.models.objects import BoxObject

from anyview import geometry as geo
from anyview.sim.camera import Box, ViewSpace
from anyview.sim.expert import GRIPPER_CLOSED, GRIPPER_OPEN, Waypoint, WaypointExpert
from anyview.sim.scene import Scene
from anyview.sim.tasks import register
from anyview.sim.tasks.base import KeyPoint, Task

# Base-frame landmarks. robosuite puts the Panda's base 0.56 m behind the centre of a 0.8 m
# table, 0.112 m above its top.
TABLE_CENTER_X = 0.56
TABLE_TOP_Z = -0.112
CUBE_HALF = 0.02


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


@register
class LiftCube(Task):
    name = "lift_cube"
    description = "simple scene: lift a red cube off the table (a smoke test for the simulator)"
    max_steps = 60
    workspace = Box(lo=(0.3, -0.3, TABLE_TOP_Z), hi=(0.8, 0.3, 0.25))

    def view_spaces(self) -> dict[str, ViewSpace]:
        target = (0.5, 0.0, 0.03)  # between the cube area and the gripper's home
        return {
            "default": ViewSpace(
                name="default",
                boxes=(Box(lo=(1.2, -0.8, 0.3), hi=(1.7, 0.8, 0.8)),),
                target=target,
                target_jitter=(0.05, 0.05, 0.03),
                fovy=(42.0, 48.0),
                description="in front of the table, 0.8-1.4 m from the workspace",
            ),
            "paper": ViewSpace(
                name="paper",
                boxes=(Box(lo=(1.8, -1.0, 2.0), hi=(2.5, 1.0, 3.0)),),
                target=target,
                target_jitter=(0.05, 0.05, 0.03),
                fovy=(20.0, 24.0),
                description="the paper's pick-cube box (x 1.8-2.5, |y|<1, z 2-3), narrower lens",
            ),
        }

    def build(self, arena) -> list:
        self.cube = BoxObject(name="cube", size=[CUBE_HALF] * 3, rgba=[0.85, 0.1, 0.1, 1.0], density=500)
        return [self.cube]

    def reset(self, scene: Scene, rng: np.random.Generator) -> None:
        x = TABLE_CENTER_X + rng.uniform(-0.12, 0.12)
        y = rng.uniform(-0.15, 0.15)
        yaw = rng.uniform(-np.pi / 4, np.pi / 4)
        scene.set_free_body(self.cube.joints[0], np.array([x, y, TABLE_TOP_Z + CUBE_HALF + 1e-3]), yaw_quat(yaw))

    def cube_pose(self, scene: Scene) -> np.ndarray:
        return scene.body_pose(self.cube.root_body)

    def success(self, scene: Scene) -> bool:
        return bool(self.cube_pose(scene)[2, 3] > TABLE_TOP_Z + CUBE_HALF + 0.04)

    def key_points(self, scene: Scene) -> dict[str, KeyPoint]:
        gripper = scene.env.robots[0].gripper["right"]
        return {
            "cube": KeyPoint(self.cube_pose(scene)[:3, 3], (self.cube.root_body,)),
            "gripper": KeyPoint(scene.eef_pose()[:3, 3], (gripper.root_body,)),
        }

    def expert(self, scene: Scene, rng: np.random.Generator) -> WaypointExpert:
        eef = scene.eef_pose()
        start = np.concatenate([eef[:3, 3], geo.mat_to_quat(eef[:3, :3]), scene.finger_qpos()])
        cube = self.cube_pose(scene)
        # The cube looks the same every 90 deg: turn the gripper by the smallest such yaw.
        cube_yaw = np.arctan2(cube[1, 0], cube[0, 0])
        yaw = (cube_yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4
        down = geo.quat_mul(yaw_quat(yaw), start[3:7])
        c = cube[:3, 3]
        return WaypointExpert(
            start,
            [
                Waypoint(c + [0, 0, 0.10], down, GRIPPER_OPEN),
                Waypoint(c + [0, 0, 0.0], down, GRIPPER_OPEN, hold=2),
                Waypoint(c + [0, 0, 0.0], down, GRIPPER_CLOSED, hold=4),
                Waypoint(c + [0, 0, 0.15], down, GRIPPER_CLOSED, hold=10),
            ],
        )
