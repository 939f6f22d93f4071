"""anyview.geometry against independent formulas: scipy's rotations and OpenCV's projection."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from anyview import geometry as geo

RNG = np.random.default_rng(1234)


def random_quats(n):
    return geo.quat_normalize(RNG.normal(size=(n, 4)))


def to_scipy(q):  # wxyz -> scipy's xyzw
    return Rotation.from_quat(np.roll(q, -1, axis=-1))


def test_quat_to_mat_matches_scipy():
    q = random_quats(200)
    np.testing.assert_allclose(geo.quat_to_mat(q), to_scipy(q).as_matrix(), atol=1e-12)


def test_mat_to_quat_round_trip_and_sign():
    q = random_quats(500)
    # include the hard cases: 180 deg turns about each axis and the identity
    q = np.vstack([q, [[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [1, 0, 0, 0], [1e-9, 1, 1e-9, 0]]])
    q = geo.quat_normalize(q)
    back = geo.mat_to_quat(geo.quat_to_mat(q))
    assert np.all(back[:, 0] >= 0)
    # same rotation, same canonical sign
    np.testing.assert_allclose(geo.quat_to_mat(back), geo.quat_to_mat(q), atol=1e-9)
    np.testing.assert_allclose(back[q[:, 0] > 1e-6], q[q[:, 0] > 1e-6], atol=1e-9)


def test_quat_mul_matches_matrix_product():
    a, b = random_quats(100), random_quats(100)
    np.testing.assert_allclose(geo.quat_to_mat(geo.quat_mul(a, b)), geo.quat_to_mat(a) @ geo.quat_to_mat(b), atol=1e-12)
    ident = geo.quat_mul(a, geo.quat_conj(a))
    np.testing.assert_allclose(ident, np.tile([1, 0, 0, 0], (100, 1)), atol=1e-12)


def test_rotvec_matches_scipy_and_round_trips():
    v = RNG.normal(size=(300, 3))
    v = v / np.linalg.norm(v, axis=1, keepdims=True) * RNG.uniform(0, np.pi, (300, 1))
    v = np.vstack([v, np.zeros(3), [1e-10, 0, 0]])
    q = geo.quat_from_rotvec(v)
    np.testing.assert_allclose(geo.quat_to_mat(q), Rotation.from_rotvec(v).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(geo.quat_to_rotvec(q), v, atol=1e-9)


def test_pose_inverse_and_transform():
    r = geo.quat_to_mat(random_quats(1)[0])
    t = RNG.normal(size=3)
    pose = geo.make_pose(r, t)
    np.testing.assert_allclose(geo.pose_inv(pose) @ pose, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(geo.pose_inv(pose), np.linalg.inv(pose), atol=1e-12)
    p = RNG.normal(size=(10, 3))
    np.testing.assert_allclose(geo.transform_points(pose, p), (r @ p.T).T + t, atol=1e-12)
    np.testing.assert_allclose(geo.make_pose(geo.mat_to_quat(r), t), pose, atol=1e-12)


def test_calib_vector_round_trip():
    for q in random_quats(50):
        pose = geo.make_pose(q, RNG.normal(size=3))
        c = geo.pose_to_calib(pose)
        assert c.shape == (7,) and c[3] >= 0
        np.testing.assert_allclose(geo.calib_to_pose(c), pose, atol=1e-12)
    with pytest.raises(ValueError):
        geo.calib_to_pose(np.zeros(6))


def test_look_at_points_the_optical_axis_and_keeps_horizon():
    eye, target = np.array([1.5, -0.4, 0.8]), np.array([0.5, 0.1, 0.0])
    base_from_cam = geo.look_at(eye, target)
    r = base_from_cam[:3, :3]
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    z = r[:, 2]
    np.testing.assert_allclose(z, (target - eye) / np.linalg.norm(target - eye), atol=1e-12)
    assert abs(r[2, 0]) < 1e-12  # image x axis is horizontal
    assert r[2, 1] < 0  # image y axis (down) points down in the world
    # the target projects onto the principal point
    intr = geo.intrinsics_from_fovy(45, 96, 96)
    uv, depth = geo.project_base_points(target, geo.pose_inv(base_from_cam), intr)
    np.testing.assert_allclose(uv, intr[2:], atol=1e-9)
    assert depth == pytest.approx(np.linalg.norm(target - eye))
    # a point above the target appears higher in the image (smaller v)
    uv_up, _ = geo.project_base_points(target + [0, 0, 0.1], geo.pose_inv(base_from_cam), intr)
    assert uv_up[1] < uv[1]
    # straight down is degenerate for "up" but still a valid rotation
    r2 = geo.look_at([0, 0, 2], [0, 0, 0])[:3, :3]
    np.testing.assert_allclose(r2.T @ r2, np.eye(3), atol=1e-12)


def test_projection_matches_opencv():
    intr = np.array([120.0, 118.0, 47.5, 45.0])
    k = geo.intrinsics_to_matrix(intr)
    for q in random_quats(20):
        cam_from_base = geo.make_pose(q, RNG.normal(size=3) * 0.3 + [0, 0, 3])
        pts = RNG.normal(size=(50, 3)) * 0.4
        uv, z = geo.project_base_points(pts, cam_from_base, intr)
        rvec = geo.quat_to_rotvec(geo.mat_to_quat(cam_from_base[:3, :3]))
        cv_uv, _ = cv2.projectPoints(pts, rvec, cam_from_base[:3, 3], k, None)
        front = z > 0.1
        np.testing.assert_allclose(uv[front], cv_uv[:, 0][front], atol=1e-6)


def test_backprojection_round_trip_and_point_cloud():
    intr = geo.intrinsics_from_fovy(50, 64, 48)
    pts = np.column_stack([RNG.uniform(-0.5, 0.5, 100), RNG.uniform(-0.4, 0.4, 100), RNG.uniform(0.5, 3, 100)])
    uv, z = geo.project(pts, intr)
    np.testing.assert_allclose(geo.backproject(uv, z, intr), pts, atol=1e-12)

    # a fronto-parallel plane at 2 m: every pixel back-projects onto it
    depth = np.full((48, 64), 2.0)
    depth[0, 0] = 0.0
    cam_from_base = geo.make_pose(np.eye(3), [0.1, -0.2, 0.3])
    cloud, valid = geo.depth_to_points(depth, intr, cam_from_base)
    assert cloud.shape == (48 * 64, 3) and not valid[0] and valid[1:].all()
    np.testing.assert_allclose(cloud[valid][:, 2], 2.0 - 0.3, atol=1e-12)
    # pixel (u=10, v=20) back-projects onto the ray through it
    p = cloud[20 * 64 + 10]
    uv2, _ = geo.project_base_points(p, cam_from_base, intr)
    np.testing.assert_allclose(uv2, [10, 20], atol=1e-9)


def test_intrinsics_from_fovy():
    fx, fy, cx, cy = geo.intrinsics_from_fovy(90.0, 100, 80)
    assert fy == pytest.approx(40.0) and fx == fy
    assert (cx, cy) == (49.5, 39.5)
    with pytest.raises(ValueError):
        geo.intrinsics_from_fovy(0.0, 10, 10)


def test_depth_mm_encoding():
    d = np.array([0.0, -1.0, np.nan, np.inf, 0.0004, 0.0006, 1.2345, 70.0])
    mm = geo.depth_to_mm(d)
    assert mm.dtype == np.uint16
    assert mm.tolist() == [0, 0, 0, 0, 0, 1, 1234, 0]  # rint(1234.5) rounds to even
    np.testing.assert_allclose(geo.depth_from_mm(mm)[6], 1.234)


def test_crop_resize_intrinsics_moves_every_projection_with_the_pixels():
    intr = np.array([500.0, 480.0, 330.2, 241.7])
    pts = np.column_stack([RNG.uniform(-0.3, 0.3, 50), RNG.uniform(-0.2, 0.2, 50), RNG.uniform(0.5, 2, 50)])
    uv, _ = geo.project(pts, intr)
    new = geo.crop_resize_intrinsics(intr, 80, 0, 480, 480, 64, 64)  # centre square of 640x480, to 64 px
    uv2, _ = geo.project(pts, new)
    np.testing.assert_allclose(uv2, (uv - [80, 0] + 0.5) * 64 / 480 - 0.5, atol=1e-9)
    # The same fovy camera rendered at 64 and at 32 px: halving one gives the other exactly.
    big, small = geo.intrinsics_from_fovy(45, 64, 64), geo.intrinsics_from_fovy(45, 32, 32)
    np.testing.assert_allclose(geo.crop_resize_intrinsics(big, 0, 0, 64, 64, 32, 32), small, atol=1e-12)
    np.testing.assert_allclose(geo.crop_resize_intrinsics(intr, 0, 0, 640, 480, 640, 480), intr)


def test_torch_projection_is_the_numpy_one():
    import torch

    rng = np.random.default_rng(3)
    pts = rng.uniform([0.3, -0.3, 0.0], [0.8, 0.3, 0.3], (20, 3))
    eyes = [[1.3, 0.2, 0.6], [0.4, -1.1, 0.9]]
    exts = [geo.pose_inv(geo.look_at(np.array(e), np.array([0.55, 0.0, 0.1]))) for e in eyes]
    intr = np.array([[60.0, 62.0, 31.5, 30.5], [40.0, 40.0, 20.0, 24.0]])
    uv, z = geo.project_base_points_torch(torch.tensor(pts), torch.tensor(intr), torch.tensor(np.stack([geo.pose_to_calib(t) for t in exts])))
    for i, t in enumerate(exts):
        uv_np, z_np = geo.project_base_points(pts, t, intr[i])
        np.testing.assert_allclose(uv[i].numpy(), uv_np, atol=2e-3)
        np.testing.assert_allclose(z[i].numpy(), z_np, atol=1e-5)
