"""Markerless self-calibration: the robot is its own calibration target (issue 34).

Given depth frames of a fixed camera and the robot's joint positions at those frames, find the
camera's pose ``T_cam_from_base`` without a checkerboard:

1. **The robot's surface, posed.** :class:`RobotMesh` samples points (and their outward normals)
   on the visual meshes of the MuJoCo model robosuite builds for the Panda, once, and poses them
   for any joint positions by forward kinematics (``qpos`` set, ``mj_kinematics``, the geoms' world
   poses read and expressed in the robot base frame of SPEC §3). Only the joint angles go in, so
   the same code poses a real Panda from the angles it reports.
2. **A coarse start that needs nothing trained** (:func:`coarse_search`). The dominant plane of
   the first depth image (RANSAC) is the table (or the floor): horizontal in the base frame, so its
   normal is the base frame's z axis in the camera and fixes two of the three rotation angles. The
   pixels that come closer between frames are the moving robot (the camera is fixed), matched to
   the mesh points that moved between the same frames; for each yaw about the vertical
   (``n_azimuth`` of them) the translation is the mode of a Hough vote over pairs of those points,
   frame by frame. Each candidate is scored by rendering the posed mesh points into the depth
   images (agreeing points count for it, points in front of which the camera sees farther — free
   space where the robot should be — against it). With a single frame, or an arm that hardly moved,
   the points above the table stand in for the moving ones. The issue's other routes were not
   taken: a Kabsch fit of the tool point's trajectory needs the tool found in the image (there is
   no detector here), and matching the centroids of the moving depth and mesh points (tried) is
   off by ~25 cm, because part of the arm is outside the frame.
3. **Robust point-to-plane ICP over several frames at once** (:func:`refine`): the visible mesh
   points (facing the camera under the current estimate, front-most per pixel) are the target, the
   depth pixels within a few centimetres of the posed robot the source. small_gicp linearises its
   point-to-plane factor for every frame at the common pose; the frames' normal equations are
   summed and solved (one Gauss-Newton step of all frames together, small_gicp's own increment
   ``T <- T exp(delta)``), and the correspondences and visibility are refreshed. Robustness is
   small_gicp's correspondence rejection (a truncated quadratic) annealed from 50 to 6 mm with the
   crop (80 to 12 mm). Different arm configurations constrain the pose better than one.

The registration library is small_gicp (PyPI ``small_gicp``: a 0.4 MB wheel, numpy its only
need, a C++ KD-tree and point-to-plane factor) rather than Open3D (hundreds of MB with dash,
flask and ipython); without it every entry point here fails with one line saying how to get it.

``fit`` returns the 7-D calibration with its ICP residual, inlier fraction, frames used and
time. Bad input stops with one :class:`MarkerlessError` line: a frame where the robot is not in
view (too few depth points near the predicted robot), a fit that does not converge, no table in
view for the coarse start. ``anyview calibrate --markerless`` runs it on a store's episodes.
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from anyview import geometry as geo
from anyview.errors import AnyviewError

JOINT_DIM = 9  # the Panda's 7 arm angles (radians) and 2 finger joints (metres): SPEC §4 data/joints
ROBOT_ROOT_BODY = "robot0_link0"  # the arm and its gripper; not robosuite's mount (a real robot's differs)
# Depth beyond this is ignored (a far wall says nothing about the robot). 8 m, not 5: the paper
# space's pull_drawer cameras stand 3-5 m to the side and 1.5-4 m up, and at 5 m 9 of 30
# development cameras kept no pixel (docs/results/markerless).
MAX_DEPTH_M = 8.0


class MarkerlessError(AnyviewError):
    """The frames cannot give a markerless calibration (robot out of view, no convergence)."""


class RobotNotInView(MarkerlessError):
    """A frame with too few depth points near the predicted robot; ``frame`` is its index."""

    def __init__(self, message: str, frame: int):
        super().__init__(message)
        self.frame = frame


def registration():
    """The small_gicp module, or one clear line saying how to install it."""
    try:
        import small_gicp
    except ImportError:
        raise MarkerlessError(
            "markerless calibration needs the registration library small_gicp: pip install small_gicp "
            "(or reinstall anyview: pip install -e .)"
        ) from None
    return small_gicp


# ---------------------------------------------------------------- the robot's surface


class RobotMesh:
    """Points on the robot's visual meshes with their outward normals, posed by forward kinematics.

    ``spacing`` (metres) is the mean distance between samples (area-weighted, from a fixed seed,
    so the same model gives the same points). :meth:`pose` maps joint positions ``[9]`` to points
    and normals in the robot base frame."""

    def __init__(self, model: mujoco.MjModel, base_body: str, arm_qpos_adr: Sequence[int], finger_qpos_adr: Sequence[int],
                 root_body: str = ROBOT_ROOT_BODY, spacing: float = 0.008, seed: int = 0):  # fmt: skip
        self.model = model
        self.data = mujoco.MjData(model)
        self.arm_qpos_adr = np.asarray(arm_qpos_adr, dtype=np.int64)
        self.finger_qpos_adr = np.asarray(finger_qpos_adr, dtype=np.int64)
        self.n_joints = len(self.arm_qpos_adr) + len(self.finger_qpos_adr)
        self.base_id = model.body(base_body).id
        self.spacing = float(spacing)
        root = model.body(root_body).id
        rng = np.random.default_rng(seed)
        geoms, pts, nrm, owner = [], [], [], []
        for g in range(model.ngeom):
            b = model.geom_bodyid[g]
            while b not in (0, root):
                b = model.body_parentid[b]
            # Visual meshes of the arm's subtree (robosuite keeps collision geoms in group 0).
            if b != root or model.geom_group[g] == 0 or model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
                continue
            p, n = _sample_mesh(model, int(model.geom_dataid[g]), self.spacing, rng)
            owner.append(np.full(len(p), len(geoms)))
            geoms.append(g)
            pts.append(p)
            nrm.append(n)
        if not geoms:
            raise MarkerlessError(f"the model has no visual meshes under body {root_body!r}")
        self.geoms = np.asarray(geoms)
        self.local_points = np.concatenate(pts)
        self.local_normals = np.concatenate(nrm)
        self.owner = np.concatenate(owner)

    @classmethod
    def from_scene(cls, scene, spacing: float = 0.008, seed: int = 0) -> RobotMesh:
        """The robot of an :class:`anyview.sim.scene.Scene` (the model is shared, the data is our own)."""
        return cls(scene.model, scene.base_body, scene.arm_qpos_adr, scene.finger_qpos_adr, spacing=spacing, seed=seed)

    @staticmethod
    @functools.lru_cache(maxsize=4)
    def panda(spacing: float = 0.008, mesh_max_faces: int | None = 2000) -> RobotMesh:
        """The Panda as robosuite builds it (with the visual meshes the renderer draws), built once
        per process: a few seconds."""
        from anyview.sim.scene import Scene, TaskEnv
        from anyview.sim.tasks import make_task

        env = TaskEnv(make_task("lift_cube"), mesh_max_faces)
        env.reset()
        mesh = RobotMesh.from_scene(Scene(env), spacing)
        mesh._env = env  # keeps the simulation that owns the model alive
        return mesh

    def pose(self, joints: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """Points [M, 3] and unit normals [M, 3] in the base frame for joint positions [9]."""
        q = np.asarray(joints, dtype=np.float64)
        if q.shape != (self.n_joints,) or not np.all(np.isfinite(q)):
            raise MarkerlessError(f"joint positions must be {self.n_joints} finite numbers, got shape {q.shape}")
        d = self.data
        d.qpos[self.arm_qpos_adr] = q[: len(self.arm_qpos_adr)]
        d.qpos[self.finger_qpos_adr] = q[len(self.arm_qpos_adr) :]
        mujoco.mj_kinematics(self.model, d)
        r_wb, t_wb = d.xmat[self.base_id].reshape(3, 3), d.xpos[self.base_id]
        r_wg, t_wg = d.geom_xmat[self.geoms].reshape(-1, 3, 3), d.geom_xpos[self.geoms]
        r_bg = np.einsum("ji,njk->nik", r_wb, r_wg)  # R_wb^T R_wg
        t_bg = (t_wg - t_wb) @ r_wb
        r = r_bg[self.owner]
        points = np.einsum("nij,nj->ni", r, self.local_points) + t_bg[self.owner]
        return points, np.einsum("nij,nj->ni", r, self.local_normals)


def _sample_mesh(model: mujoco.MjModel, mesh: int, spacing: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform samples on a mesh (in its geom's frame) and their faces' normals."""
    v0, nv = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    f0, nf = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
    v = model.mesh_vert[v0 : v0 + nv].astype(np.float64)
    f = model.mesh_face[f0 : f0 + nf]
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    n = max(1, round(area.sum() / spacing**2))
    k = rng.choice(len(f), n, p=area / area.sum())
    s, r2 = np.sqrt(rng.random(n)), rng.random(n)
    p = (1 - s)[:, None] * a[k] + (s * (1 - r2))[:, None] * b[k] + (s * r2)[:, None] * c[k]
    normal = cross[k] / np.maximum(np.linalg.norm(cross[k], axis=1, keepdims=True), 1e-12)
    return p, normal


def visible(points: np.ndarray, normals: np.ndarray, t_cam_from_base: np.ndarray, intrinsics: np.ndarray,
            height: int, width: int, tol: float = 0.02) -> np.ndarray:  # fmt: skip
    """Indices of the base-frame points a camera sees: facing it, inside the image, and within
    ``tol`` of the nearest point that falls in their pixel (a point z-buffer)."""
    pc = geo.transform_points(t_cam_from_base, points)
    nc = normals @ np.asarray(t_cam_from_base)[:3, :3].T
    uv, z = geo.project(pc, intrinsics)
    with np.errstate(invalid="ignore"):
        u, v = np.rint(uv[:, 0]), np.rint(uv[:, 1])
        ok = (np.einsum("ni,ni->n", pc, nc) < 0) & (z > 0.05) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    idx = np.flatnonzero(ok)
    pix = v[idx].astype(np.int64) * width + u[idx].astype(np.int64)
    zbuf = np.full(height * width, np.inf)
    np.minimum.at(zbuf, pix, z[idx])
    return idx[z[idx] <= zbuf[pix] + tol]


# ---------------------------------------------------------------- inputs and results


@dataclass(frozen=True)
class Frame:
    """One observation: z-depth (uint16 mm, SPEC §3) and the joint positions at that moment."""

    depth: np.ndarray
    joints: np.ndarray
    index: int = 0  # the frame's number in its episode (for messages)


@dataclass(frozen=True)
class MarkerlessConfig:
    spacing: float = 0.008  # metres between mesh samples
    # (correspondence distance, crop distance) per ICP stage, metres: the robust kernel's annealing.
    stages: tuple[tuple[float, float], ...] = ((0.05, 0.08), (0.025, 0.04), (0.012, 0.02), (0.006, 0.012))
    iterations: int = 12  # Gauss-Newton steps per stage at most
    refresh_every: int = 4  # steps between new visibility / correspondence sets
    min_points: int = 30  # depth points near the predicted robot a frame needs
    min_inlier_fraction: float = 0.5  # of the cropped depth points, within the last stage's distance
    max_residual_mm: float = 8.0  # RMS point-to-plane residual a converged fit stays under
    n_azimuth: int = 36  # yaw hypotheses of the coarse search
    hypotheses: int = 3  # coarse candidates refined at most, best first, until one converges
    seed: int = 0  # RANSAC and vote subsampling
    plane_margin: float = 0.01  # depth points this close to the table plane are not the robot (metres)
    occlusion: bool = True  # mesh points the depth shows something in front of are not matched


@dataclass
class FitResult:
    calib: list[float]  # [tx, ty, tz, qw, qx, qy, qz] of T_cam_from_base
    residual_mm: float  # RMS point-to-plane distance of the inlier depth points
    inlier_fraction: float  # inliers / depth points near the predicted robot
    frames: int  # frames used
    frame_indices: list[int]
    points: int  # depth points used (near the robot, all frames)
    wall_s: float
    cpu_s: float  # process CPU time: seconds on one core
    start: str  # "coarse search" or "given"
    hypothesis: int  # which coarse candidate converged (0: the best scored)
    per_frame_points: list[int] = field(default_factory=list)

    @property
    def extrinsics(self) -> np.ndarray:
        return geo.calib_to_pose(self.calib)

    def as_dict(self) -> dict:
        return asdict(self)


def _cloud(depth_mm: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    d = geo.depth_from_mm(depth_mm).astype(np.float64)
    d[d > MAX_DEPTH_M] = 0.0
    pts, valid = geo.depth_to_points(d, intrinsics)
    return pts[valid]


def _check_frames(frames: Sequence[Frame], intrinsics, n_joints: int) -> tuple[int, int]:
    if not frames:
        raise MarkerlessError("no frames to calibrate from")
    shape = np.shape(frames[0].depth)
    for f in frames:
        d = np.asarray(f.depth)
        if d.ndim != 2 or d.dtype != np.uint16:
            raise MarkerlessError(f"frame {f.index}: depth must be uint16 millimetres [H, W], got {d.dtype} {d.shape}")
        if d.shape != shape:
            raise MarkerlessError(f"frame {f.index}: depth is {d.shape}, frame {frames[0].index}'s is {shape}")
        j = np.asarray(f.joints)
        if j.shape != (n_joints,) or not np.all(np.isfinite(j)):
            raise MarkerlessError(f"frame {f.index}: joint positions must be {n_joints} finite numbers, got shape {j.shape}")
    k = np.asarray(intrinsics, dtype=np.float64)
    if k.shape != (4,) or not np.all(np.isfinite(k)) or k[0] <= 0 or k[1] <= 0:
        raise MarkerlessError(f"intrinsics must be [fx, fy, cx, cy] with positive focal lengths, got {k}")
    return shape


# ---------------------------------------------------------------- coarse start


def _fit_plane(points: np.ndarray, rng: np.random.Generator, iters: int = 200, tol: float = 0.01):
    """The dominant plane (RANSAC, then least squares): unit normal towards the camera, a point
    on it, and the fraction of points within ``tol``."""
    if len(points) < 50:
        raise MarkerlessError(f"only {len(points)} valid depth pixels: nothing to calibrate from")
    p = points[rng.choice(len(points), 3000, replace=False)] if len(points) > 3000 else points
    i = rng.integers(0, len(p), (iters, 3))
    a = p[i[:, 0]]
    n = np.cross(p[i[:, 1]] - a, p[i[:, 2]] - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    n, a = n[ok] / norm[ok, None], a[ok]
    dist = np.abs(np.einsum("hni,hi->hn", p[None] - a[:, None], n))
    best = int(np.argmax((dist < tol).sum(1)))
    inl = p[dist[best] < tol]
    centre = inl.mean(0)
    _, vec = np.linalg.eigh((inl - centre).T @ (inl - centre))
    normal = vec[:, 0]
    if normal @ centre > 0:  # towards the camera, i.e. up when the camera looks down on it
        normal = -normal
    return normal, centre, len(inl) / len(p)


def _moving(clouds_px: list[np.ndarray], depths: list[np.ndarray], posed: list, intrinsics, tau: float = 0.03):
    """Per frame: the depth points that came closer than in another frame (the moving robot, seen
    from a fixed camera), and the mesh points that are not where any mesh point of that other
    frame is (what moved)."""
    reg = registration()
    sub = [p[::3] for p, _ in posed]
    trees = [reg.KdTree(p) for p in sub]
    s_pts, m_pts = [], []
    for k, dk in enumerate(depths):
        mask = np.zeros(dk.shape, bool)
        moved = np.zeros(len(sub[k]), bool)
        for j, dj in enumerate(depths):
            if j == k:
                continue
            mask |= (dk > 0) & (dk < np.where(dj > 0, dj, np.inf) - tau)
            _, sq = trees[j].batch_nearest_neighbor_search(sub[k])
            moved |= np.asarray(sq) > tau**2
        s_pts.append(clouds_px[k][mask.reshape(-1)])
        m_pts.append(sub[k][moved])
    return s_pts, m_pts


def _vote_translation(r: np.ndarray, s_pts, m_pts, bin_m: float = 0.03) -> tuple[np.ndarray, int]:
    """The translation most pairs (camera point, rotated model point) of the same frame agree on."""
    votes = np.concatenate([(s[:, None, :] - (m @ r.T)[None]).reshape(-1, 3) for s, m in zip(s_pts, m_pts) if len(s) and len(m)])
    q = np.floor(votes / bin_m).astype(np.int64) + 1024
    key = (q[:, 0] * 2048 + q[:, 1]) * 2048 + q[:, 2]
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    b = int(np.argmax(cnt))
    return votes[inv == b].mean(0), int(cnt[b])


def _score(t_cam_from_base, posed_sub, depths, intrinsics, tau: float = 0.03) -> float:
    """Posed mesh points rendered into the depth images: +1 where the depth agrees, -1 where the
    camera sees farther (free space where the robot should be); occluded points count 0."""
    h, w = depths[0].shape
    total = 0.0
    for (p, n), d in zip(posed_sub, depths):
        vis = visible(p, n, t_cam_from_base, intrinsics, h, w)
        if not len(vis):
            continue
        uv, z = geo.project(geo.transform_points(t_cam_from_base, p[vis]), intrinsics)
        obs = d[np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)]
        r = np.where(obs > 0, obs - z, np.inf)
        total += np.sum(np.abs(r) < tau) - np.sum(r > tau)
    return float(total)


def table_plane(frame: Frame, intrinsics, seed: int = 0) -> tuple[np.ndarray, np.ndarray, float]:
    """The dominant plane of a depth frame (the table, or the floor), camera frame: its unit normal
    (towards the camera), a point on it and the fraction of depth pixels on it."""
    return _fit_plane(_cloud(frame.depth, np.asarray(intrinsics, np.float64)), np.random.default_rng(seed))


def coarse_search(frames: Sequence[Frame], intrinsics, robot: RobotMesh, config: MarkerlessConfig | None = None,
                  posed: list | None = None, plane=None) -> list[tuple[float, np.ndarray]]:  # fmt: skip
    """Candidate ``T_cam_from_base`` (best first, as ``(score, pose)``) from the table plane, the
    moving robot and a yaw search (module docstring, step 2)."""
    cfg = config or MarkerlessConfig()
    rng = np.random.default_rng(cfg.seed)
    intrinsics = np.asarray(intrinsics, dtype=np.float64)
    posed = posed if posed is not None else [robot.pose(f.joints) for f in frames]
    depths = [geo.depth_from_mm(f.depth).astype(np.float64) for f in frames]
    for d in depths:
        d[d > MAX_DEPTH_M] = 0.0
    px = [geo.depth_to_points(d, intrinsics)[0] for d in depths]
    up, on_plane, frac = plane if plane is not None else table_plane(frames[0], intrinsics, cfg.seed)
    if frac < 0.15:
        raise MarkerlessError(
            f"frame {frames[0].index}: no table or floor in view (the largest plane holds {100 * frac:.0f}% of the "
            "depth pixels); the coarse start needs one: give a start estimate instead"
        )
    s_pts, m_pts = _moving(px, depths, posed, intrinsics) if len(frames) > 1 else ([], [])
    if sum(len(s) for s in s_pts) < 50 or sum(len(m) for m in m_pts) < 50:
        # One frame, or an arm that hardly moved: everything above the table stands in.
        s_pts, m_pts = [], []
        for p, d in zip(px, depths):
            height = (p - on_plane) @ up
            s_pts.append(p[(d.reshape(-1) > 0) & (height > 0.02) & (height < 1.5)])
        m_pts = [p[::3] for p, _ in posed]
    s_sub = [s[rng.choice(len(s), min(60, len(s)), replace=False)] if len(s) else s for s in s_pts]
    m_sub = [m[rng.choice(len(m), min(400, len(m)), replace=False)] if len(m) else m for m in m_pts]
    if sum(len(s) for s in s_sub) < 10:
        raise MarkerlessError(f"frame {frames[0].index}: nothing stands on the table in view: is the robot in view?")
    a = np.cross(up, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 0.1:
        a = np.cross(up, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    posed_sub = [(p[::8], n[::8]) for p, n in posed]
    out = []
    for psi in np.linspace(0.0, 2 * np.pi, cfg.n_azimuth, endpoint=False):
        x = np.cos(psi) * a + np.sin(psi) * b
        r = np.stack([x, np.cross(up, x), up], axis=1)  # columns: the base axes seen from the camera
        t, _ = _vote_translation(r, s_sub, m_sub)
        pose = geo.make_pose(r, t)
        out.append((_score(pose, posed_sub, depths, intrinsics), float(psi), pose))
    out.sort(key=lambda c: -c[0])
    # Distinct candidates: neighbouring yaws of one basin count once.
    chosen: list[tuple[float, float, np.ndarray]] = []
    for c in out:
        if all(abs((c[1] - o[1] + np.pi) % (2 * np.pi) - np.pi) > np.radians(25) for o in chosen):
            chosen.append(c)
    return [(s, p) for s, _, p in chosen]


# ---------------------------------------------------------------- refinement


@dataclass
class _Refined:
    pose: np.ndarray  # T_cam_from_base
    residual_mm: float
    inlier_fraction: float
    per_frame: list[int]  # depth points near the predicted robot, per frame
    points: int
    converged: bool


def _sets(posed, clouds, trees, t_base_from_cam, intrinsics, shape, crop: float, depths=None):
    """Per frame: the visible mesh points (a small_gicp cloud with normals, and its tree) and the
    depth points within ``crop`` of the posed robot (camera frame). With ``depths`` (metres), mesh
    points behind something the camera sees more than ``crop`` in front of them (an object in the
    gripper, another link) are not visible either."""
    reg = registration()
    h, w = shape
    t_cam_from_base = geo.pose_inv(t_base_from_cam)
    out = []
    for k, ((p, n), cloud, tree) in enumerate(zip(posed, clouds, trees)):
        vis = visible(p, n, t_cam_from_base, intrinsics, h, w)
        if depths is not None and len(vis):
            uv, z = geo.project(geo.transform_points(t_cam_from_base, p[vis]), intrinsics)
            seen = depths[k][np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)]
            vis = vis[(seen <= 0) | (seen > z - crop)]
        target = reg.PointCloud(p[vis]) if len(vis) >= 20 else None
        ttree = None
        if target is not None:
            ttree = reg.KdTree(target)
            reg.estimate_normals(target, ttree, num_neighbors=10)
        cb = geo.transform_points(t_base_from_cam, cloud)
        lo, hi = p.min(0) - crop, p.max(0) + crop
        box = np.flatnonzero(np.all((cb >= lo) & (cb <= hi), axis=1))  # far points make the tree slow
        near = box[:0]
        if len(box):
            _, sq = tree.batch_nearest_neighbor_search(cb[box])
            near = box[np.asarray(sq) < crop**2]
        out.append((target, ttree, cloud[near]))
    return out


def refine(frames: Sequence[Frame], intrinsics, robot: RobotMesh, start: np.ndarray, config: MarkerlessConfig | None = None,
           posed: list | None = None, plane=None) -> _Refined:  # fmt: skip
    """Multi-frame robust point-to-plane ICP from ``start`` (T_cam_from_base; module docstring, step 3).
    The depth points on the table plane (``plane``, else fitted to the first frame) are left out:
    near the gripper they would pull the fingers onto the table."""
    reg = registration()
    cfg = config or MarkerlessConfig()
    intrinsics = np.asarray(intrinsics, dtype=np.float64)
    shape = np.shape(frames[0].depth)
    posed = posed if posed is not None else [robot.pose(f.joints) for f in frames]
    clouds = [_cloud(f.depth, intrinsics) for f in frames]
    depths = [geo.depth_from_mm(f.depth).astype(np.float64) for f in frames] if cfg.occlusion else None
    if plane is None:
        try:
            plane = table_plane(frames[0], intrinsics, cfg.seed)
        except MarkerlessError:
            plane = None
    if plane is not None and plane[2] >= 0.15:
        up, on_plane, _ = plane
        clouds = [c[np.abs((c - on_plane) @ up) > cfg.plane_margin] for c in clouds]
    trees = [reg.KdTree(p) for p, _ in posed]
    t_bc = geo.pose_inv(np.asarray(start, dtype=np.float64))
    delta = np.full(6, np.inf)
    for dc, crop in cfg.stages:
        for it in range(cfg.iterations):
            if it % cfg.refresh_every == 0:
                sets = _sets(posed, clouds, trees, t_bc, intrinsics, shape, crop, depths)
            hess, grad, inliers = np.zeros((6, 6)), np.zeros(6), 0
            for target, ttree, src in sets:
                if target is None or len(src) < 10:
                    continue  # small_gicp wants points on both sides
                r = reg.align(target, reg.PointCloud(src), ttree, init_T_target_source=t_bc, registration_type="PLANE_ICP",
                              max_correspondence_distance=dc, max_iterations=1)  # fmt: skip
                hess += r.H
                grad += np.asarray(r.b).ravel()
                inliers += r.num_inliers
            if inliers < 6:
                break
            delta = np.linalg.solve(hess + 1e-6 * np.eye(6), -grad)
            t_bc = t_bc @ geo.se3_exp(delta)
            if np.linalg.norm(delta[:3]) < 1e-4 and np.linalg.norm(delta[3:]) < 1e-4:
                break
    converged = bool(np.all(np.isfinite(delta)) and np.linalg.norm(delta[:3]) < 1e-3 and np.linalg.norm(delta[3:]) < 1e-3)
    # The fit's quality at the end: the last stage's crop and correspondence distance.
    dc, crop = cfg.stages[-1]
    sets = _sets(posed, clouds, trees, t_bc, intrinsics, shape, crop, depths)
    per_frame, res, n_in, n_src = [], [], 0, 0
    for target, ttree, src in sets:
        per_frame.append(len(src))
        if target is None or not len(src):
            continue
        sb = geo.transform_points(t_bc, src)
        idx, sq = ttree.batch_nearest_neighbor_search(sb)
        idx, sq = np.asarray(idx), np.asarray(sq)
        ok = (idx >= 0) & (sq < dc**2)
        normals = np.asarray(target.normals())[idx[ok], :3]
        tp = np.asarray(target.points())[idx[ok], :3]
        res.append(np.einsum("ni,ni->n", sb[ok] - tp, normals))
        n_in += int(ok.sum())
        n_src += len(src)
    r = np.concatenate(res) if res else np.zeros(0)
    residual = float(1000 * np.sqrt(np.mean(r**2))) if len(r) else float("inf")
    return _Refined(geo.pose_inv(t_bc), residual, n_in / max(n_src, 1), per_frame, n_src, converged)


# ---------------------------------------------------------------- the fit


def fit(frames: Sequence[Frame], intrinsics, robot: RobotMesh | None = None, start: np.ndarray | None = None,
        config: MarkerlessConfig | None = None) -> FitResult:  # fmt: skip
    """``T_cam_from_base`` of a fixed camera from depth frames and joint positions (module docstring).

    ``start``: a first estimate (T_cam_from_base, 4x4, e.g. a calib_est run's); None: the coarse
    search. Raises :class:`MarkerlessError` with one line for a frame without the robot in view
    and for a fit that does not converge."""
    t0, c0 = time.perf_counter(), time.process_time()
    cfg = config or MarkerlessConfig()
    registration()
    robot = robot or RobotMesh.panda(cfg.spacing)
    _check_frames(frames, intrinsics, robot.n_joints)
    intrinsics = np.asarray(intrinsics, dtype=np.float64)
    posed = [robot.pose(f.joints) for f in frames]
    plane = table_plane(frames[0], intrinsics, cfg.seed) if start is None else None
    if start is not None:
        start = np.asarray(start, dtype=np.float64)
        try:
            geo.check_camera_pose(start, None)
        except ValueError as e:
            raise MarkerlessError(f"the start estimate: {e}") from None
        candidates = [start]
    else:
        candidates = [p for _, p in coarse_search(frames, intrinsics, robot, cfg, posed, plane)][: cfg.hypotheses]
    best, which = None, 0
    for i, cand in enumerate(candidates):
        r = refine(frames, intrinsics, robot, cand, cfg, posed, plane)
        good = r.converged and r.inlier_fraction >= cfg.min_inlier_fraction and r.residual_mm <= cfg.max_residual_mm
        if best is None or (good, r.inlier_fraction * sum(r.per_frame)) > best[0]:
            best, which = ((good, r.inlier_fraction * sum(r.per_frame)), r), i
        if good:
            break
    (good, _), r = best
    unseen = [(f.index, n) for f, n in zip(frames, r.per_frame) if n < cfg.min_points]
    if good and unseen:
        i, n = unseen[0]
        raise RobotNotInView(
            f"frame {i}: the robot is not in view (only {n} depth points near the predicted robot, need {cfg.min_points}); "
            "calibrate from other frames", i,
        )  # fmt: skip
    if not good:
        if len(unseen) == len(frames):
            i, n = unseen[0]
            raise RobotNotInView(
                f"frame {i}: the robot is not in view (only {n} depth points near the predicted robot, need {cfg.min_points})", i
            )
        why = "the steps did not settle" if not r.converged else (
            f"inlier fraction {r.inlier_fraction:.2f} < {cfg.min_inlier_fraction}" if r.inlier_fraction < cfg.min_inlier_fraction
            else f"residual {r.residual_mm:.1f} mm > {cfg.max_residual_mm} mm")  # fmt: skip
        raise MarkerlessError(
            f"the fit did not converge from {'the given start' if start is not None else f'{len(candidates)} coarse candidates'} "
            f"({why}); try more or other frames"
        )
    return FitResult(
        calib=[float(x) for x in geo.pose_to_calib(r.pose)], residual_mm=r.residual_mm, inlier_fraction=r.inlier_fraction,
        frames=len(frames), frame_indices=[int(f.index) for f in frames], points=r.points,
        wall_s=time.perf_counter() - t0, cpu_s=time.process_time() - c0,
        start="given" if start is not None else "coarse search", hypothesis=which, per_frame_points=r.per_frame,
    )  # fmt: skip


# ---------------------------------------------------------------- stores, the picture, the command


def select_frames(n: int, k: int) -> list[int]:
    """``k`` frame numbers spread evenly over an episode of ``n`` (first and last included)."""
    if k < 1:
        raise MarkerlessError(f"--frames must be at least 1, got {k}")
    return sorted({round(float(x)) for x in np.linspace(0, n - 1, min(k, n))})


def parse_episodes(text: str | None, n: int) -> list[int]:
    """``"0,3,5-9"`` (or None: all) as a list of episode indices, each checked against ``n``."""
    if text is None:
        return list(range(n))
    out: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            a, _, b = part.partition("-")
            lo, hi = int(a), int(b) if b else int(a)
        except ValueError:
            raise MarkerlessError(f"--episodes takes indices and ranges like 0,3,5-9, got {text!r}") from None
        if not 0 <= lo <= hi < n:
            raise MarkerlessError(f"--episodes {part}: the store has episodes 0-{n - 1}")
        out += [e for e in range(lo, hi + 1) if e not in out]
    return out


def store_frames(root, episode: int, frames: int | Sequence[int] = 4, path: str | Path = "the store"
                 ) -> tuple[list[Frame], np.ndarray, list[np.ndarray]]:  # fmt: skip
    """Frames of a store's episode (``frames``: how many, spread evenly, or which), its intrinsics
    and the RGB of those frames (for the picture). The store must have data/joints."""
    from anyview.data.store import require_joints

    require_joints(root, path)
    ends = np.asarray(root["meta/episode_ends"][:])
    a, b = (int(ends[episode - 1]) if episode else 0), int(ends[episode])
    idx = select_frames(b - a, frames) if isinstance(frames, (int, np.integer)) else [int(i) for i in frames]
    if any(not 0 <= i < b - a for i in idx):
        raise MarkerlessError(f"episode {episode} has frames 0-{b - a - 1}, not {idx}")
    depth, joints = root["data/depth"], root["data/joints"]
    out = [Frame(np.asarray(depth[a + i]), np.asarray(joints[a + i], np.float64), i) for i in idx]
    rgb = [np.asarray(root["data/rgb"][a + i]) for i in idx]
    return out, np.asarray(root["meta/intrinsics"][episode], np.float64), rgb


def draw_estimate(rgb: np.ndarray, joints, t_cam_from_base, intrinsics, robot: RobotMesh, scale: int = 4,
                  caption: str = "") -> np.ndarray:  # fmt: skip
    """The RGB frame (upscaled) with the robot's posed, visible mesh points drawn through the
    estimate: on the robot when the calibration is right."""
    import cv2

    img = np.ascontiguousarray(np.kron(rgb, np.ones((scale, scale, 1), np.uint8)))
    h, w = rgb.shape[:2]
    p, n = robot.pose(joints)
    vis = visible(p, n, t_cam_from_base, intrinsics, h, w)[::3]
    uv, _ = geo.project_base_points(p[vis], t_cam_from_base, intrinsics)
    for u, v in np.rint((uv + 0.5) * scale - 0.5).astype(int):
        cv2.circle(img, (int(u), int(v)), max(1, scale // 4), (0, 255, 0), -1, cv2.LINE_AA)
    if caption:
        cv2.putText(img, caption, (3, 12), cv2.FONT_HERSHEY_PLAIN, 0.8, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def calibrate_store(dataset: str | Path, episodes: str | Sequence[int] | None = None, frames: int = 4,
                    config: MarkerlessConfig | None = None, progress: bool = True, picture: int = 16):  # fmt: skip
    """Fit every chosen episode of a store; returns the results (JSON-ready) and the picture's
    tiles (up to ``picture`` episodes). Any episode that fails raises, naming it."""
    from tqdm import tqdm

    from anyview.data.store import open_store, require_joints

    cfg = config or MarkerlessConfig()
    registration()
    root = open_store(dataset)
    require_joints(root, dataset)
    n = int(root["meta/episode_ends"].shape[0])
    chosen = parse_episodes(episodes, n) if episodes is None or isinstance(episodes, str) else list(episodes)
    if not chosen:
        raise MarkerlessError(f"{dataset}: no episodes to calibrate")
    robot = RobotMesh.panda(cfg.spacing)
    rows, tiles = [], []
    for e in tqdm(chosen, desc="markerless", unit="ep", disable=not progress):
        fr, intr, rgb = store_frames(root, e, frames, dataset)
        r, skipped = fit_episode(fr, intr, robot, cfg, where=f"{dataset} episode {e}")
        keep = [k for k, f in enumerate(fr) if f.index not in skipped]
        fr, rgb = [fr[k] for k in keep], [rgb[k] for k in keep]
        rows.append({"episode": int(e), "seed": int(root["meta/seed"][e]), **r.as_dict(), "frames_skipped": skipped})
        if len(tiles) < picture:  # the frame that shows most of the robot
            k = int(np.argmax(r.per_frame_points))
            tiles.append(draw_estimate(rgb[k], fr[k].joints, r.extrinsics, intr, robot, caption=f"ep {e} {r.residual_mm:.1f}mm"))
    return rows, tiles


def fit_episode(frames: list[Frame], intrinsics, robot: RobotMesh, config: MarkerlessConfig | None = None,
                where: str = "", start: np.ndarray | None = None) -> tuple[FitResult, list[int]]:  # fmt: skip
    """:func:`fit` on frames chosen by count rather than by hand: a frame that does not show the
    robot (the arm at its start pose can be mostly out of frame) is left out and the rest refitted,
    as long as one is left. Returns the fit and the skipped frames' indices; other refusals raise,
    prefixed with ``where``."""
    skipped: list[int] = []
    frames = list(frames)
    while True:
        try:
            return fit(frames, intrinsics, robot, start=start, config=config), skipped
        except RobotNotInView as err:
            if len(frames) == 1:
                raise MarkerlessError(f"{where}: {err}" if where else str(err)) from None
            skipped.append(err.frame)
            frames = [f for f in frames if f.index != err.frame]
        except MarkerlessError as err:
            raise MarkerlessError(f"{where}: {err}" if where else str(err)) from None


def tile_grid(tiles: list[np.ndarray], cols: int = 4) -> np.ndarray:
    rows = -(-len(tiles) // cols)
    cols = min(cols, len(tiles))
    tiles = tiles + [np.zeros_like(tiles[0])] * (rows * cols - len(tiles))
    framed = [np.pad(t, ((1, 1), (1, 1), (0, 0)), constant_values=255) for t in tiles]
    return np.vstack([np.hstack(framed[r * cols : (r + 1) * cols]) for r in range(rows)])


def _import_recording(src: str | Path, out: Path) -> Path:
    """A recordings folder (docs/real_robot.md, with joints.npy per episode) as a temporary store,
    centre-cropped to square at the recorded resolution."""
    from anyview.data.importer import RGB_SUFFIXES, import_folder, read_rgb

    src = Path(src)
    frames = sorted(p for p in src.glob("episode_*/rgb/*") if p.suffix.lower() in RGB_SUFFIXES) if src.is_dir() else []
    size = min(read_rgb(frames[0]).shape[:2]) if frames else None  # else import_folder names what is missing
    import_folder(src, out, image_size=size, progress=False)
    return out


def run_cli(args) -> int:
    """``anyview calibrate --markerless --dataset STORE --out OUT.json [--episodes ...] [--frames K]``:
    OUT.json and OUT.png (the posed robot drawn over the frame of each episode that shows most of
    it, up to 16 episodes), written only
    when every episode fitted."""
    import tempfile

    from anyview.gallery import save_png

    recording = getattr(args, "recording", None)
    if bool(args.dataset) == bool(recording):
        raise MarkerlessError("--markerless needs one of --dataset STORE (a store with data/joints) or --recording DIR")
    out = Path(args.out)
    if out.suffix.lower() != ".json":
        raise MarkerlessError(f"--out must be a .json file, got {out}")
    with tempfile.TemporaryDirectory(prefix="anyview-markerless-") as tmpdir:
        dataset = args.dataset or _import_recording(recording, Path(tmpdir) / "recording.zarr")
        rows, tiles = calibrate_store(dataset, args.episodes, args.frames)
    result = {
        "dataset": str(args.dataset or recording),
        "method": "markerless: table plane + moving-robot Hough vote, then multi-frame point-to-plane ICP (small_gicp)",
        "frames_per_episode": int(args.frames),
        "episodes": rows,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    picture = save_png(out.with_suffix(".png"), tile_grid(tiles))
    tmp.replace(out)
    res = np.array([r["residual_mm"] for r in rows])
    cpu = np.array([r["cpu_s"] for r in rows])
    print(
        f"calibrated {len(rows)} episodes from {args.frames} frames each: residual {np.median(res):.2f} mm median "
        f"(max {res.max():.2f}), {np.mean(cpu):.2f} s CPU per episode; wrote {out} and {picture}"
    )
    return 0
