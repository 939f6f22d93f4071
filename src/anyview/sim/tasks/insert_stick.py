"""Insert Stick (paper A.1 h): pick up a stick and drop it, turned the right way, into a notch.

The notch is a slot between two side blocks on a base plate, open at both ends, only a
centimetre wider than the stick, so the stick goes in only when its long axis is turned
along the slot. The fixture's place is jittered a little every episode; its orientation is
fixed. The fingers cannot go down into the slot beside the stick, so the expert lets go with
the stick just above the slot's rim and the walls guide it down.
"""

from __future__ import annotations

import numpy as np
from robosuite.models.objects import BoxObject

from anyview.sim.camera import Box, ViewSpace
from anyview.sim.expert import GRIPPER_CLOSED, GRIPPER_OPEN, Waypoint, WaypointExpert, start_state
from anyview.sim.scene import Scene
from anyview.sim.tasks import register
from anyview.sim.tasks.base import KeyPoint, Task
from anyview.sim.tasks.common import (
    TABLE_TOP_Z,
    add_fixture,
    base_to_world,
    body_yaw,
    down,
    front_view,
    geoms_of,
    grasp_yaw,
    in_contact,
    paper_view,
    robot_geoms,
    yaw_quat,
)

STICK_HALF = (0.055, 0.01, 0.01)  # an 11 cm stick, 2 cm square
SLOT_HALF_W = 0.015  # 3 cm wide slot: 5 mm play either side of the stick
SLOT_HALF_L = 0.07  # longer than the stick, open ends
WALL_T = 0.02  # side block thickness
BASE_T = 0.01  # base plate under the slot
WALL_H = 0.03  # side block height above the base plate
NOTCH_TOP = TABLE_TOP_Z + BASE_T + WALL_H
SLOT_YAW = 0.0  # the slot's long axis runs along base x, away from the robot
FIXTURE_XY = np.array([0.62, 0.17])  # nominal slot centre, jittered by FIXTURE_JITTER
FIXTURE_JITTER = 0.02
# Stick placement: on the robot's right of the table, clear of the fixture at any yaw. Turned
# further than ~70 deg from the slot, or closer to the base, the gripper pose the grasp needs
# runs the Panda's wrist into its joint limits.
STICK_X = (0.48, 0.66)
STICK_Y = (-0.20, -0.02)
STICK_YAW = np.deg2rad(70)  # |yaw| relative to the slot axis
FIXTURE_RGBA = "0.45 0.30 0.18 1"
STICK_RGBA = (0.95, 0.75, 0.10, 1.0)
MAX_MISALIGN = np.deg2rad(15)
FIXTURE_BODY = "insert_stick_notch"


def fixture_mjcf() -> str:
    # Geoms are placed relative to the body so the whole fixture moves with its body_pos.
    lx, w, t = SLOT_HALF_L, SLOT_HALF_W, WALL_T
    base = f"0 0 {BASE_T / 2 - (BASE_T + WALL_H) / 2:.5f}"
    wall_z = BASE_T + WALL_H / 2 - (BASE_T + WALL_H) / 2
    geoms = [
        ("base", base, f"{lx} {w + t} {BASE_T / 2}"),
        ("wall_left", f"0 {w + t / 2:.5f} {wall_z:.5f}", f"{lx} {t / 2} {WALL_H / 2}"),
        ("wall_right", f"0 {-(w + t / 2):.5f} {wall_z:.5f}", f"{lx} {t / 2} {WALL_H / 2}"),
    ]
    centre = (*FIXTURE_XY, TABLE_TOP_Z + (BASE_T + WALL_H) / 2)
    body = f'<body name="{FIXTURE_BODY}" pos="{base_to_world(centre)}" euler="0 0 {SLOT_YAW}">'
    for name, pos, size in geoms:
        body += (
            f'<geom name="{FIXTURE_BODY}_{name}" type="box" pos="{pos}" size="{size}" rgba="{FIXTURE_RGBA}" '
            'group="1" friction="1 0.005 0.0001"/>'
        )
    return body + "</body>"


@register
class InsertStick(Task):
    name = "insert_stick"
    description = "pick up a stick and insert it, turned to the right orientation, into a narrow notch"
    max_steps = 100
    workspace = Box(lo=(0.36, -0.28, TABLE_TOP_Z), hi=(0.76, 0.26, 0.15))
    # The expert's key points over episodes 0-59 (benchmarks/framing.py's), 2 cm added: `wide` kept
    # them in frame for only 92.5% of its cameras without it.
    wide_must_see = Box(lo=(0.42, -0.22, TABLE_TOP_Z), hi=(0.69, 0.215, 0.135))

    def view_spaces(self) -> dict[str, ViewSpace]:
        target = (0.56, 0.0, -0.03)
        return {
            # fovy: the narrowest measured by benchmarks/framing.py (45-50 deg scaled by 0.75) that
            # keeps the gripper, stick and notch in the image over whole expert episodes (30 of 30).
            "default": front_view(target, fovy=(33.75, 37.5)),
            "paper": paper_view((Box(lo=(0.5, -2.0, 2.0), hi=(2.0, 1.0, 4.0)),), target, (20.0, 24.0)),
        }

    def build(self, arena) -> list:
        add_fixture(arena, fixture_mjcf())
        self.stick = BoxObject(name="insert_stick_stick", size=list(STICK_HALF), rgba=list(STICK_RGBA), density=500)
        return [self.stick]

    def reset(self, scene: Scene, rng: np.random.Generator) -> None:
        xy = FIXTURE_XY + rng.uniform(-FIXTURE_JITTER, FIXTURE_JITTER, 2)
        fid = scene.model.body(FIXTURE_BODY).id
        scene.model.body_pos[fid, :2] = scene.world_from_base[:2, :2] @ xy + scene.world_from_base[:2, 3]
        x, y = rng.uniform(*STICK_X), rng.uniform(*STICK_Y)
        yaw = SLOT_YAW + rng.uniform(-STICK_YAW, STICK_YAW)
        scene.set_free_body(self.stick.joints[0], np.array([x, y, TABLE_TOP_Z + STICK_HALF[2] + 1e-3]), yaw_quat(yaw))

    # ---- geometry of the scene
    def stick_pos(self, scene: Scene) -> np.ndarray:
        return scene.body_pos(self.stick.root_body)

    def slot_centre(self, scene: Scene) -> np.ndarray:
        """Centre of the slot's floor (the top of the base plate)."""
        c = scene.body_pos(FIXTURE_BODY)
        return np.array([c[0], c[1], TABLE_TOP_Z + BASE_T])

    def subgoals(self, scene: Scene) -> dict[str, bool]:
        # Lifted: 3 cm above where it rests on the table (a grasp that holds); then in the slot.
        lifted = bool(self.stick_pos(scene)[2] > TABLE_TOP_Z + STICK_HALF[2] + 0.03)
        return {"stick_lifted": lifted, "stick_in_slot": self.stick_in_slot(scene)}

    def stick_in_slot(self, scene: Scene) -> bool:
        pose = scene.body_pose(self.stick.root_body)
        rel = pose[:3, 3] - self.slot_centre(scene)
        ca, sa = np.cos(SLOT_YAW), np.sin(SLOT_YAW)
        along, across = ca * rel[0] + sa * rel[1], -sa * rel[0] + ca * rel[1]
        axis = pose[:3, 0]  # the stick's long axis
        cos_mis = abs(axis[0] * ca + axis[1] * sa)  # |cos| of the angle to the slot axis, tilt included
        return bool(
            abs(along) < SLOT_HALF_L
            and abs(across) < SLOT_HALF_W
            and pose[2, 3] < NOTCH_TOP
            and cos_mis > np.cos(MAX_MISALIGN)
        )

    def success(self, scene: Scene) -> bool:
        # "Inserted" means let go of, too: resting in the slot, not held there.
        if not self.stick_in_slot(scene):
            return False
        return not in_contact(scene, robot_geoms(scene), geoms_of(scene, self.stick.root_body))

    def key_points(self, scene: Scene) -> dict[str, KeyPoint]:
        gripper = scene.env.robots[0].gripper["right"]
        return {
            "stick": KeyPoint(self.stick_pos(scene), (self.stick.root_body,)),
            "notch": KeyPoint(scene.body_pos(FIXTURE_BODY), (FIXTURE_BODY,)),
            "gripper": KeyPoint(scene.eef_pose()[:3, 3], (gripper.root_body,)),
        }

    def expert(self, scene: Scene, rng: np.random.Generator) -> WaypointExpert:
        c = self.stick_pos(scene)
        yaw = grasp_yaw(body_yaw(scene, self.stick.root_body), np.pi)
        # Fingers across the stick: their opening axis (-sin yaw, cos yaw) is normal to the
        # stick's long axis (cos yaw, sin yaw).
        q_grasp = down(yaw)
        # The slot accepts the stick either way round: turn by the smaller angle.
        place_yaw = SLOT_YAW + np.pi * np.round((yaw - SLOT_YAW) / np.pi)
        q_place = down(place_yaw)
        # Grasp a little above the stick's centre so the fingertips (1 cm below the tool point)
        # stay off the table.
        grasp = c + [0, 0, 0.004]
        s = self.slot_centre(scene)
        # Let go with the stick's underside 8 mm above the rim.
        release = np.array([s[0], s[1], NOTCH_TOP + 0.008 + STICK_HALF[2] + 0.004])
        return WaypointExpert(
            start_state(scene),
            [
                Waypoint(grasp + [0, 0, 0.10], q_grasp, GRIPPER_OPEN),
                Waypoint(grasp, q_grasp, GRIPPER_OPEN, hold=1, settle=0.004),
                Waypoint(grasp, q_grasp, GRIPPER_CLOSED, hold=4),
                Waypoint(grasp + [0, 0, 0.10], q_grasp, GRIPPER_CLOSED),
                Waypoint(release + [0, 0, 0.06], q_place, GRIPPER_CLOSED),
                Waypoint(release, q_place, GRIPPER_CLOSED, hold=2, settle=0.003),
                Waypoint(release, q_place, GRIPPER_OPEN, hold=3),
                Waypoint(release + [0, 0, 0.08], q_place, GRIPPER_OPEN, hold=20),
            ],
        )
