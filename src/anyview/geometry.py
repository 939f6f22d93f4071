"""Poses, quaternions, look-at and pinhole projection: the one place for anyview's 3-D math.

Conventions (SPEC §3):
- quaternions are ``[w, x, y, z]``, normalised, returned with ``w >= 0``;
- a pose ``T_a_from_b`` is a 4x4 matrix mapping points in frame ``b`` to frame ``a``;
- cameras follow OpenCV: x right, y down, z forward; extrinsics are ``T_cam_from_base``;
- intrinsics are ``[fx, fy, cx, cy]`` in pixels, pixel centres at integer coordinates,
  ``u = fx * x / z + cx``, ``v = fy * y / z + cy``, pixel (0, 0) at the top-left.

Every function accepts leading batch dimensions where that makes sense.

Everything here is numpy, except the batched torch back-projection :func:`depth_to_base_points`
that the networks and the background removal share, and :func:`plane_depth` beside it (torch is
imported by them only, so the simulator's processes, which use the rest, never load torch
through this module).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from torch import Tensor

Array = NDArray[np.float64]

# ---------------------------------------------------------------- quaternions


def quat_normalize(q: ArrayLike) -> Array:
    """Unit quaternion with ``w >= 0`` (q and -q are the same rotation; we store one)."""
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise ValueError("cannot normalise a zero quaternion")
    q = q / n
    return np.where(q[..., :1] < 0, -q, q)


def quat_mul(a: ArrayLike, b: ArrayLike) -> Array:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: ArrayLike) -> Array:
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_mat(q: ArrayLike) -> Array:
    """Rotation matrix of a (not necessarily unit) quaternion."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    r = np.stack(quat_to_mat_entries(*np.moveaxis(q, -1, 0)), axis=-1)
    return r.reshape(q.shape[:-1] + (3, 3))


def quat_to_mat_entries(w, x, y, z) -> list:
    """The nine row-major entries of the rotation of a unit quaternion, as plain arithmetic on
    its components: numpy in :func:`quat_to_mat`, torch in :func:`quat_to_mat_torch`, one formula
    for both."""
    return [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip


def mat_to_quat(r: ArrayLike) -> Array:
    """Quaternion (``w >= 0``) of a rotation matrix, by Shepperd's method (stable for all angles)."""
    r = np.asarray(r, dtype=np.float64)
    batch = r.shape[:-2]
    m = r.reshape(-1, 3, 3)
    out = np.empty((m.shape[0], 4))
    for i, a in enumerate(m):
        tr = a[0, 0] + a[1, 1] + a[2, 2]
        # Pick the largest of 4w², 4x², 4y², 4z² to divide by: no cancellation near 180°.
        k = int(np.argmax([tr, a[0, 0], a[1, 1], a[2, 2]]))
        if k == 0:
            s = 2.0 * np.sqrt(max(1.0 + tr, 1e-300))
            q = [0.25 * s, (a[2, 1] - a[1, 2]) / s, (a[0, 2] - a[2, 0]) / s, (a[1, 0] - a[0, 1]) / s]
        elif k == 1:
            s = 2.0 * np.sqrt(max(1.0 + a[0, 0] - a[1, 1] - a[2, 2], 1e-300))
            q = [(a[2, 1] - a[1, 2]) / s, 0.25 * s, (a[0, 1] + a[1, 0]) / s, (a[0, 2] + a[2, 0]) / s]
        elif k == 2:
            s = 2.0 * np.sqrt(max(1.0 + a[1, 1] - a[0, 0] - a[2, 2], 1e-300))
            q = [(a[0, 2] - a[2, 0]) / s, (a[0, 1] + a[1, 0]) / s, 0.25 * s, (a[1, 2] + a[2, 1]) / s]
        else:
            s = 2.0 * np.sqrt(max(1.0 + a[2, 2] - a[0, 0] - a[1, 1], 1e-300))
            q = [(a[1, 0] - a[0, 1]) / s, (a[0, 2] + a[2, 0]) / s, (a[1, 2] + a[2, 1]) / s, 0.25 * s]
        out[i] = q
    return quat_normalize(out).reshape(batch + (4,))


def quat_from_rotvec(v: ArrayLike) -> Array:
    """Quaternion of an axis-angle vector (axis * angle in radians)."""
    v = np.asarray(v, dtype=np.float64)
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(h)/angle -> 1/2 as angle -> 0; the series avoids 0/0.
    small = angle < 1e-8
    scale = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / np.where(small, 1.0, angle))
    return quat_normalize(np.concatenate([np.cos(half), v * scale], axis=-1))


def quat_to_rotvec(q: ArrayLike) -> Array:
    """Axis-angle vector of a quaternion, angle in [0, pi]."""
    q = quat_normalize(q)
    w = np.clip(q[..., :1], -1.0, 1.0)
    xyz = q[..., 1:]
    s = np.linalg.norm(xyz, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, w)
    small = s < 1e-8
    scale = np.where(small, 2.0 / np.maximum(w, 1e-12), angle / np.where(small, 1.0, s))
    return xyz * scale


# ---------------------------------------------------------------- poses


def make_pose(rotation: ArrayLike, translation: ArrayLike) -> Array:
    """4x4 pose from a 3x3 rotation (or a wxyz quaternion) and a translation."""
    rotation = np.asarray(rotation, dtype=np.float64)
    if rotation.shape[-1] == 4 and rotation.ndim >= 1 and rotation.shape[-2:] != (3, 3):
        rotation = quat_to_mat(rotation)
    translation = np.asarray(translation, dtype=np.float64)
    batch = np.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
    t = np.zeros(batch + (4, 4))
    t[..., :3, :3] = rotation
    t[..., :3, 3] = translation
    t[..., 3, 3] = 1.0
    return t


def pose_inv(t: ArrayLike) -> Array:
    """Inverse of a rigid pose, using R^T rather than a general matrix inverse."""
    t = np.asarray(t, dtype=np.float64)
    r = t[..., :3, :3]
    rt = np.swapaxes(r, -1, -2)
    out = np.zeros_like(t)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, t[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def transform_points(t: ArrayLike, points: ArrayLike) -> Array:
    """Apply pose ``t`` (4x4) to points ``[..., 3]``."""
    t = np.asarray(t, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    return p @ t[:3, :3].T + t[:3, 3]


def skew(v: ArrayLike) -> Array:
    """The 3x3 cross-product matrix ``[v]_x`` (``skew(a) @ b == cross(a, b)``)."""
    x, y, z = np.asarray(v, dtype=np.float64)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def se3_exp(twist: ArrayLike) -> Array:
    """4x4 pose of a twist ``[w (rotation vector, 3), v (3)]``, rotation first: ``R = exp([w]_x)``,
    ``t = V(w) v`` with SO(3)'s left Jacobian ``V``. The increment convention of small_gicp's
    optimisers (``T <- T @ se3_exp(delta)``), which :mod:`anyview.markerless` sums over frames."""
    a = np.asarray(twist, dtype=np.float64)
    w, v = a[:3], a[3:]
    r = quat_to_mat(quat_from_rotvec(w))
    theta = float(np.linalg.norm(w))
    if theta < 1e-10:
        return make_pose(r, r @ v)
    k = skew(w)
    jac = np.eye(3) + (1.0 - np.cos(theta)) / theta**2 * k + (theta - np.sin(theta)) / theta**3 * (k @ k)
    return make_pose(r, jac @ v)


def rotation_angle_deg(r_a: ArrayLike, r_b: ArrayLike) -> float:
    """The angle (degrees) of the rotation between two rotation matrices (or poses' rotations)."""
    a = np.asarray(r_a, dtype=np.float64)[..., :3, :3]
    b = np.asarray(r_b, dtype=np.float64)[..., :3, :3]
    c = (np.trace(a @ b.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def task_space_error(t_est: ArrayLike, t_true: ArrayLike, points_base: ArrayLike) -> float:
    """Mean distance (metres) between base-frame points mapped into the camera through an
    estimated and the true ``T_cam_from_base``: what a calibration error does to the points a
    policy works at (e.g. a task's workspace corners and centre)."""
    p = np.asarray(points_base, dtype=np.float64)
    d = transform_points(t_est, p) - transform_points(t_true, p)
    return float(np.linalg.norm(d, axis=-1).mean())


def pose_to_calib(t_cam_from_base: ArrayLike) -> Array:
    """The 7-D calibration vector ``[tx, ty, tz, qw, qx, qy, qz]`` of ``T_cam_from_base``."""
    t = np.asarray(t_cam_from_base, dtype=np.float64)
    return np.concatenate([t[..., :3, 3], mat_to_quat(t[..., :3, :3])], axis=-1)


def calib_to_pose(calib: ArrayLike) -> Array:
    """``T_cam_from_base`` from a 7-D calibration vector."""
    c = np.asarray(calib, dtype=np.float64)
    if c.shape[-1] != 7:
        raise ValueError(f"a calibration vector has 7 entries, got shape {c.shape}")
    return make_pose(quat_to_mat(c[..., 3:]), c[..., :3])


# ---------------------------------------------------------------- calibration error

_LENGTH_UNITS = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
_ANGLE_UNITS = {"deg": 1.0, "rad": 180.0 / np.pi}


def _with_unit(text: str, units: dict[str, float], what: str, spec: str) -> float:
    t = text.strip().lower()
    for unit in sorted(units, key=len, reverse=True):  # "mm" before "m"
        if t.endswith(unit):
            try:
                v = float(t[: -len(unit)]) * units[unit]
            except ValueError:
                break
            if not np.isfinite(v) or v < 0:
                break
            return v
    if t in ("0", "0.0"):
        return 0.0
    raise ValueError(f"calibration error {spec!r}: its {what} {text.strip()!r} needs a number >= 0 and a unit "
                     f"({', '.join(units)}), e.g. 1cm,1deg")  # fmt: skip


def parse_calib_error(spec: str) -> tuple[float, float]:
    """``"1cm,1deg"`` -> ``(0.01, 1.0)``: a rigid calibration error's size as (metres, degrees).
    Lengths in mm / cm / m, angles in deg / rad; a unit is required (``0`` alone excepted), so
    ``1,1`` is refused rather than read as a metre."""
    parts = str(spec).split(",")
    if len(parts) != 2:
        raise ValueError(f"calibration error {spec!r}: give a translation and a rotation, e.g. 1cm,1deg")
    return _with_unit(parts[0], _LENGTH_UNITS, "translation", spec), _with_unit(parts[1], _ANGLE_UNITS, "rotation", spec)


def calib_error_size(spec: str | None, flag: str) -> tuple[float, float] | None:
    """:func:`parse_calib_error` of a user's setting ``flag`` (None: no error), a bad one refused
    with one line naming the flag."""
    if spec is None:
        return None
    from anyview.errors import BadConfigError

    try:
        return parse_calib_error(spec)
    except ValueError as e:
        raise BadConfigError(f"{flag}: {e}") from None


def random_unit_vectors(rng: np.random.Generator, n: int) -> Array:
    """``n`` directions uniform on the sphere [n, 3]."""
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def calib_with_error(calib: ArrayLike, shift: ArrayLike, rotvec: ArrayLike) -> Array:
    """The calibration [..., 7] a camera is told when it is believed displaced from where it is:
    its centre moved by ``shift`` [..., 3] (base frame, metres) and its orientation turned by
    ``rotvec`` [..., 3] (base frame, about its own centre). A bumped or hurriedly calibrated
    camera is wrong this way; ``|shift|`` and ``|rotvec|`` are the error's sizes exactly."""
    r_bc = np.swapaxes(calib_to_pose(calib)[..., :3, :3], -1, -2)
    centre = camera_centre(calib) + np.asarray(shift, np.float64)
    r_cb_told = np.swapaxes(quat_to_mat(quat_from_rotvec(rotvec)) @ r_bc, -1, -2)
    return pose_to_calib(make_pose(r_cb_told, -np.einsum("...ij,...j->...i", r_cb_told, centre)))


def camera_centre(calib: ArrayLike) -> Array:
    """The camera's centre in the base frame [..., 3] from its calibration [..., 7]."""
    t = calib_to_pose(calib)
    return -np.einsum("...ji,...j->...i", t[..., :3, :3], t[..., :3, 3])


def camera_placement(calib: ArrayLike, intrinsics: ArrayLike, height: int, around: ArrayLike) -> dict[str, float]:
    """Where a camera stands relative to the point ``around`` (base frame), in a view space's own
    terms: distance (m), azimuth about the base z axis from +x and elevation above the horizontal
    through ``around`` (degrees, as :class:`~anyview.sim.camera.Shell` draws them), and its
    vertical field of view (degrees) from ``fy`` and the image ``height``."""
    d = camera_centre(calib) - np.asarray(around, np.float64)
    r = float(np.linalg.norm(d))
    fy = float(np.asarray(intrinsics, np.float64)[1])
    return {"distance_m": r, "azimuth_deg": float(np.degrees(np.arctan2(d[1], d[0]))),
            "elevation_deg": float(np.degrees(np.arcsin(d[2] / r))) if r > 0 else 0.0,
            "fovy_deg": float(np.degrees(2.0 * np.arctan(0.5 * height / fy)))}  # fmt: skip


def check_camera_pose(extrinsics: ArrayLike | None, calib: ArrayLike | None, tol: float = 1e-4) -> None:
    """Raise ``ValueError`` naming what is wrong with a camera's calibration: ``extrinsics``
    (T_cam_from_base, 4x4) that is not a rigid transform, a ``calib`` (7) whose quaternion is not
    of unit norm (to 1e-3), or the two describing different poses (to ``tol``, metres and rotation
    entries). Either may be None. Nothing is normalised here: callers that store the pose decide
    that, and a server that must reproduce an evaluation bit for bit keeps the values as given."""
    if extrinsics is not None:
        ext = np.asarray(extrinsics, dtype=np.float64)
        r = ext[:3, :3]
        rigid = np.allclose(ext[3], [0, 0, 0, 1], atol=1e-6) and np.allclose(r.T @ r, np.eye(3), atol=1e-3)
        if not rigid or np.linalg.det(r) <= 0:
            raise ValueError("'extrinsics' is not a rigid transform (rotation + translation, last row 0 0 0 1)")
    if calib is not None:
        cal = np.asarray(calib, dtype=np.float64)
        if abs(np.linalg.norm(cal[3:]) - 1.0) > 1e-3:
            raise ValueError(f"'calib' quaternion (entries 3-6) has norm {np.linalg.norm(cal[3:]):.4g}, not 1")
        if extrinsics is not None and not np.allclose(calib_to_pose(cal), ext, atol=tol):
            raise ValueError("'calib' and 'extrinsics' describe different poses")


# ---------------------------------------------------------------- cameras


def look_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> Array:
    """``T_base_from_cam`` of an OpenCV camera at ``eye`` whose optical axis passes ``target``.

    The image's x axis is kept horizontal (perpendicular to ``up``), so "up" in the world is
    "up" in the picture. Looking straight along ``up`` is ambiguous; then the world x axis
    decides the image's vertical.
    """
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    z = target - eye
    dist = np.linalg.norm(z)
    if dist < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    z = z / dist
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)  # completes a right-handed frame with y pointing "down"
    return make_pose(np.stack([x, y, z], axis=1), eye)


def intrinsics_from_fovy(fovy_deg: float, width: int, height: int) -> Array:
    """``[fx, fy, cx, cy]`` of a square-pixel pinhole camera with vertical field of view ``fovy``.

    The principal point is the image centre in pixel-centre coordinates, ``(W-1)/2``: an
    OpenGL/MuJoCo image's optical axis passes the corner shared by the four middle pixels.
    """
    if not 0.0 < fovy_deg < 180.0:
        raise ValueError(f"fovy must lie in (0, 180) degrees, got {fovy_deg}")
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2.0)
    return np.array([f, f, (width - 1) / 2.0, (height - 1) / 2.0])


def intrinsics_to_matrix(intrinsics: ArrayLike) -> Array:
    fx, fy, cx, cy = np.asarray(intrinsics, dtype=np.float64)
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def project(points_cam: ArrayLike, intrinsics: ArrayLike) -> tuple[Array, Array]:
    """Pixel coordinates ``[..., 2]`` and z-depth ``[...]`` of camera-frame points."""
    p = np.asarray(points_cam, dtype=np.float64)
    fx, fy, cx, cy = np.asarray(intrinsics, dtype=np.float64)
    z = p[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([fx * p[..., 0] / z + cx, fy * p[..., 1] / z + cy], axis=-1)
    return uv, z


def project_base_points(
    points_base: ArrayLike, t_cam_from_base: ArrayLike, intrinsics: ArrayLike
) -> tuple[Array, Array]:
    """Pixel coordinates and z-depth of points given in the robot base frame."""
    return project(transform_points(t_cam_from_base, points_base), intrinsics)


def backproject(uv: ArrayLike, depth: ArrayLike, intrinsics: ArrayLike) -> Array:
    """Camera-frame points of pixels ``uv [..., 2]`` at z-depth ``depth [...]``."""
    uv = np.asarray(uv, dtype=np.float64)
    z = np.asarray(depth, dtype=np.float64)
    fx, fy, cx, cy = np.asarray(intrinsics, dtype=np.float64)
    return np.stack([(uv[..., 0] - cx) / fx * z, (uv[..., 1] - cy) / fy * z, z], axis=-1)


def depth_to_points(
    depth_m: ArrayLike, intrinsics: ArrayLike, t_cam_from_base: ArrayLike | None = None
) -> tuple[Array, NDArray[np.bool_]]:
    """Point cloud of a z-depth image (metres, 0 = invalid).

    Returns ``points [H*W, 3]`` (camera frame, or the base frame when ``t_cam_from_base`` is
    given) and ``valid [H*W]``. Invalid pixels keep their slot so indices match the image.
    """
    d = np.asarray(depth_m, dtype=np.float64)
    h, w = d.shape
    v, u = np.mgrid[0:h, 0:w]
    pts = backproject(np.stack([u, v], axis=-1).reshape(-1, 2), d.reshape(-1), intrinsics)
    if t_cam_from_base is not None:
        pts = transform_points(pose_inv(t_cam_from_base), pts)
    return pts, d.reshape(-1) > 0


def quat_to_mat_torch(q: Tensor) -> Tensor:
    """Torch: rotation matrices [..., 3, 3] of quaternions [..., 4] ``[w, x, y, z]`` (normalised
    here). The networks' copy of :func:`quat_to_mat` (re-exported by :mod:`anyview.nn.pose`)."""
    import torch

    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    r = torch.stack(quat_to_mat_entries(*q.unbind(-1)), dim=-1)
    return r.view(*q.shape[:-1], 3, 3)


def _calib_rot_trans(calib: Tensor) -> tuple[Tensor, Tensor]:
    """Torch: the rotation [N, 3, 3] and translation [N, 3] of calibration vectors [N, 7]
    (``T_cam_from_base``), float32."""
    c = calib.float()
    return quat_to_mat_torch(c[..., 3:]), c[..., :3]


def project_base_points_torch(points: Tensor, intrinsics: Tensor, calib: Tensor) -> tuple[Tensor, Tensor]:
    """Torch, batched: :func:`project_base_points` of base-frame points [P, 3] (or [N, P, 3])
    through intrinsics [N, 4] and calibrations [N, 7]: pixel coordinates [N, P, 2] and z-depth
    [N, P] (points behind the camera project through z clamped to 1e-6; check the depth)."""
    import torch

    rot, trans = _calib_rot_trans(calib)
    pts = points.float().expand(rot.shape[0], -1, -1) if points.dim() == 2 else points.float()
    cam = pts @ rot.transpose(1, 2) + trans[:, None]
    z = cam[..., 2]
    fx, fy, cx, cy = (intrinsics.float()[:, i, None] for i in range(4))
    zs = z.clamp_min(1e-6)
    return torch.stack([fx * cam[..., 0] / zs + cx, fy * cam[..., 1] / zs + cy], dim=-1), z


def _pixel_rays(intrinsics: Tensor, height: int, width: int) -> tuple[Tensor, Tensor]:
    """Torch: each pixel's ray at z-depth 1 in the camera frame, its x and y [N, H, W] (float32)
    for intrinsics [N, 4]: ``((u - cx) / fx, (v - cy) / fy)``."""
    import torch

    dev = intrinsics.device
    fx, fy, cx, cy = (intrinsics.float()[:, i, None, None] for i in range(4))
    v, u = torch.meshgrid(
        torch.arange(height, device=dev, dtype=torch.float32),
        torch.arange(width, device=dev, dtype=torch.float32),
        indexing="ij",
    )
    return (u - cx) / fx, (v - cy) / fy


def depth_to_base_points(depth: Tensor, intrinsics: Tensor, calib: Tensor) -> tuple[Tensor, Tensor]:
    """Torch, batched: base-frame points [N, H*W, 3] and validity [N, H*W] of z-depth images
    [N, H, W] (metres, 0 or non-finite = invalid), intrinsics [N, 4] and calibration vectors
    [N, 7] (``T_cam_from_base``; float32 throughout). Invalid pixels keep their slot with z = 0,
    so their point is the camera centre; row-major pixel order, as :func:`depth_to_points`.

    The one back-projection of the policies (DP3's cloud, the point-map policy's XYZ map) and of
    the background removal's workspace mask."""
    import torch

    n, h, w = depth.shape
    z = depth.float()
    valid = torch.isfinite(z) & (z > 0)
    z = torch.where(valid, z, torch.zeros_like(z))
    rx, ry = _pixel_rays(intrinsics, h, w)
    cam = torch.stack([rx * z, ry * z, z], dim=-1).view(n, h * w, 3)
    rot, trans = _calib_rot_trans(calib)
    # p_B = R^T (p_C - t): the inverse of T_cam_from_base, without inverting a 4x4.
    base = (cam - trans[:, None]) @ rot
    return base, valid.view(n, h * w)


def depth_to_point_map(depth: Tensor, intrinsics: Tensor, calib: Tensor, out: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Torch, batched: :func:`depth_to_base_points` laid out as images, base-frame points
    [N, 3, H, W] (channels first, contiguous or written into ``out``) and validity [N, 1, H, W]
    of z-depth images [N, 1, H, W]. The same points up to float rounding (~1e-7 m), computed
    pixel by pixel as ``p_B[j] = sum_i R[i, j] (p_C[i] - t[i])`` in nine multiply-adds over whole
    planes, which runs about twice as fast on a CPU as the [N, H*W, 3] @ [3, 3] product and
    gives each pixel the same bits whatever the image size (a crop's points are the crop of the
    full image's)."""
    import torch

    n, _, h, w = depth.shape
    z = depth[:, 0].float()
    valid = torch.isfinite(z) & (z > 0)
    z = torch.where(valid, z, torch.zeros_like(z))
    rx, ry = _pixel_rays(intrinsics, h, w)
    rot, trans = _calib_rot_trans(calib)
    rot, trans = rot[..., None, None], trans[..., None, None]  # [N,3,3,1,1], [N,3,1,1]
    cam = (rx * z - trans[:, 0], ry * z - trans[:, 1], z - trans[:, 2])  # p_C - t, [N,H,W] each
    if out is None:
        out = torch.empty((n, 3, h, w), dtype=torch.float32, device=depth.device)
    for j in range(3):
        torch.mul(cam[0], rot[:, 0, j], out=out[:, j])
        out[:, j].addcmul_(cam[1], rot[:, 1, j]).addcmul_(cam[2], rot[:, 2, j])
    return out, valid[:, None]


def plane_depth(
    intrinsics: Tensor, calib: Tensor, height: int, width: int, plane_z: float, max_depth: float = 4.0
) -> Tensor:
    """Torch, batched: the z-depth image [N, H, W] at which each pixel's ray meets the base-frame
    plane z = ``plane_z``, from intrinsics [N, 4] and calibrations [N, 7] (``T_cam_from_base``)
    alone; 0 (invalid, as :func:`depth_to_base_points` reads it) where the ray runs parallel to
    the plane, meets it behind the camera or further than ``max_depth`` metres.

    A camera without a depth sensor still knows where the table is: through
    :func:`depth_to_base_points` this depth puts every pixel at the table point it would show if
    nothing stood on the table (what stands on it lands where its ray meets the table)."""
    import torch

    rx, ry = _pixel_rays(intrinsics, height, width)
    rot, trans = _calib_rot_trans(calib)
    # A point at z-depth d on the pixel's ray is p_C = d r with r = (rx, ry, 1); in the base
    # frame p_B = R^T (d r - t), so its height is d (R^T r)_z - (R^T t)_z, where (R^T x)_z is x
    # against R's third column.
    col = rot[:, :, 2, None, None]  # [N, 3, 1, 1]
    rz = col[:, 0] * rx + col[:, 1] * ry + col[:, 2]
    tz = (trans * rot[:, :, 2]).sum(-1)[:, None, None]
    d = (plane_z + tz) / torch.where(rz.abs() > 1e-9, rz, torch.full_like(rz, float("nan")))
    ok = torch.isfinite(d) & (d > 0) & (d <= max_depth)
    return torch.where(ok, d, torch.zeros_like(d))


# ---------------------------------------------------------------- depth encoding

DEPTH_SCALE = 1000.0  # stored depth is uint16 millimetres (RealSense-like)


def depth_to_mm(depth_m: ArrayLike, max_m: float = 65.535) -> NDArray[np.uint16]:
    """Metres -> uint16 millimetres; non-finite, non-positive or too far becomes 0 (invalid)."""
    d = np.asarray(depth_m, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0) & (d < max_m)
    mm = np.where(ok, np.rint(d * DEPTH_SCALE), 0.0)
    return np.clip(mm, 0, 65535).astype(np.uint16)


def depth_from_mm(depth_mm: ArrayLike) -> NDArray[np.float32]:
    return np.asarray(depth_mm, dtype=np.float32) / np.float32(DEPTH_SCALE)


# ---------------------------------------------------------------- image crops and resizes


def crop_resize_intrinsics(
    intrinsics: ArrayLike, x0: float, y0: float, crop_w: float, crop_h: float, out_w: int, out_h: int
) -> Array:
    """Intrinsics of the image made by cropping ``[x0, x0+crop_w) x [y0, y0+crop_h)`` out of
    one and resizing the crop to ``out_w x out_h``.

    Pixel centres sit at integer coordinates (as OpenCV's resize samples them), so a pixel
    coordinate maps as ``u' = (u - x0 + 0.5) * out_w / crop_w - 0.5``: the principal point
    moves by the crop, then scales about the crop's edge, not about its first pixel centre.
    """
    fx, fy, cx, cy = np.asarray(intrinsics, dtype=np.float64)
    sx, sy = out_w / crop_w, out_h / crop_h
    return np.array([fx * sx, fy * sy, (cx - x0 + 0.5) * sx - 0.5, (cy - y0 + 0.5) * sy - 0.5])
