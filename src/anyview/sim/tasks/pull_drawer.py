"""Pull Drawer (paper A.1 b): grasp the red handle on a cabinet's front and pull the drawer open."""

from __future__ import annotations

import numpy as np

from anyview.sim.camera import Box, ViewSpace
from anyview.sim.expert import GRIPPER_CLOSED, Waypoint, WaypointExpert, start_state
from anyview.sim.scene import Scene
from anyview.sim.tasks import register
from anyview.sim.tasks.base import KeyPoint, Task
from anyview.sim.tasks.common import TABLE_CENTER_X, TABLE_TOP_Z, add_fixture, base_to_world, down, paper_view

N = "pull_drawer"
CABINET = f"{N}_cabinet"
DRAWER = f"{N}_drawer"
SLIDE = f"{N}_slide"
HANDLE_SITE = f"{N}_handle_site"

# Cabinet frame: origin at the bottom centre of the front (open) face, x into the cabinet.
DEPTH, HALF_W, HEIGHT, WALL = 0.24, 0.15, 0.15, 0.01
TRAVEL = 0.16  # slide range; the drawer box is deeper, so it never leaves the cabinet
# The bar stands off the front by more than a half-open finger's outer edge (~5 cm) so the
# inner finger fits behind it, and sits near the cabinet's top so the hand (3 cm above the
# tool point, 10 cm either side of it) passes over the cabinet's top wall.
HANDLE_OFF, HANDLE_Z, HANDLE_R, HANDLE_HALF = 0.065, 0.13, 0.008, 0.06
FRONT_X = TABLE_CENTER_X + 0.04  # nominal front face, base frame
OPEN_OK = 0.10  # success: drawer out by this much
FINGERS_HALF_OPEN = np.array([0.028, -0.028])  # wide enough for the bar, narrow enough to clear the front


def _box(name, lo, hi, rgba, **kw):
    c = [(a + b) / 2 for a, b in zip(lo, hi)]
    h = [(b - a) / 2 for a, b in zip(lo, hi)]
    extra = "".join(f' {k}="{v}"' for k, v in kw.items())
    return (
        f'<geom name="{name}" type="box" pos="{c[0]:.4f} {c[1]:.4f} {c[2]:.4f}" '
        f'size="{h[0]:.4f} {h[1]:.4f} {h[2]:.4f}" rgba="{rgba}"{extra}/>'
    )


def _cabinet_mjcf() -> str:
    wood = "0.55 0.40 0.28 1"
    front = "0.80 0.72 0.58 1"
    red = "0.85 0.10 0.10 1"
    d, w, h, t = DEPTH, HALF_W, HEIGHT, WALL
    shell = [
        _box(f"{N}_bottom", (0, -w, 0), (d, w, t), wood),
        _box(f"{N}_top", (0, -w, h - t), (d, w, h), wood),
        _box(f"{N}_left", (0, w - t, t), (d, w, h - t), wood),
        _box(f"{N}_right", (0, -w, t), (d, -w + t, h - t), wood),
        _box(f"{N}_back", (d - t, -w, t), (d, w, h - t), wood),
    ]
    # The drawer is the cabinet's child, so MuJoCo's parent-child filter keeps the two from
    # colliding; the slide's limits keep the drawer in place instead.
    dw, dz0, dz1, dd = w - t - 0.004, t + 0.002, h - t - 0.004, d - t - 0.02
    zh0, zh1 = HANDLE_Z - 0.006, HANDLE_Z + 0.006
    drawer = [
        _box(f"{N}_dfront", (0, -dw, dz0), (0.015, dw, dz1), front),
        _box(f"{N}_dbottom", (0.015, -dw, dz0), (dd, dw, dz0 + 0.008), front),
        _box(f"{N}_dleft", (0.015, dw - 0.008, dz0), (dd, dw, dz1 - 0.03), front),
        _box(f"{N}_dright", (0.015, -dw, dz0), (dd, -dw + 0.008, dz1 - 0.03), front),
        _box(f"{N}_dback", (dd - 0.008, -dw, dz0), (dd, dw, dz1 - 0.03), front),
        _box(f"{N}_post_l", (-HANDLE_OFF, HANDLE_HALF - 0.012, zh0), (0, HANDLE_HALF, zh1), red),
        _box(f"{N}_post_r", (-HANDLE_OFF, -HANDLE_HALF, zh0), (0, 0.012 - HANDLE_HALF, zh1), red),
        f'<geom name="{N}_handle" type="capsule" fromto="{-HANDLE_OFF} {-HANDLE_HALF} {HANDLE_Z} '
        f'{-HANDLE_OFF} {HANDLE_HALF} {HANDLE_Z}" size="{HANDLE_R}" rgba="{red}" friction="1.5 0.005 0.0001"/>',
    ]
    pos = base_to_world((FRONT_X, 0.0, TABLE_TOP_Z))
    return (
        f'<body name="{CABINET}" pos="{pos}">{"".join(shell)}'
        f'<body name="{DRAWER}" pos="0 0 0">'
        # Damping and dry friction so a tug moves the drawer steadily rather than flinging it.
        f'<joint name="{SLIDE}" type="slide" axis="-1 0 0" range="0 {TRAVEL}" limited="true" '
        f'damping="15" frictionloss="2" armature="0.5"/>'
        f'<inertial pos="{DEPTH / 2} 0 {HEIGHT / 3}" mass="0.8" diaginertia="0.01 0.01 0.01"/>'
        f"{''.join(drawer)}"
        f'<site name="{HANDLE_SITE}" pos="{-HANDLE_OFF} 0 {HANDLE_Z}" size="0.005" rgba="0 0 0 0"/>'
        f"</body></body>"
    )


@register
class PullDrawer(Task):
    name = N
    description = "grasp the red handle on the cabinet's front and pull the drawer open"
    max_steps = 80
    workspace = Box(lo=(0.3, -0.25, TABLE_TOP_Z), hi=(0.9, 0.25, 0.2))
    # The calibration routine's poses stay in front of the handle: over the workspace's centre
    # they hang above and behind the cabinet, at the frame's top edge and partly hidden by it,
    # and the fit refused 3 of 40 development cameras (docs/results/markerless).
    routine_box = Box(lo=(0.3, -0.3, TABLE_TOP_Z), hi=(0.5, 0.3, 0.2))
    place_x = (-0.03, 0.03)
    place_y = (-0.06, 0.06)

    def view_spaces(self) -> dict[str, ViewSpace]:
        target = (0.6, 0.0, -0.03)
        return {
            "default": ViewSpace(
                name="default",
                boxes=(
                    Box(lo=(-0.1, 0.9, 0.3), hi=(0.9, 1.3, 0.9)),
                    Box(lo=(-0.1, -1.3, 0.3), hi=(0.9, -0.9, 0.9)),
                ),
                target=target,
                target_jitter=(0.05, 0.05, 0.03),
                # 45-50 deg scaled by 0.55: the narrowest fovy benchmarks/framing.py measured; the
                # gripper and objects stay in the image over whole expert episodes (30 of 30 seeds).
                fovy=(24.75, 27.5),
                description="either side of the table, 0.9-1.6 m from the cabinet (the paper's directions, closer)",
            ),
            "paper": paper_view(
                (
                    Box(lo=(-2.0, 3.0, 1.5), hi=(0.5, 5.0, 4.0)),
                    Box(lo=(-2.0, -5.0, 1.5), hi=(0.5, -3.0, 4.0)),
                ),
                target,
                (14.0, 20.0),
            ),
        }

    def build(self, arena) -> list:
        # The paper's cameras stand 3-5 m to the side, outside robosuite's room (its side walls
        # are 3 m from the table): drop the walls, which are visual only, so they see the table.
        for geom in list(arena.worldbody.findall("geom")):
            if geom.get("name", "").startswith("wall_"):
                arena.worldbody.remove(geom)
        add_fixture(arena, _cabinet_mjcf())
        return []

    def reset(self, scene: Scene, rng: np.random.Generator) -> None:
        m = scene.model
        # The cabinet hangs off the world body, so its body_pos is in the world frame.
        front = [FRONT_X + rng.uniform(*self.place_x), rng.uniform(*self.place_y), TABLE_TOP_Z, 1.0]
        world = scene.world_from_base @ np.array(front)
        m.body_pos[m.body(CABINET).id] = world[:3]
        j = m.joint(SLIDE)
        scene.data.qpos[j.qposadr[0]] = 0.0
        scene.data.qvel[j.dofadr[0]] = 0.0

    def opening(self, scene: Scene) -> float:
        return float(scene.data.qpos[scene.model.joint(SLIDE).qposadr[0]])

    def handle_pos(self, scene: Scene) -> np.ndarray:
        return scene.site_pose(HANDLE_SITE)[:3, 3]

    def success(self, scene: Scene) -> bool:
        return self.opening(scene) >= OPEN_OK

    def key_points(self, scene: Scene) -> dict[str, KeyPoint]:
        gripper = scene.env.robots[0].gripper["right"]
        cab = scene.body_pos(CABINET) + [DEPTH / 2, 0.0, HEIGHT / 2]
        return {
            "handle": KeyPoint(self.handle_pos(scene), (DRAWER,)),
            "cabinet": KeyPoint(cab, (CABINET,)),
            "gripper": KeyPoint(scene.eef_pose()[:3, 3], (gripper.root_body,)),
        }

    def expert(self, scene: Scene, rng: np.random.Generator) -> WaypointExpert:
        h = self.handle_pos(scene)
        q = down(np.pi / 2)  # fingers close along x, around the bar
        pull = np.array([-0.14, 0.0, 0.0])
        return WaypointExpert(
            start_state(scene),
            [
                Waypoint(h + [0, 0, 0.08], q, FINGERS_HALF_OPEN),
                Waypoint(h + [0, 0, 0.0], q, FINGERS_HALF_OPEN, hold=2),
                Waypoint(h + [0, 0, 0.0], q, GRIPPER_CLOSED, hold=4),
                Waypoint(h + pull, q, GRIPPER_CLOSED, hold=10),
            ],
            speed=0.02,  # a steady pull (paper: "stable linear motion")
            turn=0.1,  # turning the hand faster throws the OSC tool point centimetres off its path
        )
