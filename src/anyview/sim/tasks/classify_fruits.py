"""Classify Fruits (paper A.1 c): put the apple, the lemon and the plum into their boxes.

Three open boxes stand along the far edge of the table, each tinted like its fruit; the
fruits lie at random, non-overlapping places in front of them. The policy has to tell the
fruits apart (colour and shape) and sort all three.
"""

from __future__ import annotations

import numpy as np
from robosuite.models.objects import BallObject, CapsuleObject

from anyview import geometry as geo
from anyview.sim.camera import Box, ViewSpace
from anyview.sim.expert import GRIPPER_CLOSED, GRIPPER_OPEN, Waypoint, WaypointExpert, start_state
from anyview.sim.scene import Scene
from anyview.sim.tasks import register
from anyview.sim.tasks.base import KeyPoint, Task
from anyview.sim.tasks.common import (
    TABLE_TOP_Z,
    add_fixture,
    base_to_world,
    down,
    front_view,
    geoms_of,
    grasp_yaw,
    in_contact,
    paper_view,
    robot_geoms,
    y_ablation_spaces,
    yaw_quat,
)

BIN_X = 0.74
BIN_YS = {"apple": -0.15, "lemon": 0.0, "plum": 0.15}
BIN_INNER = 0.05  # half-width of a box's floor
BIN_WALL = (0.006, 0.03)  # half-thickness, half-height
FRUIT_COLOURS = {"apple": (0.80, 0.08, 0.08, 1), "lemon": (0.97, 0.86, 0.15, 1), "plum": (0.42, 0.12, 0.50, 1)}
APPLE_R, PLUM_R, LEMON_R, LEMON_HALF = 0.028, 0.022, 0.021, 0.016
LAY_DOWN = geo.quat_from_rotvec([0.0, np.pi / 2, 0.0])  # a capsule's axis from z onto x


def _bin_mjcf(name: str, y: float) -> str:
    t, h = BIN_WALL
    r, g, b, _ = FRUIT_COLOURS[name]
    wall = f'rgba="{0.5 + 0.5 * r:.2f} {0.5 + 0.5 * g:.2f} {0.5 + 0.5 * b:.2f} 1"'
    floor = f'rgba="{r:.2f} {g:.2f} {b:.2f} 1"'
    s = BIN_INNER + t
    parts = [
        f'<geom name="cf_{name}_floor" type="box" size="{s:.3f} {s:.3f} 0.003" pos="0 0 0.003" {floor}/>',
        f'<geom name="cf_{name}_wx0" type="box" size="{t} {s:.3f} {h}" pos="{-s:.3f} 0 {h}" {wall}/>',
        f'<geom name="cf_{name}_wx1" type="box" size="{t} {s:.3f} {h}" pos="{s:.3f} 0 {h}" {wall}/>',
        f'<geom name="cf_{name}_wy0" type="box" size="{s:.3f} {t} {h}" pos="0 {-s:.3f} {h}" {wall}/>',
        f'<geom name="cf_{name}_wy1" type="box" size="{s:.3f} {t} {h}" pos="0 {s:.3f} {h}" {wall}/>',
    ]
    return f'<body name="cf_bin_{name}" pos="{base_to_world((BIN_X, y, TABLE_TOP_Z))}">{"".join(parts)}</body>'


@register
class ClassifyFruits(Task):
    name = "classify_fruits"
    description = "put the apple, the lemon and the plum into the boxes of their colour"
    stable_spread = 0.6  # three fruits 9 cm apart must still fit
    max_steps = 180
    workspace = Box(lo=(0.35, -0.3, TABLE_TOP_Z), hi=(0.82, 0.3, 0.2))
    # The expert's key points over episodes 0-59 (benchmarks/framing.py's), 2 cm added: `wide` kept
    # them in frame for only 87.5% of its cameras without it.
    wide_must_see = Box(lo=(0.38, -0.245, TABLE_TOP_Z), hi=(0.79, 0.24, 0.135))
    order = ("apple", "lemon", "plum")

    def view_spaces(self) -> dict[str, ViewSpace]:
        target = (0.6, 0.0, -0.02)
        paper = paper_view(
            (Box(lo=(1.5, -1.0, 1.5), hi=(2.2, 1.0, 2.0)),), target, (22.0, 26.0), jitter=(0.04, 0.04, 0.02)
        )
        return {
            # fovy: the narrowest measured by benchmarks/framing.py (45-50 deg scaled by 0.75) that
            # keeps the gripper and fruits in the image over whole expert episodes (30 of 30 seeds).
            "default": front_view(
                target, box=Box(lo=(1.25, -0.7, 0.35), hi=(1.7, 0.7, 0.8)), fovy=(33.75, 37.5), jitter=(0.04, 0.04, 0.02)
            ),
            "paper": paper,
            **y_ablation_spaces(paper),
        }

    def build(self, arena) -> list:
        for name, y in BIN_YS.items():
            add_fixture(arena, _bin_mjcf(name, y))
        fr = [1.2, 0.01, 0.002]  # some rolling resistance: fruit is not a billiard ball
        self.fruits = {
            "apple": BallObject(name="apple", size=[APPLE_R], rgba=FRUIT_COLOURS["apple"], density=600, friction=fr),
            "lemon": CapsuleObject(
                name="lemon", size=[LEMON_R, LEMON_HALF], rgba=FRUIT_COLOURS["lemon"], density=600, friction=fr
            ),
            "plum": BallObject(name="plum", size=[PLUM_R], rgba=FRUIT_COLOURS["plum"], density=600, friction=fr),
        }
        return list(self.fruits.values())

    def reset(self, scene: Scene, rng: np.random.Generator) -> None:
        spots: list[np.ndarray] = []
        while len(spots) < 3:  # rejection sampling: fruits at least 9 cm apart
            p = np.array([rng.uniform(0.42, 0.6), rng.uniform(-0.22, 0.22)])
            if all(np.linalg.norm(p - q) > 0.09 for q in spots):
                spots.append(p)
        order = rng.permutation(3)
        for (name, obj), k in zip(self.fruits.items(), order):
            x, y = spots[k]
            if name == "lemon":
                quat = geo.quat_mul(yaw_quat(rng.uniform(-np.pi, np.pi)), LAY_DOWN)
                z = TABLE_TOP_Z + LEMON_R
            else:
                quat = yaw_quat(rng.uniform(-np.pi, np.pi))
                z = TABLE_TOP_Z + (APPLE_R if name == "apple" else PLUM_R)
            scene.set_free_body(obj.joints[0], np.array([x, y, z + 5e-4]), quat)

    def fruit_pos(self, scene: Scene, name: str) -> np.ndarray:
        return scene.body_pos(self.fruits[name].root_body)

    def in_its_box(self, scene: Scene, name: str) -> bool:
        p = self.fruit_pos(scene, name)
        dx, dy = abs(p[0] - BIN_X), abs(p[1] - BIN_YS[name])
        return bool(dx < BIN_INNER and dy < BIN_INNER and p[2] < TABLE_TOP_Z + 2 * BIN_WALL[1])

    def subgoals(self, scene: Scene) -> dict[str, bool]:
        return {f"{n}_in_its_box": self.in_its_box(scene, n) for n in self.fruits}

    def success(self, scene: Scene) -> bool:
        if not all(self.in_its_box(scene, n) for n in self.fruits):
            return False
        # released: the gripper touches none of them any more
        fruit_geoms = set().union(*(geoms_of(scene, o.root_body) for o in self.fruits.values()))
        return not in_contact(scene, fruit_geoms, robot_geoms(scene))

    def key_points(self, scene: Scene) -> dict[str, KeyPoint]:
        gripper = scene.env.robots[0].gripper["right"]
        pts = {n: KeyPoint(self.fruit_pos(scene, n), (o.root_body,)) for n, o in self.fruits.items()}
        for n, y in BIN_YS.items():
            pts[f"box_{n}"] = KeyPoint(np.array([BIN_X, y, TABLE_TOP_Z + 0.01]), (f"cf_bin_{n}",))
        pts["gripper"] = KeyPoint(scene.eef_pose()[:3, 3], (gripper.root_body,))
        return pts

    def expert(self, scene: Scene, rng: np.random.Generator) -> WaypointExpert:
        wps: list[Waypoint] = []
        carry_z = TABLE_TOP_Z + 2 * BIN_WALL[1] + 0.10  # fruit clears the box walls
        for name in self.order:
            p = self.fruit_pos(scene, name)
            if name == "lemon":  # grasp across the capsule, fingers perpendicular to its axis
                axis = scene.body_pose(self.fruits[name].root_body)[:3, 2]
                q = down(grasp_yaw(float(np.arctan2(axis[1], axis[0])), np.pi))
            else:  # a sphere looks the same from every yaw
                q = down(0.0)
            grasp = p + [0, 0, 0.002]
            above_bin = np.array([BIN_X, BIN_YS[name], carry_z])
            wps += [
                Waypoint(grasp + [0, 0, 0.12], q, GRIPPER_OPEN, settle=0.012),
                Waypoint(grasp, q, GRIPPER_OPEN, hold=3),  # let the OSC settle: it lags ~1-2 cm
                Waypoint(grasp, q, GRIPPER_CLOSED, hold=4),
                Waypoint(grasp + [0, 0, 0.13], q, GRIPPER_CLOSED),
                Waypoint(above_bin, down(0.0), GRIPPER_CLOSED),
                Waypoint(above_bin - [0, 0, 0.06], down(0.0), GRIPPER_CLOSED),
                Waypoint(above_bin - [0, 0, 0.06], down(0.0), GRIPPER_OPEN, hold=3),
                Waypoint(above_bin, down(0.0), GRIPPER_OPEN),
            ]
        return WaypointExpert(start_state(scene), wps, speed=0.035, max_wait=6)
