"""Pick Cube in a cluttered room: pick_cube with a randomised background (paper A.4, Table 13).

The paper's real-world runs found that a changing, busy background hurts image policies far
more than the viewpoint does, and that removing it helps. This task brings that to the
simulator: every episode draws, from its own seed, a floor and a wall texture with a random
tint and places distractors (boxes, cylinders, spheres, capsules, ellipsoids in random sizes and
colours, often the cube's own colours) outside the workspace box: small ones on the table's
side and front strips, tall ones beside the table and behind the robot, where the free-view
cameras see them.

The cube, its colour, the camera and the expert are exactly pick_cube's for the same seed: the
clutter is drawn from the episode's RNG *after* pick_cube's draws, and the distractors are
visual only (no contacts), so the physics and the expert's success are pick_cube's too. Every
distractor lies at least ``CLEARANCE`` outside the workspace box grown by the default
background-removal margin, so ``--background-removal workspace`` removes all of it.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET

import numpy as np
import robosuite

from anyview import geometry as geo
from anyview.sim.camera import Box
from anyview.sim.scene import Scene
from anyview.sim.tasks import register
from anyview.sim.tasks.common import PALETTE, TABLE_TOP_Z, add_fixture, base_to_world, yaw_quat
from anyview.sim.tasks.pick_cube import PickCube

N = "pick_cube_clutter"
FLOOR_Z = TABLE_TOP_Z - 0.8  # the floor in the base frame (the table is 0.8 m tall)
TABLE_HALF = 0.4  # the table top spans x 0.16..0.96, |y| <= 0.4 (base frame)
MARGIN = 0.01  # PolicyConfig.bg_margin's default
CLEARANCE = 0.01  # distractors keep this much beyond the workspace box + MARGIN
# The robot's pedestal (feet, column, controller box) in the base frame: x -0.52..0.27, |y| <= 0.39.
MOUNT_BACK_X, MOUNT_HALF_Y = -0.52, 0.40
# One geom type per distractor body (a type cannot change at runtime); sizes change per episode.
SHAPES = ("box", "cylinder", "sphere", "capsule", "box", "ellipsoid", "cylinder", "box")
# robosuite's textures, the smaller ones (each costs load time in every process). Floors and walls
# draw from disjoint lists, each with its own materials; the arena's own floor and wall
# materials are options too.
FLOOR_TEXTURES = ("dark-wood", "gray-woodgrain", "blue-wood", "green-wood", "wood-varnished-panels", "dirt",
                  "steel-scratched")  # fmt: skip
WALL_TEXTURES = ("gray-plaster", "pink-plaster", "clay", "metal")
ARENA_MATERIALS = {"floor": "floorplane", "wall": "walls_mat"}
# Procedural checkerboards as well (colours fixed here, tinted per episode like the others).
CHECKERS = (("0.9 0.9 0.9", "0.2 0.2 0.2"), ("0.8 0.3 0.2", "0.9 0.8 0.5"), ("0.2 0.4 0.7", "0.7 0.8 0.9"))


def _region(name: str, x: tuple[float, float], y: tuple[float, float], z: float, foot: tuple[float, float],
            half_h: tuple[float, float], mirror: bool = True) -> dict:  # fmt: skip
    """Where a whole distractor may stand: its footprint (a circle of radius drawn from ``foot``)
    inside ``x`` by ``y`` (``y`` mirrored to both sides), resting on height ``z``, half as tall
    as drawn from ``half_h``."""
    return {"name": name, "x": x, "y": y, "z": z, "foot": foot, "half_h": half_h, "mirror": mirror}


def regions(workspace: Box) -> list[tuple[float, dict]]:
    """(weight, region) pairs, all outside ``workspace`` grown by MARGIN + CLEARANCE."""
    hi = np.asarray(workspace.hi) + MARGIN + CLEARANCE
    table_x = (0.56 - TABLE_HALF, 0.56 + TABLE_HALF)
    front = _region(
        "table front", (hi[0], table_x[1]), (-TABLE_HALF, TABLE_HALF), TABLE_TOP_Z, (0.015, 0.04), (0.015, 0.03), False
    )
    return [
        # Short, so that they hide neither the cube nor the gripper from cameras above the table.
        (0.25, _region("table side", table_x, (hi[1], TABLE_HALF), TABLE_TOP_Z, (0.015, 0.035), (0.015, 0.045))),
        (0.15, front),
        # Tall objects on the floor beside the table and the robot's pedestal, and behind it (the
        # arm works in front of its base, so neither reaches them).
        (0.3, _region("beside", (-0.6, 1.2), (MOUNT_HALF_Y + 0.01, 1.1), FLOOR_Z, (0.04, 0.12), (0.3, 0.5))),
        (0.3, _region("behind robot", (-1.25, MOUNT_BACK_X - 0.01), (0.0, 1.1), FLOOR_Z, (0.06, 0.15), (0.35, 0.65))),
    ]


def _size(shape: str, foot: float, half_h: float, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """MuJoCo geom size for a footprint radius and half height, and the footprint radius it has."""
    if shape == "box":
        a = rng.uniform(0.4, 1.0)  # aspect of the two horizontal half sides
        hx, hy = foot / np.sqrt(1 + a * a), foot * a / np.sqrt(1 + a * a)
        return np.array([hx, hy, half_h]), foot
    if shape == "cylinder":
        return np.array([foot, half_h, 0.0]), foot
    if shape == "capsule":  # half_h includes the round caps
        r = min(foot, half_h * 0.9)
        return np.array([r, half_h - r, 0.0]), r
    if shape == "sphere":
        r = min(foot, half_h) if half_h < 0.1 else foot  # tall regions get a ball, not a pole
        return np.array([r, 0.0, 0.0]), r
    if shape == "ellipsoid":
        return np.array([foot, foot * rng.uniform(0.5, 1.0), half_h]), foot
    raise ValueError(shape)


def _half_height(shape: str, size: np.ndarray) -> float:
    if shape == "sphere":
        return float(size[0])
    if shape == "capsule":
        return float(size[0] + size[1])
    if shape == "cylinder":
        return float(size[1])
    return float(size[2])


def _rbound(shape: str, size: np.ndarray) -> float:
    # MuJoCo's bounding-sphere radius for each type (kept right although the geoms never collide).
    if shape == "box":
        return float(np.linalg.norm(size))
    if shape == "cylinder":
        return float(np.hypot(size[0], size[1]))
    if shape == "capsule":
        return float(size[0] + size[1])
    if shape == "sphere":
        return float(size[0])
    return float(np.max(size))


@register
class PickCubeClutter(PickCube):
    name = N
    description = "pick_cube in a cluttered room: random floor/wall textures and distractors outside the workspace"

    def build(self, arena) -> list:
        objects = super().build(arena)
        tex_dir = os.path.join(robosuite.models.assets_root, "textures")
        assets = []
        for kind, names in (("floor", FLOOR_TEXTURES), ("wall", WALL_TEXTURES)):
            for t in names:
                assets.append(f'<texture name="{N}_{kind}_{t}" type="2d" file="{os.path.join(tex_dir, t + ".png")}"/>')
                rep = "2 2" if kind == "floor" else "3 3"
                assets.append(f'<material name="{N}_{kind}_{t}" texture="{N}_{kind}_{t}" texrepeat="{rep}" texuniform="true" '
                              'reflectance="0" shininess="0.1" specular="0.1"/>')  # fmt: skip
            for i, (c1, c2) in enumerate(CHECKERS):
                assets.append(f'<texture name="{N}_{kind}_checker{i}" type="2d" builtin="checker" rgb1="{c1}" rgb2="{c2}" '
                              'width="256" height="256"/>')  # fmt: skip
                rep = "8 8" if kind == "floor" else "6 6"
                assets.append(f'<material name="{N}_{kind}_checker{i}" texture="{N}_{kind}_checker{i}" texrepeat="{rep}" '
                              'texuniform="true" reflectance="0" shininess="0" specular="0"/>')  # fmt: skip
        for a in assets:
            arena.asset.append(ET.fromstring(a))
        bodies = []
        for i, shape in enumerate(SHAPES):
            size = "0.02 0.02 0.02" if shape in ("box", "ellipsoid") else "0.02 0.02"
            # Parked under the floor until the first reset places it.
            pos = base_to_world((0.0, 2.0 + i, FLOOR_Z - 1.0))
            bodies.append(f'<body name="{N}_d{i}" pos="{pos}"><geom name="{N}_d{i}_geom" type="{shape}" size="{size}" '
                          'rgba="0.5 0.5 0.5 1" contype="0" conaffinity="0" group="1"/></body>')  # fmt: skip
        add_fixture(arena, "".join(bodies))
        return objects

    # ---- per-episode randomisation
    def reset(self, scene: Scene, rng: np.random.Generator) -> None:
        super().reset(scene, rng)  # the cube and its colour, drawn exactly as pick_cube draws them
        self._room(scene, rng)
        self.distractors = self._place_distractors(scene, rng)

    def _room(self, scene: Scene, rng: np.random.Generator) -> None:
        m = scene.model
        for kind, names in (("floor", FLOOR_TEXTURES), ("wall", WALL_TEXTURES)):
            options = [ARENA_MATERIALS[kind]] + [f"{N}_{kind}_{t}" for t in names]
            options += [f"{N}_{kind}_checker{i}" for i in range(len(CHECKERS))]
            mat = m.material(options[int(rng.integers(len(options)))]).id
            m.mat_rgba[mat] = [*rng.uniform(0.55, 1.0, 3), 1.0]  # a tint, multiplied into the texture
            for g in range(m.ngeom):
                name = m.geom(g).name
                if (kind == "floor" and name == "floor") or (kind == "wall" and name.startswith("wall_")):
                    m.geom_matid[g] = mat

    def _place_distractors(self, scene: Scene, rng: np.random.Generator) -> list[dict]:
        """Place every distractor; returns their shapes, base-frame centres and half extents."""
        m = scene.model
        regs = regions(self.workspace)
        weights = np.array([w for w, _ in regs])
        placed: list[dict] = []
        colours = list(PALETTE.values())
        for i, shape in enumerate(SHAPES):
            reg = regs[int(rng.choice(len(regs), p=weights / weights.sum()))][1]
            for _ in range(30):  # keep footprints apart where possible (they never collide anyway)
                foot, half_h = rng.uniform(*reg["foot"]), rng.uniform(*reg["half_h"])
                size, r = _size(shape, foot, half_h, rng)
                (x0, x1), (y0, y1) = reg["x"], reg["y"]
                y = rng.uniform(y0 + r, y1 - r) * (rng.choice([-1.0, 1.0]) if reg["mirror"] else 1.0)
                xy = np.array([rng.uniform(x0 + r, x1 - r), y])
                if all(np.linalg.norm(xy - p["center"][:2]) > r + p["foot"] + 0.01 for p in placed):
                    break
            hz = _half_height(shape, size)
            center = np.array([xy[0], xy[1], reg["z"] + hz])
            yaw = rng.uniform(-np.pi, np.pi)
            rgba = (
                colours[int(rng.integers(len(colours)))] if rng.uniform() < 0.5 else (*rng.uniform(0.05, 0.95, 3), 1.0)
            )
            b, g = m.body(f"{N}_d{i}").id, m.geom(f"{N}_d{i}_geom").id
            world = scene.world_from_base @ geo.make_pose(yaw_quat(yaw), center)
            m.body_pos[b] = world[:3, 3]
            m.body_quat[b] = geo.mat_to_quat(world[:3, :3])
            m.geom_size[g] = size
            m.geom_rbound[g] = _rbound(shape, size)
            m.geom_rgba[g] = rgba
            placed.append({"shape": shape, "region": reg["name"], "center": center, "foot": r, "half_h": hz,
                           "body": f"{N}_d{i}"})  # fmt: skip
        return placed

    def distractor_bodies(self) -> list[str]:
        return [f"{N}_d{i}" for i in range(len(SHAPES))]
