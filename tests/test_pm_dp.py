"""pm_dp (DP on calibrated point maps): the point map against the simulator, the same points from
two cameras, view-invariant xyz keypoints, one crop window for every channel, background removal,
overfitting, checkpoints, and a short train + closed-loop evaluation."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from policy_helpers import TINY_DIFFUSION, TINY_HORIZON, TINY_N_OBS, TINY_SIZE, fit_one_batch, predict, tiny_normalizer
from store_cache import generate as cached_generate

from anyview import geometry as geo
from anyview.data.background import remove_background
from anyview.data.dataset import Normalizer
from anyview.errors import BadConfigError
from anyview.nn.point_maps import expected_points, point_map, pool_point_map, scale_points
from anyview.policies import POLICIES, TRAINABLE, PolicyConfig, make_policy
from anyview.policies.pm_dp.modeling import PointMapDiffusionPolicy
from anyview.sim.camera import Camera
from anyview.sim.env import FreeViewEnv
from anyview.sim.tasks import TASKS
from anyview.sim.tasks.common import TABLE_TOP_Z
from anyview.sim.tasks.lift_cube import CUBE_HALF

pytestmark = pytest.mark.usefixtures("one_thread")

B, N_OBS, HORIZON, SIZE = 4, TINY_N_OBS, TINY_HORIZON, TINY_SIZE
LO, HI = [0.3, -0.3, TABLE_TOP_Z], [0.8, 0.3, 0.25]
BASE = replace(TINY_DIFFUSION, policy="pm_dp", extra={"pm_box_lo": LO, "pm_box_hi": HI})


def build(seed: int = 0, normalizer: Normalizer | None = None, extra: dict | None = None, **kw):
    torch.manual_seed(seed)
    cfg = replace(BASE, extra={**BASE.extra, **(extra or {})}, **kw)
    return make_policy(cfg, normalizer or tiny_normalizer()).eval()


def make_batch(seed: int = 0) -> dict[str, torch.Tensor]:
    """Random frames seen by cameras looking at the workspace (so the points are mostly in the box)."""
    g = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    calib, intr = [], []
    for _ in range(B):
        eye = np.array([1.3, 0.0, 0.6]) + rng.uniform(-0.2, 0.2, 3)
        cam = Camera(eye, np.array([0.55, 0.0, 0.0]), 40.0, SIZE, SIZE)
        calib.append(cam.calib)
        intr.append(cam.intrinsics)
    depth = 0.8 + torch.rand(B, N_OBS, 1, SIZE, SIZE, generator=g) * 0.8
    depth[:, :, :, :3, :5] = 0.0  # some pixels without a reading
    return {
        "rgb": torch.randint(0, 256, (B, N_OBS, 3, SIZE, SIZE), generator=g, dtype=torch.uint8),
        "depth": depth,
        "state": torch.rand(B, N_OBS, 9, generator=g) * 2 - 1,
        "action": torch.rand(B, HORIZON, 9, generator=g) * 2 - 1,
        "calib": torch.tensor(np.array(calib), dtype=torch.float32),
        "intrinsics": torch.tensor(np.array(intr), dtype=torch.float32),
    }


def _pm(obs: dict) -> tuple[np.ndarray, np.ndarray]:
    """An observation's point map as [H,W,3] float64 and validity [H,W]."""
    d = torch.from_numpy(geo.depth_from_mm(obs["depth"]))[None, None]
    xyz, valid = point_map(d, torch.from_numpy(obs["intrinsics"])[None], torch.from_numpy(obs["calib"])[None])
    return xyz[0].permute(1, 2, 0).double().numpy(), valid[0, 0].numpy()


@pytest.fixture(scope="module")
def env():
    e = FreeViewEnv("pick_cube", image_size=64)
    yield e
    e.close()


# ---------------------------------------------------------------- the point map on rendered frames


def test_point_map_puts_the_cube_where_the_simulator_has_it(env):
    for seed in range(3):
        obs, _ = env.reset(seed)
        xyz, valid = _pm(obs)
        cube = env.task.key_points(env.scene)["cube"]
        mask = np.isin(env.segmentation(), sorted(env.scene.geom_ids_of_body(cube.bodies[0]))) & valid
        assert mask.sum() >= 10, f"seed {seed}: the cube should be in view"
        pts = xyz[mask]
        # Every cube pixel's point lies on the cube's surface (its box, in the cube's own frame) ...
        pose = env.scene.body_pose(cube.bodies[0])
        np.testing.assert_allclose(pose[:3, 3], cube.position, atol=1e-9)
        local = (pts - pose[:3, 3]) @ pose[:3, :3]
        outside = np.linalg.norm(np.maximum(np.abs(local) - CUBE_HALF, 0.0), axis=1)
        below_surface = CUBE_HALF - np.abs(local).max(axis=1)
        assert outside.max() < 0.003 and below_surface.max() < 0.003, (seed, outside.max(), below_surface.max())
        # ... so their mean is near the centre (the visible faces pull it towards the camera).
        assert np.linalg.norm(pts.mean(axis=0) - cube.position) < 2 * CUBE_HALF


def test_two_cameras_give_the_same_table(env):
    top = env.scene.model.geom("table_visual").id
    for seed in (0, 1):
        obs_a, _ = env.reset(seed)
        xyz_a, valid_a = _pm(obs_a)
        table_a = (env.segmentation() == top) & valid_a
        eye_a = env.camera.position.copy()
        cam_b = env.view_space.sample(np.random.default_rng(seed + 50), 64, 64)
        obs_b, _ = env.reset(seed, camera=cam_b)  # the same scene, another camera
        assert np.linalg.norm(cam_b.position - eye_a) > 0.2
        xyz_b, valid_b = _pm(obs_b)
        table_b = (env.segmentation() == top) & valid_b
        a, b = xyz_a[table_a], xyz_b[table_b]
        assert len(a) > 1000 and len(b) > 1000
        for p in (a, b):
            assert abs(np.median(p[:, 2]) - TABLE_TOP_Z) < 0.002
            assert np.percentile(np.abs(p[:, 2] - TABLE_TOP_Z), 95) < 0.003
        # Camera A's table points, projected into camera B, land on B's table pixels whose points
        # are the same to within the pixel footprint (~4-8 mm at 64 px, rounding to the nearest pixel).
        uv, z = geo.project_base_points(a, obs_b["extrinsics"], obs_b["intrinsics"])
        u, v = np.rint(uv).astype(int).T
        ok = (u >= 0) & (u < 64) & (v >= 0) & (v < 64)
        ok[ok] = table_b[v[ok], u[ok]] & (np.abs(geo.depth_from_mm(obs_b["depth"])[v[ok], u[ok]] - z[ok]) < 0.01)
        assert ok.sum() > 500
        err = np.linalg.norm(a[ok] - xyz_b[v[ok], u[ok]], axis=1)
        assert np.median(err) < 0.008 and np.percentile(err, 95) < 0.015, (np.median(err), np.percentile(err, 95))
        # And the nearest neighbours of B's points among A's are mostly that close too.
        nn = np.sqrt(((b[::3, None, :] - a[None, :, :]) ** 2).sum(-1)).min(axis=1)
        assert np.median(nn) < 0.008


def test_plane_depth_puts_the_table_where_the_sensor_does_and_the_cube_behind_its_rays(env):
    """pm_depth=plane: without a depth image, every pixel goes where its ray meets the table."""
    top = env.scene.model.geom("table_visual").id
    obs, _ = env.reset(0)
    intr, calib = torch.from_numpy(obs["intrinsics"])[None], torch.from_numpy(obs["calib"])[None]
    d = geo.plane_depth(intr, calib, 64, 64, TABLE_TOP_Z)
    xyz, valid = point_map(d[:, None], intr, calib)
    xyz, valid = xyz[0].permute(1, 2, 0).double().numpy(), valid[0, 0].numpy()
    sensor, sensor_ok = _pm(obs)
    table = (env.segmentation() == top) & sensor_ok & valid
    assert table.sum() > 1000
    # Where the table shows, the plane and the sensor agree (to the depth image's millimetres).
    err = np.linalg.norm(xyz[table] - sensor[table], axis=1)
    assert np.percentile(err, 99) < 0.004, np.percentile(err, 99)
    assert np.abs(xyz[valid][:, 2] - TABLE_TOP_Z).max() < 1e-4
    # The cube's pixels land on the table behind it, seen from the camera: beside the cube's
    # footprint by at most its height's parallax, and farther from the camera than its sensor points.
    cube = env.task.key_points(env.scene)["cube"]
    mask = np.isin(env.segmentation(), sorted(env.scene.geom_ids_of_body(cube.bodies[0]))) & valid & sensor_ok
    assert mask.sum() >= 10
    assert (d[0].numpy()[mask] >= geo.depth_from_mm(obs["depth"])[mask] - 1e-3).all()
    assert np.linalg.norm(xyz[mask][:, :2].mean(axis=0) - cube.position[:2]) < 0.08
    # A camera looking up at the sky sees no plane; rays behind the camera are invalid, not negative.
    up = Camera(np.array([1.3, 0.0, 0.6]), np.array([0.55, 0.0, 1.5]), 40.0, 16, 16)
    d_up = geo.plane_depth(torch.tensor(up.intrinsics)[None], torch.tensor(up.calib)[None], 16, 16, TABLE_TOP_Z)
    assert (d_up == 0).all()


def test_plane_depth_policy_reads_the_calibration_not_the_depth_image():
    policy = build(extra={"pm_depth": "plane"})
    enc = policy.obs_encoder.frame_encoder
    assert enc.depth_source == "plane" and enc.plane_z == LO[2]  # the workspace floor by default
    assert build(extra={"pm_depth": "plane", "pm_plane_z": 0.05}).obs_encoder.frame_encoder.plane_z == 0.05
    batch = make_batch()
    a = predict(policy, batch)
    assert torch.equal(a, predict(policy, dict(batch, depth=torch.zeros_like(batch["depth"]))))
    other = dict(batch, calib=batch["calib"] + torch.tensor([0.05, 0, 0, 0, 0, 0, 0]))
    assert not torch.equal(a, predict(policy, other))
    assert not torch.equal(predict(build(), batch), predict(build(), dict(batch, depth=batch["depth"] * 1.1)))
    for extra, msg in (
        ({"pm_depth": "lidar"}, "pm_depth"),
        ({"pm_depth": "plane", "pm_plane_z": "floor"}, "pm_plane_z"),
    ):
        with pytest.raises(BadConfigError, match=msg):
            build(extra=extra)


# ---------------------------------------------------------------- keypoints and channels


def _one_point_frame(eye, p, f: float, u: int, v: int, size: int = SIZE):
    """Depth [1,1,H,W] valid only at pixel (u, v), whose back-projection is exactly ``p``: the camera
    at ``eye`` looks at ``p`` and its principal point sits at that pixel."""
    t = geo.pose_inv(geo.look_at(eye, p))
    intr = np.array([f, f, float(u), float(v)])
    depth = torch.zeros(1, 1, size, size)
    depth[0, 0, v, u] = float(np.linalg.norm(np.asarray(p) - np.asarray(eye)))
    calib = torch.tensor(geo.pose_to_calib(t), dtype=torch.float32)[None]
    return depth, torch.tensor(intr, dtype=torch.float32)[None], calib


def test_xyz_keypoints_are_the_same_from_any_camera_on_the_same_point():
    p = np.array([0.55, 0.08, 0.02])
    frames = [_one_point_frame([1.3, 0.4, 0.6], p, 30.0, 5, 20), _one_point_frame([0.7, -0.9, 0.9], p, 45.0, 27, 9)]
    for extra in ({}, {"pm_keypoints": "xyz+uv"}):
        policy = build(extra=extra)
        enc = policy.obs_encoder.frame_encoder
        g = torch.Generator().manual_seed(1)
        kps = []
        for depth, intr, calib in frames:
            rgb = torch.randint(0, 256, (1, 3, SIZE, SIZE), generator=g, dtype=torch.uint8)  # looks differ
            kps.append(enc.keypoints(rgb, depth, intr, calib))
        assert kps[0].shape == (1, 32, 3)
        # The one valid cell takes all the attention, from either camera: every keypoint is p.
        lo, hi = torch.tensor(LO), torch.tensor(HI)
        want = (torch.tensor(p, dtype=torch.float32) - (lo + hi) / 2) / ((hi - lo) / 2)
        torch.testing.assert_close(kps[0], kps[1], atol=1e-5, rtol=0)
        torch.testing.assert_close(kps[0][0], want.expand(32, 3), atol=1e-4, rtol=0)
    # End-effector-centred: relative to a gripper at p, the point is the origin.
    rel = build(extra={"pm_relative": True}).obs_encoder.frame_encoder
    depth, intr, calib = frames[1]
    black = torch.zeros(1, 3, SIZE, SIZE, dtype=torch.uint8)
    kp = rel.keypoints(black, depth, intr, calib, torch.tensor(p, dtype=torch.float32)[None])
    assert kp.abs().max() < 1e-5


def test_one_hot_attention_reads_the_attended_point_among_many():
    """A dense scene from two cameras; attention one-hot on the cell holding the pixel of the shared
    point (its cell's other pixels have no reading): the same keypoint from both."""
    p = np.array([0.5, -0.1, 0.0])
    lo, hi = torch.tensor(LO), torch.tensor(HI)
    out = []
    for eye, f, (u, v) in (([1.3, 0.4, 0.6], 30.0, (5, 20)), ([0.7, -0.9, 0.9], 45.0, (27, 9))):
        depth, intr, calib = _one_point_frame(eye, p, f, u, v)
        dense = 0.6 + torch.rand(1, 1, SIZE, SIZE, generator=torch.Generator().manual_seed(u))
        cell = (slice(v // 8 * 8, v // 8 * 8 + 8), slice(u // 8 * 8, u // 8 * 8 + 8))
        dense[0, 0][cell] = 0.0  # the attended cell holds the one point only
        depth = depth + dense
        xyz, valid = point_map(depth, intr, calib)
        cells, ok = pool_point_map(scale_points(xyz, valid, lo, hi), valid, (SIZE // 8, SIZE // 8))
        assert ok.all()  # every cell has points: the attention alone must pick the right one
        logits = torch.full((1, 4, SIZE // 8, SIZE // 8), -30.0)
        logits[:, :, v // 8, u // 8] = 30.0
        out.append(expected_points(logits, cells, ok))
    torch.testing.assert_close(out[0], out[1], atol=1e-5, rtol=0)
    assert (out[0] - out[0][:, :1]).abs().max() < 1e-6


def test_crop_takes_rgb_xyz_and_validity_through_one_window():
    enc = build(crop=24).obs_encoder.frame_encoder
    crop = enc.crop
    batch = make_batch()
    rgb, depth, intr, calib = batch["rgb"][:, -1], batch["depth"][:, -1], batch["intrinsics"], batch["calib"]
    centre = enc.eval().preprocess(rgb, depth, intr, calib)  # eval: the centre crop
    enc.crop = None
    uncropped = enc.preprocess(rgb, depth, intr, calib)  # the point map at full resolution
    assert centre.shape == (B, 7, 24, 24) and uncropped.shape == (B, 7, SIZE, SIZE)
    assert torch.equal(centre, uncropped[..., 4:28, 4:28])
    enc.crop = crop
    torch.manual_seed(3)
    x = enc.train().preprocess(rgb, depth, intr, calib)  # training: a random window per image
    for i in range(B):  # find each image's window by its (random) RGB; XYZ and validity must match it
        windows = [(t, l) for t in range(9) for l in range(9)]
        hits = [(t, l) for t, l in windows if torch.equal(x[i, :3], uncropped[i, :3, t : t + 24, l : l + 24])]
        assert len(hits) == 1
        t, l = hits[0]
        assert torch.equal(x[i, 3:], uncropped[i, 3:, t : t + 24, l : l + 24])
    invalid = uncropped[:, 6:] == 0  # the pixels without a reading: invalid, and their XYZ is 0
    assert torch.equal(invalid, batch["depth"][:, -1] == 0)
    assert (uncropped[:, 3:6][invalid.expand(-1, 3, -1, -1)] == 0).all()


def test_background_removal_blanks_before_the_point_map():
    ws = TASKS["pick_cube"].workspace
    policy = build(background_removal="workspace", bg_box_lo=list(ws.lo), bg_box_hi=list(ws.hi))
    seen = []
    policy.obs_encoder.frame_encoder.register_forward_pre_hook(lambda m, args: seen.append(args))
    batch = make_batch()
    assert predict(policy, batch).shape == (B, HORIZON, 9)
    rgb, depth = seen[-1][0], seen[-1][1]
    k = N_OBS  # n_obs_images unset: every frame
    want_rgb, want_depth = remove_background(
        batch["rgb"].flatten(0, 1), batch["depth"].flatten(0, 1), batch["intrinsics"].repeat_interleave(k, 0),
        batch["calib"].repeat_interleave(k, 0), "workspace", [a - 0.01 for a in ws.lo], [b + 0.01 for b in ws.hi],
    )  # fmt: skip
    assert torch.equal(rgb, want_rgb) and torch.equal(depth, want_depth)
    assert (depth == 0).float().mean() > 0.05  # some of the frame is removed, so invalid in the map


# ---------------------------------------------------------------- the policy


def test_shapes_registry_and_refusals():
    assert "pm_dp" in POLICIES and "pm_dp" in TRAINABLE
    batch = make_batch()
    for extra, kw, n_img in (({}, {}, 2), ({"pm_keypoints": "xyz+uv", "pm_relative": True}, {"n_obs_images": 1}, 1),
                             ({}, {"encoder": "resnet18_gn", "crop": 28}, 2)):  # fmt: skip
        policy = build(extra=extra, **kw)
        assert isinstance(policy, PointMapDiffusionPolicy)
        assert policy.obs_encoder.out_dim == n_img * 32 + N_OBS * 16
        head = policy.obs_encoder.frame_encoder.backbone.head
        assert head.out_dim == 32 * (5 if extra.get("pm_keypoints") == "xyz+uv" else 3)
        a = predict(policy, batch)
        assert a.shape == (B, HORIZON, 9) and torch.isfinite(a).all()
        assert torch.equal(a, predict(policy, batch)) and not torch.equal(a, predict(policy, batch, seed=124))
        loss = policy.train().compute_loss(batch)
        assert loss.ndim == 0 and torch.isfinite(loss)
    # The told calibration matters: a different one gives other actions.
    policy = build()
    other = dict(batch, calib=batch["calib"] + torch.tensor([0.05, 0, 0, 0, 0, 0, 0]))
    assert not torch.equal(predict(policy, batch), predict(policy, other))
    bad = [
        ({"pm_keypoints": "uv"}, "pm_keypoints"),
        ({"pm_relative": "yes"}, "pm_relative"),
        ({"pm_box_lo": None}, "pm_box_lo"),
        ({"pm_box_hi": [0.0, 0.0, 0.0]}, "below"),
        ({"pm_clip": 0}, "pm_clip"),
        ({"pm_nope": 1}, "unknown point-map"),
    ]
    for extra, msg in bad:
        with pytest.raises(BadConfigError, match=msg):
            build(extra=extra)
    with pytest.raises(BadConfigError, match="encoder"):
        build(encoder="none")


def test_one_batch_overfits():
    policy = build()
    losses = fit_one_batch(policy, make_batch(), 150, 3e-3, stop_below=0.1)
    assert losses[-1] < losses[0] / 10, (losses[0], losses[-1])


def test_calib_noise_changes_the_loss_not_the_prediction():
    clean, noisy = build(), build(calib_noise=0.05)
    batch = make_batch()
    losses = [p.train().compute_loss(batch, generator=torch.Generator().manual_seed(3)).item() for p in (clean, noisy)]
    assert losses[0] != losses[1]
    assert torch.equal(predict(clean.eval(), batch), predict(noisy.eval(), batch))


def test_save_and_load_give_identical_actions(tmp_path):
    normalizer = tiny_normalizer()
    for extra in ({}, {"pm_keypoints": "xyz+uv", "pm_relative": True}):
        policy = build(normalizer=normalizer, extra=extra, crop=28)
        fit_one_batch(policy, make_batch(), 3, 1e-3)  # weights away from their init
        path = tmp_path / "ck.pt"
        torch.save({"policy_config": policy.config.to_dict(), "normalizer": normalizer.to_json(), "model": policy.state_dict()}, path)
        ck = torch.load(path, weights_only=False)
        torch.manual_seed(99)  # another init: everything must come from the checkpoint
        rebuilt = make_policy(PolicyConfig.from_dict(ck["policy_config"]), Normalizer.from_json(ck["normalizer"])).eval()
        rebuilt.load_state_dict(ck["model"])
        obs = make_batch(1)
        assert torch.equal(predict(policy, obs), predict(rebuilt, obs))


@pytest.mark.slow  # pm_dp trained two steps, saved, loaded and run for an episode (~11 s): make test-slow, and CI, run it
def test_train_two_steps_and_evaluate_one_episode(tmp_path):
    from anyview.evaluation import EvalConfig, evaluate
    from anyview.train import TrainConfig, load_checkpoint, load_policy, train

    store = tmp_path / "s.zarr"
    cached_generate("pick_cube", 3, store, image_size=32, workers=1, progress=False)
    cfg = TrainConfig.from_dict({
        "batch_size": 8, "epochs": 1, "warmup_steps": 1, "log_every": 1, "max_steps": 2, "val_fraction": 0.0,
        "policy": {"image_size": 32, "encoder_dim": 16, "state_embed_dim": 16, "down_dims": [16, 32, 64],
                   "diffusion_step_embed_dim": 16, "n_groups": 4, "num_inference_steps": 2, "n_obs": 2,
                   "n_obs_images": 1, "horizon": 8, "crop": 28, "extra": {"pm_keypoints": "xyz+uv"}},
    })  # fmt: skip
    old = torch.get_num_threads()
    r = train("pm_dp", store, tmp_path / "run", cfg, progress=False)
    torch.set_num_threads(old)
    assert r["steps"] == 2
    pc = load_checkpoint(tmp_path / "run")["policy_config"]
    ws = TASKS["pick_cube"].workspace
    assert pc["policy"] == "pm_dp"
    assert pc["extra"] == {"pm_keypoints": "xyz+uv", "pm_box_lo": list(ws.lo), "pm_box_hi": list(ws.hi)}
    a, b = load_policy(tmp_path / "run"), load_policy(tmp_path / "run")
    obs = {k: v[:1] for k, v in make_batch().items()}
    assert torch.equal(predict(a, obs), predict(b, obs))
    info = evaluate(EvalConfig(str(tmp_path / "run"), "pick_cube", episodes=1, workers=1, calib_noise=0.02, n_action_steps=8),
                    tmp_path / "eval", progress=False)  # fmt: skip
    assert info["policy"] == "pm_dp" and info["aggregated"]["n_episodes"] == 1
    assert info["per_episode"][0]["steps"] >= 1
    # The pictures: the point map of the first frame and a rollout with the keypoints drawn.
    from anyview.evaluation.point_map_picture import main as picture

    assert picture(["--checkpoint", str(tmp_path / "run"), "--seed", "100000", "--out", str(tmp_path / "pic")]) == 0
    import imageio.v3 as iio

    pm = iio.imread(tmp_path / "pic" / "point_map.png")
    assert pm.ndim == 3 and pm.shape[1] > 2 * pm.shape[0]  # three tiles side by side
    assert (tmp_path / "pic" / "keypoints.mp4").stat().st_size > 0 and (tmp_path / "pic" / "keypoints.png").exists()


# ---------------------------------------------------------------- the workspace view (issue 35)


def _cameras(eyes, fovy: float, size: int):
    cams = [Camera(np.asarray(e, dtype=np.float64), np.array([0.55, 0.0, 0.1]), fovy, size, size) for e in eyes]
    intr = torch.tensor(np.stack([c.intrinsics for c in cams]), dtype=torch.float32)
    calib = torch.tensor(np.stack([c.calib for c in cams]), dtype=torch.float32)
    return intr, calib


def test_the_workspace_window_frames_the_workspace_at_one_scale():
    from anyview.geometry import project_base_points_torch as project_points
    from anyview.nn.workspace_view import box_corners, window_intrinsics, workspace_windows

    lo, hi = torch.tensor(LO), torch.tensor(HI)
    # near and wide, far and narrow, to the side: the workspace fills 1/margin of every window
    intr, calib = _cameras([[1.0, 0.0, 0.6], [2.6, 0.4, 1.6], [0.5, -1.1, 0.9]], 50.0, 64)
    intr[1, :2] *= 2.5  # a narrow lens
    left, top, side = workspace_windows(intr, calib, lo, hi, margin=1.25)
    uv, z = project_points(box_corners(lo, hi), window_intrinsics(intr, left, top, side, 64), calib)
    assert (z > 0).all() and (uv >= 0).all() and (uv <= 63).all()
    extent = torch.maximum(uv[..., 0].amax(1) - uv[..., 0].amin(1), uv[..., 1].amax(1) - uv[..., 1].amin(1))
    torch.testing.assert_close(extent, torch.full((3,), 64 / 1.25), atol=1e-3, rtol=0)
    # the windows' intrinsics are the pinhole model of the resampled pixels: a point projects to
    # the output pixel whose centre samples it
    u_src, _ = project_points(torch.tensor([[0.55, 0.0, 0.1]]), intr, calib)
    u_out, _ = project_points(torch.tensor([[0.55, 0.0, 0.1]]), window_intrinsics(intr, left, top, side, 64), calib)
    k = (side / 64)[:, None]
    corner = torch.stack([left, top], dim=1)
    torch.testing.assert_close(corner - 0.5 + (u_out[:, 0] + 0.5) * k, u_src[:, 0], atol=1e-3, rtol=0)


def test_the_workspace_view_keeps_exact_points_and_normalises_the_scale():
    from anyview.nn.point_maps import point_map
    from anyview.nn.workspace_view import workspace_view

    lo, hi = torch.tensor(LO), torch.tensor(HI)
    size = 48
    # the same direction, 1 m and 2 m from the workspace: the table fills 4x fewer pixels from afar
    d = np.array([0.75, 0.3, 0.6]) / np.linalg.norm([0.75, 0.3, 0.6])
    centre = np.array([0.55, 0.0, 0.1])
    intr, calib = _cameras([centre + 1.0 * d, centre + 2.0 * d], 45.0, size)
    depth = geo.plane_depth(intr, calib, size, size, TABLE_TOP_Z)[:, None]
    xyz, valid = point_map(depth, intr, calib)
    rgb = torch.randint(0, 256, (2, 3, size, size), dtype=torch.uint8)
    rgb2, xyz2, valid2 = workspace_view(rgb, xyz, valid, intr, calib, lo, hi)
    assert rgb2.dtype == torch.uint8 and xyz2.shape == xyz.shape and valid2.dtype == torch.bool
    for i in range(2):  # every output point is one of the frame's own lifted points, bit for bit
        src = xyz[i].flatten(1).T[valid[i].flatten()]
        out = xyz2[i].flatten(1).T[valid2[i].flatten()]
        assert len(out) > 0.5 * size * size
        assert (out[:, None] == src[None]).all(-1).any(1).all()
    def gap(p, ok):  # mean distance of the two views' points at the same pixel, on the workspace
        inside = ((p >= lo.view(1, 3, 1, 1) - 1e-6) & (p <= hi.view(1, 3, 1, 1) + 1e-6)).all(1) & ok[:, 0]
        both = inside[0] & inside[1]
        return float((p[0] - p[1]).norm(dim=0)[both].mean()), int(both.sum())

    before, n_before = gap(xyz, valid)
    after, n_after = gap(xyz2, valid2)
    assert n_after > 2 * n_before  # the far view's workspace now fills as many pixels as the near one's
    # ... and each pixel sees about the same table point (15 cm apart before, 7 cm after; what is
    # left is perspective, the near camera's stronger foreshortening, which no crop removes)
    assert after < 0.6 * before, (after, before)


def test_pm_dp_with_the_workspace_view_trains_and_refuses_bad_settings():
    policy = build(extra={"pm_view": "workspace"})
    enc = policy.obs_encoder.frame_encoder
    assert enc.view == "workspace" and "view=workspace" in repr(enc)
    batch = make_batch()
    a = predict(policy, batch)
    assert a.shape == (B, HORIZON, 9) and torch.isfinite(a).all()
    assert not torch.equal(a, predict(build(), batch))  # the same weights, another input
    losses = fit_one_batch(build(extra={"pm_view": "workspace"}, crop=28), make_batch(), 60, 3e-3)
    assert losses[-1] < losses[0] / 3, (losses[0], losses[-1])
    for extra, msg in (({"pm_view": "canonical"}, "pm_view"), ({"pm_view": "workspace", "pm_view_margin": 0.5}, "margin")):
        with pytest.raises(BadConfigError, match=msg):
            build(extra=extra)


def test_anchored_keypoints_are_relative_and_survive_a_shift_of_every_point():
    from anyview.policies.pm_dp.modeling import PointMapKeypoints

    torch.manual_seed(0)
    head = PointMapKeypoints(8, n_keypoints=6, anchor=True)
    fmap = torch.randn(2, 8, 4, 4)
    xyz = torch.rand(2, 3, 16, 16) * 0.8 - 0.4
    valid = torch.ones(2, 1, 16, 16, dtype=torch.bool)
    out = head(fmap, xyz, valid)
    anchor = head.anchor_points.clone()
    assert out.shape == (2, 5 * 3) and head.out_dim == 15
    # A rigid calibration error moves every lifted point by (nearly) one offset: the anchored
    # keypoints do not move, the anchor moves by it.
    d = torch.tensor([0.05, -0.1, 0.07]).view(1, 3, 1, 1)
    torch.testing.assert_close(head(fmap, xyz + d, valid), out, atol=1e-5, rtol=0)
    torch.testing.assert_close(head.anchor_points, anchor + d.view(1, 3), atol=1e-5, rtol=0)
    plain = PointMapKeypoints(8, n_keypoints=6)
    assert plain.out_dim == 18 and not torch.allclose(plain(fmap, xyz + d, valid), plain(fmap, xyz, valid))


def test_the_anchor_target_is_where_the_told_calibration_shows_the_gripper():
    policy = build(extra={"pm_anchor": "gripper"}).train()
    batch = make_batch()
    raw = policy._true_state(batch)
    raw[..., :3] = torch.tensor(np.random.default_rng(1).uniform(LO, HI, (B, N_OBS, 3)), dtype=torch.float32)
    batch["state"] = policy.normalizer.normalize("state", raw)  # the tool point inside the workspace box
    g = policy._true_state(batch)[:, -1, :3].double().numpy()  # the tool point, base frame (truth)
    true = batch["calib"].double().numpy()
    rng = np.random.default_rng(0)
    told = np.stack([geo.calib_with_error(c, rng.normal(0, 0.02, 3), rng.normal(0, 0.03, 3)) for c in true])
    batch = {**batch, "calib": torch.tensor(told, dtype=torch.float32), "calib_true": batch["calib"]}
    target = policy.anchor_target(batch).view(B, -1, 3)[:, -1].double().numpy()  # the newest frame's
    for i in range(B):  # the pixel showing g through the true camera, lifted through the told one
        uv, z = geo.project_base_points(g[i][None], geo.calib_to_pose(true[i]), batch["intrinsics"][i].numpy())
        cam = geo.backproject(uv, z, batch["intrinsics"][i].numpy())
        seen = geo.transform_points(geo.pose_inv(geo.calib_to_pose(told[i])), cam)[0]
        np.testing.assert_allclose(target[i], (seen - (np.array(LO) + HI) / 2) / ((np.array(HI) - LO) / 2), atol=1e-4)
    assert np.abs(target - ((g - (np.array(LO) + HI) / 2) / ((np.array(HI) - LO) / 2))).max() > 0.01  # the error shows
    loss = policy.compute_loss(batch, generator=torch.Generator().manual_seed(1))
    loss.backward()
    assert torch.isfinite(loss) and policy.obs_encoder.frame_encoder.backbone.head.to_maps.weight.grad.abs().sum() > 0
    a = predict(policy.eval(), make_batch())
    assert a.shape == (B, HORIZON, 9) and torch.isfinite(a).all()
    for extra, kw, msg in (({"pm_anchor": "hand"}, {}, "pm_anchor"), ({"pm_anchor": "gripper", "pm_relative": True}, {}, "excludes"),
                           ({"pm_anchor": "gripper"}, {"calib_noise": 0.01}, "excludes")):  # fmt: skip
        with pytest.raises(BadConfigError, match=msg):
            build(extra=extra, **kw)
