"""Arrange Bottle (paper A.1 e): move the bottom-row bottle into the free slot of the top row."""

from __future__ import annotations

import numpy as np
from robosuite.models.objects import CompositeObject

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
    geoms_of,
    in_contact,
    paper_view,
    robot_geoms,
    yaw_quat,
)

N = "arrange_bottle"

# A bottle: a 5.6 cm body with a short neck. The neck is kept short because the Panda's hand
# sits 3.1 cm above its tool point: grasping the body just below the shoulder leaves the hand
# clear of the neck.
BODY_R, BODY_H = 0.028, 0.100
NECK_R, NECK_H = 0.014, 0.012
HALF_H = (BODY_H + NECK_H) / 2
GRASP_DZ = 0.032  # tool point above the bottle's centre when holding it
REST_Z = TABLE_TOP_Z + HALF_H  # centre height of a standing bottle

TOP_X = 0.64  # the top row (further from the robot) and its slots
SLOT_Y = (-0.12, 0.0, 0.12)
BOTTOM_X = 0.44
BOTTOM_DX = (-0.02, 0.02)
BOTTOM_Y = (-0.15, 0.15)

PLACE_TOL = 0.03  # success: within this of the slot centre (xy)
UPRIGHT_COS = np.cos(np.radians(10))  # standing: axis within 10 deg of vertical
FALLEN_COS = np.cos(np.radians(45))  # failure: a bottle has toppled

ROW_RGBA = (0.10, 0.55, 0.25, 1)
MOVER_RGBA = (0.10, 0.30, 0.85, 1)


class Bottle(CompositeObject):
    """Two coaxial cylinders, the body and the neck, centred on the bottle's mid-height."""

    def __init__(self, name: str, rgba):
        body_z = -HALF_H + BODY_H / 2
        neck_z = HALF_H - NECK_H / 2
        super().__init__(
            name=name,
            total_size=[BODY_R, BODY_R, HALF_H],
            geom_types=["cylinder", "cylinder"],
            geom_sizes=[[BODY_R, BODY_H / 2], [NECK_R, NECK_H / 2]],
            geom_locations=[[0, 0, body_z], [0, 0, neck_z]],
            geom_names=["body", "neck"],
            geom_rgbas=[list(rgba), list(rgba)],
            # Fingers closing along one axis pinch the bottle at two small pads; torsional
            # friction (condim 4) stops it swinging about that axis while carried.
            geom_frictions=[[1.2, 0.03, 0.0001]] * 2,
            geom_condims=[4, 4],
            density=300.0,
            locations_relative_to_center=True,
        )


def _slots_mjcf() -> str:
    # Visual-only discs mark where the top-row bottles stand; the empty one is the target.
    discs = "".join(
        f'<geom name="{N}_slot{i}" type="cylinder" pos="{base_to_world((TOP_X, y, TABLE_TOP_Z + 0.0006))}" '
        f'size="0.040 0.0006" rgba="0.95 0.85 0.10 1" contype="0" conaffinity="0" group="1"/>'
        for i, y in enumerate(SLOT_Y)
    )
    return f'<body name="{N}_slots">{discs}</body>'


def _tilt_cos(scene: Scene, body: str) -> float:
    return float(scene.body_pose(body)[2, 2])


@register
class ArrangeBottle(Task):
    name = N
    description = "move the bottom-row bottle upright into the free slot of the top row"
    max_steps = 100
    workspace = Box(lo=(0.3, -0.3, TABLE_TOP_Z), hi=(0.8, 0.3, 0.2))

    def view_spaces(self) -> dict[str, ViewSpace]:
        target = (0.54, 0.0, -0.04)
        return {
            "default": ViewSpace(
                name="default",
                boxes=(
                    Box(lo=(1.2, -0.8, 0.4), hi=(1.7, 0.8, 0.9)),
                    Box(lo=(0.2, -1.3, 0.5), hi=(0.9, -0.9, 1.0)),
                ),
                target=target,
                target_jitter=(0.05, 0.05, 0.03),
                # 45-50 deg scaled by 0.55: the narrowest fovy benchmarks/framing.py measured; the
                # gripper and objects stay in the image over whole expert episodes (30 of 30 seeds).
                fovy=(24.75, 27.5),
                description="in front of the table or to its right (the paper's side), 0.9-1.5 m away",
            ),
            "paper": paper_view(
                (
                    Box(lo=(-1.0, -1.0, 1.5), hi=(-0.3, -0.5, 2.0)),
                    Box(lo=(0.3, -1.0, 1.5), hi=(1.0, -0.5, 2.0)),
                ),
                target,
                (24.0, 28.0),
            ),
        }

    def build(self, arena) -> list:
        add_fixture(arena, _slots_mjcf())
        self.row = [Bottle(f"{N}_bottle{i}", ROW_RGBA) for i in range(len(SLOT_Y) - 1)]
        self.mover = Bottle(f"{N}_mover", MOVER_RGBA)
        return [*self.row, self.mover]

    def reset(self, scene: Scene, rng: np.random.Generator) -> None:
        self.free = int(rng.integers(len(SLOT_Y)))
        taken = [k for k in range(len(SLOT_Y)) if k != self.free]
        for bottle, k in zip(self.row, taken):
            pos = np.array([TOP_X, SLOT_Y[k], REST_Z + 1e-3])
            scene.set_free_body(bottle.joints[0], pos, yaw_quat(rng.uniform(-np.pi, np.pi)))
        self.row_slots = taken
        pos = np.array([BOTTOM_X + rng.uniform(*BOTTOM_DX), rng.uniform(*BOTTOM_Y), REST_Z + 1e-3])
        scene.set_free_body(self.mover.joints[0], pos, yaw_quat(rng.uniform(-np.pi, np.pi)))

    def slot_pos(self, k: int) -> np.ndarray:
        return np.array([TOP_X, SLOT_Y[k], REST_Z])

    def _standing_at(self, scene: Scene, body: str, k: int) -> bool:
        p = scene.body_pos(body)
        return bool(
            np.linalg.norm(p[:2] - self.slot_pos(k)[:2]) <= PLACE_TOL
            and _tilt_cos(scene, body) >= UPRIGHT_COS
            and abs(p[2] - REST_Z) < 0.01
        )

    def success(self, scene: Scene) -> bool:
        mover = self.mover.root_body
        if not self._standing_at(scene, mover, self.free):
            return False
        if in_contact(scene, geoms_of(scene, mover), robot_geoms(scene)):
            return False  # still held
        return all(self._standing_at(scene, b.root_body, k) for b, k in zip(self.row, self.row_slots))

    def failure(self, scene: Scene) -> bool:
        return any(_tilt_cos(scene, b.root_body) < FALLEN_COS for b in [*self.row, self.mover])

    def key_points(self, scene: Scene) -> dict[str, KeyPoint]:
        gripper = scene.env.robots[0].gripper["right"]
        pts = {f"bottle{i}": KeyPoint(scene.body_pos(b.root_body), (b.root_body,)) for i, b in enumerate(self.row)}
        pts["mover"] = KeyPoint(scene.body_pos(self.mover.root_body), (self.mover.root_body,))
        pts["free_slot"] = KeyPoint(self.slot_pos(self.free) - [0, 0, HALF_H], (f"{N}_slots",))
        pts["gripper"] = KeyPoint(scene.eef_pose()[:3, 3], (gripper.root_body,))
        return pts

    def expert(self, scene: Scene, rng: np.random.Generator) -> WaypointExpert:
        q = down(np.pi / 2)  # fingers close along x: nothing stands beside a bottle in that direction
        grasp = scene.body_pos(self.mover.root_body) + [0, 0, GRASP_DZ]
        # Carry the bottle's bottom 3 cm over the other bottles' tops.
        carry_z = REST_Z + GRASP_DZ + 2 * HALF_H + 0.03
        place = self.slot_pos(self.free) + [0, 0, GRASP_DZ + 0.004]
        up = np.array([0, 0, 0.08])
        return WaypointExpert(
            start_state(scene),
            [
                Waypoint(grasp + up, q, GRIPPER_OPEN, hold=2),
                Waypoint(grasp, q, GRIPPER_OPEN, hold=2),
                Waypoint(grasp, q, GRIPPER_CLOSED, hold=4),
                Waypoint(np.array([*grasp[:2], carry_z]), q, GRIPPER_CLOSED),
                Waypoint(np.array([*place[:2], carry_z]), q, GRIPPER_CLOSED),
                Waypoint(place, q, GRIPPER_CLOSED, hold=3),
                Waypoint(place, q, GRIPPER_OPEN, hold=3),
                Waypoint(place + up, q, GRIPPER_OPEN, hold=5),
            ],
            # A quarter turn of the hand faster than ~0.1 rad per step throws the OSC
            # controller's tool point centimetres off its path.
            turn=0.1,
        )
