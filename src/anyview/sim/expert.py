"""Scripted experts from waypoints: absolute targets fed to the OSC controller at 10 Hz."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from anyview import geometry as geo
from anyview.sim.tasks.base import Expert

GRIPPER_OPEN = np.array([0.04, -0.04])  # finger joint targets (left, right), metres
GRIPPER_CLOSED = np.array([0.0, 0.0])


def start_state(scene) -> np.ndarray:
    """The 9-D state (tool-point pose, fingers) an expert's plan starts from."""
    eef = scene.eef_pose()
    return np.concatenate([eef[:3, 3], geo.mat_to_quat(eef[:3, :3]), scene.finger_qpos()])


@dataclass(frozen=True)
class Waypoint:
    pos: np.ndarray  # (3,) tool point, base frame
    quat: np.ndarray  # (4,) wxyz, base frame
    fingers: np.ndarray  # (2,) finger joint targets
    hold: int = 0  # extra control steps to stay here (e.g. while the fingers close)
    settle: float | None = None  # wait here until the tool point is this close (metres)


def slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    if np.dot(q0, q1) < 0:
        q1 = -q1
    rel = geo.quat_mul(geo.quat_conj(q0), q1)
    return geo.quat_mul(q0, geo.quat_from_rotvec(s * geo.quat_to_rotvec(rel)))


class WaypointExpert(Expert):
    """Moves the commanded target along straight segments at a bounded speed.

    The plan is laid out when the expert is made, from the episode's start state. At a
    waypoint with ``settle`` (metres) the expert also waits until the tool point is within
    that distance of it (at most ``max_wait`` steps): the OSC controller lags its target by a
    few centimetres after a fast move, which matters before a grasp.
    """

    def __init__(
        self,
        start: np.ndarray,
        waypoints: list[Waypoint],
        speed: float = 0.03,
        turn: float = 0.25,
        max_wait: int = 8,
    ):
        # speed: metres per 0.1 s step; turn: radians per step.
        plan, ends = [], []
        pos, quat = start[:3], start[3:7]
        for wp in waypoints:
            ang = np.linalg.norm(geo.quat_to_rotvec(geo.quat_mul(geo.quat_conj(quat), wp.quat)))
            n = max(1, int(np.ceil(max(np.linalg.norm(wp.pos - pos) / speed, ang / turn))))
            for k in range(1, n + 1):
                s = k / n
                plan.append(np.concatenate([pos + s * (wp.pos - pos), slerp(quat, wp.quat, s), wp.fingers]))
                ends.append(None)
            ends[-1] = wp.settle
            plan.extend([plan[-1]] * wp.hold)
            ends.extend([None] * wp.hold)
            pos, quat = wp.pos, wp.quat
        self.plan = np.asarray(plan, dtype=np.float64)
        self.ends = ends
        self.max_wait = max_wait
        self.t = 0
        self._waited = 0

    def act(self, obs: dict) -> np.ndarray:
        i = min(self.t, len(self.plan) - 1)
        a = self.plan[i]
        tol = self.ends[i]
        if tol is not None and np.linalg.norm(np.asarray(obs["state"][:3]) - a[:3]) > tol and self._waited < self.max_wait:
            self._waited += 1  # stay on this waypoint
        else:
            self._waited = 0
            self.t += 1
        return a.copy()
