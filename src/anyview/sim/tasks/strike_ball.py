"""Strike Ball (paper A.1 g): hit a red ball with the closed gripper so it rolls into a hole.

A raised platform of box plates leaves a square hole open down to a dark floor plate. The
ball starts at rest somewhere on the platform, a hand's width from the hole, on the robot's
side or flanks of it (the far side is out of the arm's comfortable reach at platform height).
"""

from __future__ import annotations

import numpy as np
from robosuite.models.objects import BallObject

from anyview.sim.camera import Box, ViewSpace
from anyview.sim.expert import GRIPPER_CLOSED, Waypoint, WaypointExpert, start_state
from anyview.sim.scene import Scene
from anyview.sim.tasks import register
from anyview.sim.tasks.base import KeyPoint, Task
from anyview.sim.tasks.common import TABLE_TOP_Z, add_fixture, base_to_world, down, front_view, grasp_yaw, paper_view

BALL_R = 0.022
PLATFORM_TOP = TABLE_TOP_Z + 0.045  # higher than the ball's diameter, so a ball in the hole sits below it
FLOOR_T = 0.004  # the dark plate at the bottom of the hole
HOLE_C = np.array([0.60, 0.0])  # hole centre (x, y)
HOLE_HALF = 0.04  # the hole is 8 cm square: wide enough to swallow a rolling ball
PLAT_HALF = 0.21  # the platform reaches this far from the hole centre in x and y
# Where the ball may start, in polar coordinates about the hole centre. Angle 0 is +x (away
# from the robot); the far sector is left out so the gripper can always get behind the ball.
BALL_RHO = (0.10, 0.15)
BALL_PHI = (np.deg2rad(70), np.deg2rad(290))
PLATFORM_RGBA = "0.55 0.45 0.33 1"
FLOOR_RGBA = "0.08 0.08 0.08 1"
# Felt-like contact: condim 6 turns on rolling resistance (MuJoCo mixes by the larger condim),
# so a struck ball slows down over a few tens of centimetres instead of rolling on forever.
ROLLING_FRICTION = 0.0004  # metres: a 0.25 m/s roll dies out after about 0.25 m
PLATFORM_FRICTION = f"0.8 0.005 {ROLLING_FRICTION}"


def _plate(name: str, lo: tuple[float, float], hi: tuple[float, float]) -> str:
    hx, hy, hz = (hi[0] - lo[0]) / 2, (hi[1] - lo[1]) / 2, (PLATFORM_TOP - TABLE_TOP_Z) / 2
    c = ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, TABLE_TOP_Z + hz)
    return (
        f'<body name="{name}" pos="{base_to_world(c)}">'
        f'<geom name="{name}_geom" type="box" size="{hx:.5f} {hy:.5f} {hz:.5f}" rgba="{PLATFORM_RGBA}" '
        f'group="1" condim="6" friction="{PLATFORM_FRICTION}"/></body>'
    )


def platform_mjcf() -> str:
    (cx, cy), h, p = HOLE_C, HOLE_HALF, PLAT_HALF
    plates = [
        _plate("strike_ball_plate_near", (cx - p, cy - p), (cx - h, cy + p)),
        _plate("strike_ball_plate_far", (cx + h, cy - p), (cx + p, cy + p)),
        _plate("strike_ball_plate_right", (cx - h, cy - p), (cx + h, cy - h)),
        _plate("strike_ball_plate_left", (cx - h, cy + h), (cx + h, cy + p)),
    ]
    floor = (
        f'<body name="strike_ball_hole" pos="{base_to_world((cx, cy, TABLE_TOP_Z + FLOOR_T / 2))}">'
        f'<geom name="strike_ball_hole_geom" type="box" size="{h:.5f} {h:.5f} {FLOOR_T / 2:.5f}" '
        f'rgba="{FLOOR_RGBA}" group="1" friction="0.8 0.005 0.0001"/></body>'
    )
    return "".join(plates) + floor


@register
class StrikeBall(Task):
    name = "strike_ball"
    description = "strike a red ball with the closed gripper so it rolls into a hole in the platform"
    max_steps = 60
    workspace = Box(lo=(0.36, -0.23, TABLE_TOP_Z), hi=(0.84, 0.23, 0.15))
    strike_speed = 0.05  # metres per control step through the ball (0.5 m/s)
    follow_through = 0.03  # how far past the ball's start the strike target goes

    def view_spaces(self) -> dict[str, ViewSpace]:
        target = (0.56, 0.0, -0.03)
        return {
            # fovy: the narrowest measured by benchmarks/framing.py (45-50 deg scaled by 0.6) that
            # keeps the gripper, ball and hole in the image over whole expert episodes (30 of 30).
            "default": front_view(target, fovy=(27.0, 30.0)),
            "paper": paper_view((Box(lo=(1.6, -1.5, 1.5), hi=(2.2, 1.5, 2.0)),), target, (22.0, 26.0)),
        }

    def build(self, arena) -> list:
        add_fixture(arena, platform_mjcf())
        # A hollow-ish rubber ball (~15 g) that a quick tap sends rolling.
        self.ball = BallObject(
            name="strike_ball_ball",
            size=[BALL_R],
            rgba=[0.85, 0.1, 0.1, 1.0],
            density=350,
            friction=[0.8, 0.005, ROLLING_FRICTION],
        )
        return [self.ball]

    def reset(self, scene: Scene, rng: np.random.Generator) -> None:
        rho, phi = rng.uniform(*BALL_RHO), rng.uniform(*BALL_PHI)
        xy = HOLE_C + rho * np.array([np.cos(phi), np.sin(phi)])
        scene.set_free_body(self.ball.joints[0], np.array([*xy, PLATFORM_TOP + BALL_R]))
        self._ball_start = xy  # where subgoals measure the strike from

    def subgoals(self, scene: Scene) -> dict[str, bool]:
        # Struck: rolled 3 cm from where it was placed; then over the hole (falling in or not).
        p = self.ball_pos(scene)
        struck = bool(np.linalg.norm(p[:2] - self._ball_start) > 0.03)
        return {"ball_struck": struck, "ball_over_the_hole": self.in_hole(p)}

    def ball_pos(self, scene: Scene) -> np.ndarray:
        return scene.body_pos(self.ball.root_body)

    def in_hole(self, p: np.ndarray) -> bool:
        return bool(np.all(np.abs(p[:2] - HOLE_C) < HOLE_HALF))

    def success(self, scene: Scene) -> bool:
        p = self.ball_pos(scene)
        return self.in_hole(p) and bool(p[2] < PLATFORM_TOP - 0.008)

    def failure(self, scene: Scene) -> bool:
        # Fallen off the platform's edge: it can never reach the hole again.
        p = self.ball_pos(scene)
        return bool(p[2] < PLATFORM_TOP - 0.01) and not self.in_hole(p)

    def key_points(self, scene: Scene) -> dict[str, KeyPoint]:
        gripper = scene.env.robots[0].gripper["right"]
        return {
            "ball": KeyPoint(self.ball_pos(scene), (self.ball.root_body,)),
            "hole": KeyPoint(scene.body_pos("strike_ball_hole"), ("strike_ball_hole",)),
            "gripper": KeyPoint(scene.eef_pose()[:3, 3], (gripper.root_body,)),
        }

    def expert(self, scene: Scene, rng: np.random.Generator) -> WaypointExpert:
        b = self.ball_pos(scene)
        d = np.append(HOLE_C - b[:2], 0.0)
        d /= np.linalg.norm(d)
        # Fingers opening across the strike line, so the closed fingers hit with their broad side.
        q = down(grasp_yaw(float(np.arctan2(d[1], d[0])), np.pi))
        # The tool point just below the ball's centre height: the arm rises a few mm during
        # the fast strike, and the fingertips (1 cm below the tool point) still clear the
        # platform.
        low = np.array([0.0, 0.0, -0.004])
        behind = b - d * (BALL_R + 0.04) + low
        through = b + d * self.follow_through + low
        return WaypointExpert(
            start_state(scene),
            [
                Waypoint(behind + [0, 0, 0.08], q, GRIPPER_CLOSED),
                # Pause just above the platform: coming straight down at strike speed the arm
                # overshoots into it.
                Waypoint(behind + [0, 0, 0.015], q, GRIPPER_CLOSED, settle=0.005),
                # settle: strike only once the fingers have caught up with the point behind the
                # ball, so they meet it square at its centre height.
                Waypoint(behind, q, GRIPPER_CLOSED, hold=2, settle=0.004),
                Waypoint(through, q, GRIPPER_CLOSED, hold=1),
                # Back off before rising: fingers lifting while still touching the ball would
                # press it down and brake it.
                Waypoint(through - d * 0.05, q, GRIPPER_CLOSED),
                Waypoint(through - d * 0.05 + [0, 0, 0.07], q, GRIPPER_CLOSED, hold=40),
            ],
            speed=self.strike_speed,
        )
