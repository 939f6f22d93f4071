"""Plan Path (paper A.1 f): move the gripper from the left to the right through the gaps
between obstacles, without touching them.

Two rows of red walls cross the table at y = -0.15 and y = +0.15 (base frame); each row has one
gap, at a new place along x every episode, and the two gaps never line up. The walls are
taller than the gripper's path, so the hand has to go through the gaps: start on the left
(negative y), through the first gap, along the corridor between the rows, through the second
gap, to the green goal disc on the right. Touching a wall with any part of the robot fails.
"""

from __future__ import annotations

import numpy as np

from anyview.sim.camera import Box, ViewSpace
from anyview.sim.expert import GRIPPER_CLOSED, Waypoint, WaypointExpert, start_state
from anyview.sim.scene import Scene
from anyview.sim.tasks import register
from anyview.sim.tasks.base import KeyPoint, Task
from anyview.sim.tasks.common import (
    BASE_IN_WORLD,
    TABLE_TOP_Z,
    add_fixture,
    base_to_world,
    down,
    front_view,
    geoms_of,
    in_contact,
    paper_view,
    robot_geoms,
    y_ablation_spaces,
)

ROW_Y = (-0.15, 0.15)
WALL_HALF = (0.13, 0.01, 0.06)  # a wall segment's half-extents: along x, thickness, height
GAP_HALF = 0.06  # the hand is 6.4 cm across its narrow side
GAP_X = (0.48, 0.64)  # range of the gap centres; keeps every segment on the table
MIN_GAP_SHIFT = 0.06  # the two gaps are at least this far apart along x: no straight line through
SIDE_Y = 0.31  # start and goal lines: the 21 cm long hand clear of the rows
GOAL_X = (0.45, 0.62)
GOAL_RADIUS = 0.04
PATH_Z = TABLE_TOP_Z + 0.045  # tool point; the hand then reaches 7-17 cm above the table
WALL_RGBA = "0.85 0.10 0.10 1"
GOAL_RGBA = "0.10 0.70 0.20 1"
SEGMENTS = tuple(f"plan_path_wall_{r}{s}" for r in (0, 1) for s in ("near", "far"))
GOAL = "plan_path_goal"


def _segment_mjcf(name: str) -> str:
    lx, ly, lz = WALL_HALF
    # One geom in robosuite's visual group that also collides; reset() moves the body.
    return (
        f'<body name="{name}" pos="{base_to_world((0.5, 0.0, TABLE_TOP_Z + lz))}">'
        f'<geom name="{name}_geom" type="box" size="{lx} {ly} {lz}" rgba="{WALL_RGBA}" group="1"/></body>'
    )


def _goal_mjcf() -> str:
    return (
        f'<body name="{GOAL}" pos="{base_to_world((0.5, SIDE_Y, TABLE_TOP_Z + 0.001))}">'
        f'<geom name="{GOAL}_geom" type="cylinder" size="{GOAL_RADIUS} 0.001" rgba="{GOAL_RGBA}" '
        'group="1" contype="0" conaffinity="0"/></body>'
    )


@register
class PlanPath(Task):
    name = "plan_path"
    description = "move the gripper from left to right through the gaps between the red walls to the green disc"
    failure_every_substep = True  # touching a wall at all is the failure
    stable_spread = 0.5  # the two gaps must stay MIN_GAP_SHIFT apart
    max_steps = 120
    workspace = Box(lo=(0.3, -0.36, TABLE_TOP_Z), hi=(0.8, 0.36, 0.12))
    # The expert's key points over episodes 0-59 (benchmarks/framing.py's), 2 cm added: `wide` kept
    # them in frame for only 82.5% of its cameras without it.
    wide_must_see = Box(lo=(0.27, -0.34, TABLE_TOP_Z), hi=(0.85, 0.345, 0.135))

    def view_spaces(self) -> dict[str, ViewSpace]:
        target = (0.55, 0.0, -0.05)
        paper = paper_view(
            (Box(lo=(1.0, -2.0, 1.8), hi=(2.5, 0.5, 3.0)),), target, (22.0, 26.0), jitter=(0.04, 0.04, 0.02)
        )
        return {
            # fovy: the narrowest measured by benchmarks/framing.py (45-50 deg scaled by 0.85) that
            # keeps the gripper and goal in the image over whole expert episodes (29 of 30 seeds).
            "default": front_view(
                target, box=Box(lo=(1.3, -0.8, 0.4), hi=(1.8, 0.8, 0.9)), fovy=(38.25, 42.5), jitter=(0.04, 0.04, 0.02)
            ),
            "paper": paper,
            **y_ablation_spaces(paper),
        }

    def build(self, arena) -> list:
        for name in SEGMENTS:
            add_fixture(arena, _segment_mjcf(name))
        add_fixture(arena, _goal_mjcf())
        return []

    def _place(self, scene: Scene, body: str, pos_base) -> None:
        # fixtures hang off the world body, so body_pos is in the world frame
        scene.model.body_pos[scene.model.body(body).id] = np.add(pos_base, BASE_IN_WORLD)

    def reset(self, scene: Scene, rng: np.random.Generator) -> None:
        while True:
            gaps = rng.uniform(*GAP_X, size=2)
            if abs(gaps[0] - gaps[1]) >= MIN_GAP_SHIFT:
                break
        self.gaps = gaps
        for row, (gx, y) in enumerate(zip(gaps, ROW_Y)):
            off = GAP_HALF + WALL_HALF[0]
            self._place(scene, SEGMENTS[2 * row], (gx - off, y, TABLE_TOP_Z + WALL_HALF[2]))
            self._place(scene, SEGMENTS[2 * row + 1], (gx + off, y, TABLE_TOP_Z + WALL_HALF[2]))
        self.start_x = rng.uniform(*GOAL_X)
        self.goal = np.array([rng.uniform(*GOAL_X), SIDE_Y, TABLE_TOP_Z])
        self._place(scene, GOAL, self.goal + [0, 0, 0.001])
        scene.forward()

    def wall_geoms(self, scene: Scene) -> set[int]:
        return set().union(*(geoms_of(scene, s) for s in SEGMENTS))

    def success(self, scene: Scene) -> bool:
        p = scene.eef_pose()[:3, 3]
        near = np.linalg.norm(p[:2] - self.goal[:2]) < GOAL_RADIUS
        low = p[2] < TABLE_TOP_Z + 2 * WALL_HALF[2]
        return bool(near and low and not self.failure(scene))

    def failure(self, scene: Scene) -> bool:
        return in_contact(scene, robot_geoms(scene), self.wall_geoms(scene))

    def key_points(self, scene: Scene) -> dict[str, KeyPoint]:
        gripper = scene.env.robots[0].gripper["right"]
        out = {
            "gripper": KeyPoint(scene.eef_pose()[:3, 3], (gripper.root_body,)),
            "goal": KeyPoint(scene.body_pos(GOAL), (GOAL,)),
        }
        for s in SEGMENTS:
            out[s.removeprefix("plan_path_")] = KeyPoint(scene.body_pos(s), (s,))
        return out

    def expert(self, scene: Scene, rng: np.random.Generator) -> WaypointExpert:
        q = down(0.0)  # fingers along y: the hand's narrow side goes through the gaps
        g1, g2 = self.gaps
        high = TABLE_TOP_Z + 2 * WALL_HALF[2] + 0.09  # over the walls, fingertips 8 cm clear

        def wp(x, y, z=PATH_Z, hold=1):
            return Waypoint(np.array([x, y, z]), q, GRIPPER_CLOSED, hold)

        return WaypointExpert(
            start_state(scene),
            [
                wp(self.start_x, -SIDE_Y, high, 0),
                wp(self.start_x, -SIDE_Y, PATH_Z, 2),  # the start region
                wp(g1, -SIDE_Y),
                wp(g1, 0.0),  # through the first gap into the corridor
                wp(g2, 0.0),
                wp(g2, SIDE_Y),  # through the second gap
                wp(self.goal[0], SIDE_Y, PATH_Z, 10),
            ],
        )
