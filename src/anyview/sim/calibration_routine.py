"""A calibration routine: the arm shows itself to the camera at a few poses before an episode.

Markerless self-calibration (:mod:`anyview.markerless`) registers the robot's posed meshes to the
depth. At an episode's start pose the arm is often half out of a camera's frame and hardly
moves for the first steps, so a fit from the first frames is often wrong or late (issue 34:
21 of 50 within 5 mm). Hydra (arXiv 2504.20584) moves the robot through a few configurations
first; so does this: the tool point visits ``k`` places over the task's workspace (or the clear
part of it a task names, ``Task.routine_box``), pointing down,
each with another yaw, high enough to clear the task's objects, and the camera records a depth
frame and the joint positions at each.

In the simulator the poses are *rendered*, not driven to: each is solved by inverse kinematics
and shown on a scratch copy of the simulation state, so the episode that follows starts from
exactly the state it would have had without the routine (same seed, same episode, bit for bit).
A real arm would spend a few seconds per pose driving there, clear of the objects; poses whose
arm would touch anything but itself are raised until it does not, or skipped.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np

from anyview import geometry as geo
from anyview.sim.tasks.common import TABLE_TOP_Z, down

# Where the tool point goes, as fractions of the workspace box (x, y from its centre towards its
# corners; z above the table): four corners of the box's central half, then its centre.
_PLACES = ((0.25, 0.25), (-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.0, 0.0))
_YAWS = (0.6, -0.6, -0.6, 0.6, 0.0)  # radians: another wrist turn per pose, so no two look alike
HEIGHT = 0.14  # metres of the tool point above the table at first
RAISE = 0.05  # metres added while the posed arm touches something
TRIES = 4
MAX_POSES = len(_PLACES)


@dataclass(frozen=True)
class RoutineFrame:
    """One pose of the routine: what the camera saw and what the joints read."""

    depth: np.ndarray  # uint16 mm [H, W] (SPEC §3)
    rgb: np.ndarray  # uint8 [H, W, 3], for pictures
    joints: np.ndarray  # float64 [9]: 7 arm angles, 2 finger joints
    tool: np.ndarray  # base-frame tool point reached (metres)


def routine_box(task):
    """The box the routine's poses spread over: the task's ``routine_box``, else its workspace."""
    return task.routine_box or task.workspace


def routine_targets(workspace, k: int, table_z: float) -> list[tuple[np.ndarray, float]]:
    """The first ``k`` (tool point in the base frame, yaw) places of the routine."""
    if not 1 <= k <= MAX_POSES:
        raise ValueError(f"a calibration routine has 1-{MAX_POSES} poses, got {k}")
    lo, hi = np.asarray(workspace.lo, np.float64), np.asarray(workspace.hi, np.float64)
    c, size = (lo + hi) / 2.0, hi - lo
    return [(np.array([c[0] + fx * size[0], c[1] + fy * size[1], table_z + HEIGHT]), yaw)
            for (fx, fy), yaw in zip(_PLACES[:k], _YAWS[:k])]  # fmt: skip


def solve_ik(model: mujoco.MjModel, data: mujoco.MjData, site: str, qpos_adr: np.ndarray, pos_world: np.ndarray,
             rot_world: np.ndarray, iters: int = 200, damping: float = 1e-3, tol: float = 1e-4) -> float:  # fmt: skip
    """Damped least squares on the arm's joints (``qpos_adr``) until ``site`` is at the world
    pose; writes ``data.qpos`` (joint limits kept) and returns the position error (metres)."""
    sid = model.site(site).id
    adr = set(qpos_adr.tolist())
    jnt = np.array([j for j in range(model.njnt) if model.jnt_qposadr[j] in adr])
    dof = model.jnt_dofadr[jnt]
    lo, hi = model.jnt_range[jnt, 0], model.jnt_range[jnt, 1]
    jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    for _ in range(iters):
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        dp = pos_world - data.site_xpos[sid]
        r_err = rot_world @ data.site_xmat[sid].reshape(3, 3).T
        dr = geo.quat_to_rotvec(geo.mat_to_quat(r_err))
        if np.linalg.norm(dp) < tol and np.linalg.norm(dr) < 1e-3:
            break
        mujoco.mj_jacSite(model, data, jp, jr, sid)
        j = np.vstack([jp[:, dof], jr[:, dof]])
        e = np.concatenate([dp, dr])
        dq = j.T @ np.linalg.solve(j @ j.T + damping * np.eye(6), e)
        data.qpos[qpos_adr] = np.clip(data.qpos[qpos_adr] + dq, lo, hi)
    mujoco.mj_kinematics(model, data)
    return float(np.linalg.norm(pos_world - data.site_xpos[sid]))


def _touches(model: mujoco.MjModel, data: mujoco.MjData, robot_geoms: frozenset[int], before: set) -> bool:
    """Whether the posed arm touches a geom that is not the robot's (a contact the start state lacked)."""
    for c in data.contact[: data.ncon]:
        pair = (int(c.geom1), int(c.geom2))
        if (pair[0] in robot_geoms) != (pair[1] in robot_geoms) and pair not in before and c.dist < 0:
            return True
    return False


def routine_frames(env, k: int = 4) -> list[RoutineFrame]:
    """Render the routine's ``k`` poses from the env's current camera, on a copy of its state.

    Poses the inverse kinematics cannot reach within 1 cm, or whose arm still touches the scene
    after :data:`TRIES` raises, are left out (the fit then has fewer frames)."""
    s = env.scene
    model = s.model
    scratch = copy.copy(s.data)  # the episode's own state is never written
    scratch.qvel[:] = 0.0
    mujoco.mj_forward(model, scratch)
    robot_geoms = s.geom_ids_of_body(s.base_body, visual_only=False)
    before = {(int(c.geom1), int(c.geom2)) for c in scratch.contact[: scratch.ncon]}
    q_start = scratch.qpos[s.arm_qpos_adr].copy()
    frames: list[RoutineFrame] = []
    for pos, yaw in routine_targets(routine_box(env.task), k, TABLE_TOP_Z):
        for attempt in range(TRIES):
            target = pos + np.array([0.0, 0.0, RAISE * attempt])
            scratch.qpos[s.arm_qpos_adr] = q_start  # each pose solved from the start pose
            p_world = geo.transform_points(s.world_from_base, target[None])[0]
            r_world = s.world_from_base[:3, :3] @ geo.quat_to_mat(down(yaw))
            err = solve_ik(model, scratch, s.grip_site, s.arm_qpos_adr, p_world, r_world)
            mujoco.mj_forward(model, scratch)
            if err > 0.01:
                break  # out of reach: higher will not help
            if not _touches(model, scratch, robot_geoms, before):
                rgb, depth_m = env.renderer.render(scratch, s.camera_id)
                joints = np.concatenate([scratch.qpos[s.arm_qpos_adr], scratch.qpos[s.finger_qpos_adr]])
                frames.append(RoutineFrame(geo.depth_to_mm(depth_m), rgb, joints.astype(np.float64), target))
                break
    return frames


__all__ = ["MAX_POSES", "RoutineFrame", "routine_box", "routine_frames", "routine_targets", "solve_ik"]
