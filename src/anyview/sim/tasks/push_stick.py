"""Push Stick (paper A.1 d): push a blue stick through a passage between two red walls
without touching them.

The passage runs along the base x axis (away from the robot). The stick lies in line with it,
a little before the entrance; the gripper, fingers closed, comes down behind the stick and
pushes it along the passage until its centre is past the exit. Any touch of a wall, by the
stick or by the robot, ends the episode as a failure.
"""

from __future__ import annotations

import numpy as np
from robosuite.models.objects import BoxObject

from anyview.sim.camera import Box, ViewSpace
from anyview.sim.expert import GRIPPER_CLOSED, start_state
from anyview.sim.scene import Scene
from anyview.sim.tasks import register
from anyview.sim.tasks.base import Expert, KeyPoint, Task
from anyview.sim.tasks.common import (
    BASE_IN_WORLD,
    TABLE_TOP_Z,
    add_fixture,
    base_to_world,
    body_yaw,
    down,
    front_view,
    geoms_of,
    in_contact,
    paper_view,
    robot_geoms,
    y_ablation_spaces,
    yaw_quat,
)

STICK_HALF = (0.06, 0.01, 0.01)
PASSAGE_X = 0.58  # nominal centre of the passage
PASSAGE_HALF_LEN = 0.06
GAP_HALF = 0.04  # half the free width between the walls
WALL_HALF = (PASSAGE_HALF_LEN, 0.0075, 0.015)  # a wall's half-extents: length, thickness, height
WALL_RGBA = "0.85 0.10 0.10 1"
STICK_RGBA = (0.10, 0.25, 0.85, 1)
EXIT_MARGIN = 0.02  # success: the stick's centre this far beyond the exit
WALLS = ("push_stick_wall_left", "push_stick_wall_right")


def _wall_mjcf(name: str, y: float) -> str:
    lx, ly, lz = WALL_HALF
    # One geom in robosuite's visual group that also collides: it must be seen and touched.
    return (
        f'<body name="{name}" pos="{base_to_world((PASSAGE_X, y, TABLE_TOP_Z + lz))}">'
        f'<geom name="{name}_geom" type="box" size="{lx} {ly} {lz}" rgba="{WALL_RGBA}" group="1" '
        'friction="1 0.005 0.0001"/></body>'
    )


class StickPusher(Expert):
    """Closed loop: pushes the stick's rear end along the passage axis and steers sideways
    so the push line passes the stick's centre (a stick pushed end-on turns away otherwise)."""

    def __init__(self, task: PushStick, scene: Scene, speed: float = 0.012, gain: float = 0.5, k_axis: float = 2.0):
        self.task, self.scene, self.speed = task, scene, speed
        self.gain, self.k_axis = gain, k_axis
        self.start = start_state(scene)
        self.q = down(0.0)
        self.phase = 0
        self.settle = 0
        self.line_y = None
        self.target = self.start[:3].copy()
        self.t = 0

    def _stick(self):
        p = self.scene.body_pos(self.task.stick.root_body)
        yaw = body_yaw(self.scene, self.task.stick.root_body)
        return p, yaw

    def _move(self, goal: np.ndarray, speed: float) -> bool:
        d = goal - self.target
        n = np.linalg.norm(d)
        if n <= speed:
            self.target = goal.copy()
            return True
        self.target = self.target + d / n * speed
        return False

    def act(self, obs: dict) -> np.ndarray:
        self.t += 1
        s, yaw = self._stick()
        pz = TABLE_TOP_Z + 0.018  # fingertips 6 mm above the table, hand clear of the walls
        behind = s[0] - STICK_HALF[0] - 0.03
        if self.phase == 0:  # above the point behind the stick
            if self._move(np.array([behind, s[1], TABLE_TOP_Z + 0.09]), 0.03):
                self.phase = 1
        elif self.phase == 1:  # down behind it, then wait for the arm to settle there
            if self._move(np.array([behind, s[1], pz]), 0.02):
                self.settle += 1
                if self.settle > 3:
                    self.phase = 2
        else:  # push: aim at the stick's rear end, steer back towards the passage axis
            # Pushing +x at a contact on the +y side of the centre turns the stick clockwise:
            # aim to the side that turns it towards a heading back onto the passage axis.
            # The push line stays where the push began: following the stick's own y would
            # let the finger's friction drag stick and finger sideways together.
            if self.line_y is None:
                self.line_y = s[1]
            heading = -self.k_axis * (s[1] - self.task.passage_y)
            y = self.line_y + self.gain * STICK_HALF[0] * (np.sin(yaw) - heading)
            # no further than needed: the stick's centre is then well past the exit
            x = min(self.target[0] + self.speed, self.task.passage_x + PASSAGE_HALF_LEN)
            self.target = np.array([x, y, pz])
        return np.concatenate([self.target, self.q, GRIPPER_CLOSED])


@register
class PushStick(Task):
    name = "push_stick"
    description = "push the blue stick through the passage between the red walls without touching them"
    failure_every_substep = True  # touching a wall at all is the failure
    max_steps = 100
    workspace = Box(lo=(0.3, -0.2, TABLE_TOP_Z), hi=(0.75, 0.2, 0.12))

    def view_spaces(self) -> dict[str, ViewSpace]:
        target = (0.53, 0.0, -0.05)
        paper = paper_view(
            (Box(lo=(0.5, -2.0, 2.0), hi=(2.0, 1.0, 4.0)),), target, (16.0, 22.0), jitter=(0.04, 0.04, 0.02)
        )
        return {
            # fovy: the narrowest measured by benchmarks/framing.py (45-50 deg scaled by 0.55) that
            # keeps the gripper, stick and walls in the image over whole expert episodes (30 of 30).
            "default": front_view(
                target, box=Box(lo=(1.2, -0.8, 0.3), hi=(1.7, 0.8, 0.8)), fovy=(24.75, 27.5), jitter=(0.04, 0.04, 0.02)
            ),
            "paper": paper,
            **y_ablation_spaces(paper),
        }

    def build(self, arena) -> list:
        off = GAP_HALF + WALL_HALF[1]
        add_fixture(arena, _wall_mjcf(WALLS[0], -off))
        add_fixture(arena, _wall_mjcf(WALLS[1], off))
        self.stick = BoxObject(name="push_stick_stick", size=list(STICK_HALF), rgba=STICK_RGBA, density=400)
        return [self.stick]

    def reset(self, scene: Scene, rng: np.random.Generator) -> None:
        self.passage_x = PASSAGE_X + rng.uniform(-0.02, 0.02)
        self.passage_y = rng.uniform(-0.06, 0.06)
        off = GAP_HALF + WALL_HALF[1]
        for name, side in zip(WALLS, (-1, 1)):
            # fixtures hang off the world body, so body_pos is in the world frame
            pos = np.add((self.passage_x, self.passage_y + side * off, TABLE_TOP_Z + WALL_HALF[2]), BASE_IN_WORLD)
            scene.model.body_pos[scene.model.body(name).id] = pos
        entrance = self.passage_x - PASSAGE_HALF_LEN
        x = entrance - rng.uniform(0.02, 0.05) - STICK_HALF[0]
        y = self.passage_y + rng.uniform(-0.012, 0.012)
        yaw = rng.uniform(-0.05, 0.05)
        scene.set_free_body(self.stick.joints[0], np.array([x, y, TABLE_TOP_Z + STICK_HALF[2] + 5e-4]), yaw_quat(yaw))
        scene.forward()

    def stick_pos(self, scene: Scene) -> np.ndarray:
        return scene.body_pos(self.stick.root_body)

    def wall_geoms(self, scene: Scene) -> set[int]:
        return geoms_of(scene, WALLS[0]) | geoms_of(scene, WALLS[1])

    def success(self, scene: Scene) -> bool:
        p = self.stick_pos(scene)
        exit_x = self.passage_x + PASSAGE_HALF_LEN
        inside = abs(p[1] - self.passage_y) < GAP_HALF
        on_table = p[2] < TABLE_TOP_Z + 2 * STICK_HALF[2]
        return bool(p[0] > exit_x + EXIT_MARGIN and inside and on_table and not self.failure(scene))

    def failure(self, scene: Scene) -> bool:
        walls = self.wall_geoms(scene)
        movers = geoms_of(scene, self.stick.root_body) | robot_geoms(scene)
        return in_contact(scene, walls, movers)

    def key_points(self, scene: Scene) -> dict[str, KeyPoint]:
        gripper = scene.env.robots[0].gripper["right"]
        out = {
            "stick": KeyPoint(self.stick_pos(scene), (self.stick.root_body,)),
            "gripper": KeyPoint(scene.eef_pose()[:3, 3], (gripper.root_body,)),
        }
        for w in WALLS:
            out[w.removeprefix("push_stick_")] = KeyPoint(scene.body_pos(w), (w,))
        return out

    def expert(self, scene: Scene, rng: np.random.Generator) -> Expert:
        return StickPusher(self, scene)
