"""The simple scene: a table and a red cube to lift. It exists so the simulator, the dataset and
the policies run end to end with the smallest possible task."""

from __future__ import annotations

import numpy as np
from robosuite.models.objects import BoxObject

from anyview.sim.camera import Box, ViewSpace
from anyview.sim.expert import GRIPPER_CLOSED, GRIPPER_OPEN, Waypoint, WaypointExpert, start_state
from anyview.sim.scene import Scene
from anyview.sim.tasks import register
from anyview.sim.tasks.base import KeyPoint, Task
from anyview.sim.tasks.common import (
    TABLE_CENTER_X,
    TABLE_TOP_Z,
    body_yaw,
    down,
    front_view,
    grasp_yaw,
    paper_view,
    yaw_quat,
)

CUBE_HALF = 0.02


class CubeTask(Task):
    """A cube on the table to grasp and lift; subclasses choose colours and placement."""

    workspace = Box(lo=(0.3, -0.3, TABLE_TOP_Z), hi=(0.8, 0.3, 0.25))
    place_x = (-0.12, 0.12)  # offsets from the table centre
    place_y = (-0.15, 0.15)
    lift = 0.04  # success: the cube's bottom this far above the table

    def build(self, arena) -> list:
        self.cube = BoxObject(name="cube", size=[CUBE_HALF] * 3, rgba=[0.85, 0.1, 0.1, 1.0], density=500)
        return [self.cube]

    def reset(self, scene: Scene, rng: np.random.Generator) -> None:
        x = TABLE_CENTER_X + rng.uniform(*self.place_x)
        y = rng.uniform(*self.place_y)
        yaw = rng.uniform(-np.pi / 4, np.pi / 4)
        scene.set_free_body(self.cube.joints[0], np.array([x, y, TABLE_TOP_Z + CUBE_HALF + 1e-3]), yaw_quat(yaw))

    def cube_pos(self, scene: Scene) -> np.ndarray:
        return scene.body_pos(self.cube.root_body)

    def success(self, scene: Scene) -> bool:
        return bool(self.cube_pos(scene)[2] > TABLE_TOP_Z + CUBE_HALF + self.lift)

    def key_points(self, scene: Scene) -> dict[str, KeyPoint]:
        gripper = scene.env.robots[0].gripper["right"]
        return {
            "cube": KeyPoint(self.cube_pos(scene), (self.cube.root_body,)),
            "gripper": KeyPoint(scene.eef_pose()[:3, 3], (gripper.root_body,)),
        }

    def expert(self, scene: Scene, rng: np.random.Generator) -> WaypointExpert:
        c = self.cube_pos(scene)
        q = down(grasp_yaw(body_yaw(scene, self.cube.root_body)))
        return WaypointExpert(
            start_state(scene),
            [
                Waypoint(c + [0, 0, 0.10], q, GRIPPER_OPEN),
                Waypoint(c + [0, 0, 0.0], q, GRIPPER_OPEN, hold=2),
                Waypoint(c + [0, 0, 0.0], q, GRIPPER_CLOSED, hold=4),
                Waypoint(c + [0, 0, self.lift + 0.11], q, GRIPPER_CLOSED, hold=10),
            ],
        )


@register
class LiftCube(CubeTask):
    name = "lift_cube"
    description = "simple scene: lift a red cube off the table (a smoke test for the simulator)"
    max_steps = 60

    def view_spaces(self) -> dict[str, ViewSpace]:
        target = (0.5, 0.0, 0.03)  # between the cube area and the gripper's home
        return {
            "default": front_view(target, fovy=(42.0, 48.0)),
            "paper": paper_view((Box(lo=(1.8, -1.0, 2.0), hi=(2.5, 1.0, 3.0)),), target, (20.0, 24.0)),
        }
