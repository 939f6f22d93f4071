"""Pieces the tasks share: table landmarks, the gripper-down pose, fixtures from MJCF, contacts.

All positions are in the robot base frame (x forward, z up, origin at the robot base).
robosuite puts the Panda's base 0.56 m behind the centre of a 0.8 m table, 0.112 m above
its top.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import replace

import numpy as np

from anyview import geometry as geo
from anyview.sim.camera import Box, ViewSpace
from anyview.sim.scene import Scene

TABLE_CENTER_X = 0.56
TABLE_TOP_Z = -0.112
BASE_IN_WORLD = (-0.56, 0.0, 0.912)  # where robosuite puts the base (for fixtures written in world MJCF)

# Gripper pointing straight down, fingers opening along the base y axis.
DOWN = geo.mat_to_quat(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))

# Distinct, nameable colours (RGBA) for objects whose colour the task randomises.
PALETTE = {
    "red": (0.85, 0.10, 0.10, 1),
    "green": (0.10, 0.70, 0.20, 1),
    "blue": (0.10, 0.25, 0.85, 1),
    "yellow": (0.95, 0.85, 0.10, 1),
    "orange": (0.95, 0.50, 0.05, 1),
    "purple": (0.55, 0.15, 0.70, 1),
    "cyan": (0.10, 0.80, 0.85, 1),
    "pink": (0.95, 0.45, 0.70, 1),
}


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def down(yaw: float = 0.0) -> np.ndarray:
    """Gripper-down orientation turned by ``yaw`` about the vertical; fingers open along
    ``(-sin yaw, cos yaw, 0)``."""
    return geo.quat_mul(yaw_quat(yaw), DOWN)


def grasp_yaw(object_yaw: float, symmetry: float = np.pi / 2) -> float:
    """The smallest gripper yaw that matches an object symmetric under turns of ``symmetry``."""
    return (object_yaw + symmetry / 2) % symmetry - symmetry / 2


def body_yaw(scene: Scene, body: str) -> float:
    r = scene.body_pose(body)[:3, :3]
    return float(np.arctan2(r[1, 0], r[0, 0]))


def base_to_world(p) -> str:
    """A base-frame point as an MJCF ``pos`` string in the world frame."""
    x, y, z = np.add(p, BASE_IN_WORLD)
    return f"{x:.5f} {y:.5f} {z:.5f}"


def add_fixture(arena, mjcf: str) -> None:
    """Append a ``<body>`` (or several) written in world coordinates to the arena."""
    root = ET.fromstring(f"<root>{mjcf}</root>")
    # robosuite renders geom group 1 as "visual"; an unset group (0) would collide unseen.
    for g in root.iter("geom"):
        g.attrib.setdefault("group", "1")
    for el in root:
        arena.worldbody.append(el)


def geoms_of(scene: Scene, body: str) -> set[int]:
    """All geoms (collision and visual) of ``body`` and its children."""
    return scene.geom_ids_of_body(body, visual_only=False)


def in_contact(scene: Scene, a: set[int], b: set[int]) -> bool:
    d = scene.data
    for i in range(d.ncon):
        c = d.contact[i]
        g1, g2 = int(c.geom1), int(c.geom2)
        if (g1 in a and g2 in b) or (g1 in b and g2 in a):
            return True
    return False


def robot_geoms(scene: Scene) -> set[int]:
    """Geoms of the arm and gripper."""
    return geoms_of(scene, scene.base_body)


FRONT_BOX = Box(lo=(1.2, -0.8, 0.3), hi=(1.7, 0.8, 0.8))


def front_view(target, box: Box = FRONT_BOX, fovy=(45.0, 50.0), jitter=(0.05, 0.05, 0.03)) -> ViewSpace:
    """The usual ``default`` view space: in front of the table, 0.8-1.4 m from the workspace."""
    return ViewSpace(
        name="default", boxes=(box,), target=tuple(target), target_jitter=jitter, fovy=fovy,
        description="in front of the table, 0.8-1.4 m from the workspace",
    )  # fmt: skip


def paper_view(boxes: tuple[Box, ...], target, fovy, jitter=(0.05, 0.05, 0.03)) -> ViewSpace:
    """The task's ``paper`` view space: the paper's camera box(es) (appendix A.1), seen with a
    narrower lens than ``default`` because our objects are small from 2-5 m."""
    spans = "; ".join(
        f"x {b.lo[0]:g}..{b.hi[0]:g}, y {b.lo[1]:g}..{b.hi[1]:g}, z {b.lo[2]:g}..{b.hi[2]:g} m" for b in boxes
    )
    return ViewSpace(
        name="paper", boxes=tuple(boxes), target=tuple(target), target_jitter=jitter, fovy=fovy,
        description=f"the paper's camera box ({spans}), fovy {fovy[0]:g}-{fovy[1]:g} deg",
    )  # fmt: skip


def y_ablation_spaces(paper: ViewSpace) -> dict[str, ViewSpace]:
    """The paper's Table 4 spaces: its camera box with x and z kept, |y| <= 0.5, 1 and 2 m."""
    lo, hi = paper.boxes[0].lo, paper.boxes[0].hi
    out = {}
    for name, half in (("y0.5", 0.5), ("y1", 1.0), ("y2", 2.0)):
        box = Box((lo[0], -half, lo[2]), (hi[0], half, hi[2]))
        out[name] = replace(paper, name=name, boxes=(box,), description=f"paper box with |y| <= {half} m (Table 4)")
    return out


def set_rgba(scene: Scene, body: str, rgba) -> None:
    """Colour every visual geom of ``body``."""
    for g in scene.geom_ids_of_body(body):
        scene.model.geom_rgba[g] = rgba
