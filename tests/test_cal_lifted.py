"""Cal. DP with ``cal_input=lifted``: the twin reads the frozen encoder's keypoints lifted onto the
table plane through the told calibration. The lifted points against an independent ray-plane
computation (crop window and intrinsics shift included), the zero-gate start, the twin's use
of the calibration, the refusals, and a short train + closed-loop evaluation."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from policy_helpers import TINY_DIFFUSION, TINY_HORIZON, TINY_N_OBS, predict, tiny_normalizer, train_steps
from store_cache import generate as cached_generate

from anyview import geometry as geo
from anyview.errors import BadConfigError, UnknownNameError
from anyview.policies import make_policy
from anyview.sim.camera import Camera
from anyview.sim.tasks import TASKS
from anyview.sim.tasks.common import TABLE_TOP_Z

pytestmark = pytest.mark.usefixtures("one_thread")

B, N_OBS, HORIZON, SIZE, CROP = 3, TINY_N_OBS, TINY_HORIZON, 32, 28
LO, HI = [0.3, -0.3, TABLE_TOP_Z], [0.8, 0.3, 0.25]
BOX = {"pm_box_lo": LO, "pm_box_hi": HI}
DP = replace(TINY_DIFFUSION, image_size=SIZE, crop=CROP)
LIFTED = replace(DP, policy="cal_dp", cal_input="lifted", extra=BOX)


def build(cfg, seed: int = 0):
    torch.manual_seed(seed)
    return make_policy(cfg, tiny_normalizer()).eval()


def stage2(dp, **kw):
    cal = build(replace(LIFTED, **kw), seed=1)
    cal.load_stage1(dp.state_dict())
    cal.start_stage2()
    return cal


def make_batch(seed: int = 0) -> dict[str, torch.Tensor]:
    """Random frames of cameras looking down at the table, so every pixel's ray meets it."""
    g = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    cams = [Camera(np.array([1.2, 0.0, 0.9]) + rng.uniform(-0.15, 0.15, 3), np.array([0.55, 0.0, TABLE_TOP_Z]), 40.0, SIZE, SIZE)
            for _ in range(B)]  # fmt: skip
    return {
        "rgb": torch.randint(0, 256, (B, N_OBS, 3, SIZE, SIZE), generator=g, dtype=torch.uint8),
        "depth": 0.8 + torch.rand(B, N_OBS, 1, SIZE, SIZE, generator=g),
        "state": torch.rand(B, N_OBS, 9, generator=g) * 2 - 1,
        "action": torch.rand(B, HORIZON, 9, generator=g) * 2 - 1,
        "calib": torch.tensor(np.array([c.calib for c in cams]), dtype=torch.float32),
        "intrinsics": torch.tensor(np.array([c.intrinsics for c in cams]), dtype=torch.float32),
    }


def table_points(calib: np.ndarray, intrinsics: np.ndarray, rows: range, cols: range) -> np.ndarray:
    """Where the rays of pixels (rows x cols, full-image coordinates) meet the table, base frame
    [n, 3], worked out here in float64 from the pose: the reference for the policy's lifting."""
    base_from_cam = geo.pose_inv(geo.calib_to_pose(calib))
    fx, fy, cx, cy = intrinsics
    v, u = np.meshgrid(np.array(rows, float), np.array(cols, float), indexing="ij")
    rays = base_from_cam[:3, :3] @ np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)]).reshape(3, -1)
    origin = base_from_cam[:3, 3:]
    return (origin + rays * (TABLE_TOP_Z - origin[2]) / rays[2]).T


def test_lifted_keypoints_are_the_table_points_of_the_pixels_the_encoder_sees() -> None:
    policy = build(LIFTED)
    to_maps = policy.obs_encoder.rgbd_encoder.backbone.pool.to_maps
    with torch.no_grad():  # flat attention: every keypoint is the mean table point of the crop
        to_maps.weight.zero_()
        to_maps.bias.zero_()
    batch = make_batch()
    inputs = policy._inputs(batch, False, None)
    top = (SIZE - CROP) // 2
    assert inputs["rgb"].shape[-2:] == (CROP, CROP)
    assert torch.equal(inputs["rgb"], batch["rgb"][..., top : top + CROP, top : top + CROP])
    assert torch.allclose(inputs["intrinsics"][:, 2:], batch["intrinsics"][:, 2:] - top)
    with torch.no_grad():
        lifted = policy._lift(inputs, inputs["calib"]).view(B, policy.obs_encoder.n_images, -1, 3)
    lo, hi = np.array(LO), np.array(HI)
    window = range(top, top + CROP)
    for i in range(B):
        pts = table_points(batch["calib"][i].double().numpy(), batch["intrinsics"][i].double().numpy(), window, window)
        want = np.clip((pts - (lo + hi) / 2) / ((hi - lo) / 2), -1, 1).mean(0)
        assert np.allclose(lifted[i].numpy(), want, atol=2e-3)  # every keypoint, every frame
    # In training each sample gets its own window: the intrinsics follow it.
    policy.train()
    torch.manual_seed(4)
    moved = policy._inputs(batch, True, None)
    shift = batch["intrinsics"][:, 2:] - moved["intrinsics"][:, 2:]
    for i in range(B):
        dx, dy = (int(s) for s in shift[i].round())
        assert torch.equal(moved["depth"][i], batch["depth"][i][..., dy : dy + CROP, dx : dx + CROP])


def test_lifted_twin_starts_as_the_dp_and_learns_to_read_the_calibration() -> None:
    dp = build(DP)
    cal = stage2(dp)
    batch = make_batch()
    assert torch.equal(predict(cal, batch), predict(dp, batch))  # zero gates: stage 2 starts at the DP
    assert cal.cal_lift_proj is not None and cal.cal_lift_proj.weight.requires_grad
    assert not any(p.requires_grad for p in cal.obs_encoder.parameters())  # DP's keypoints stay DP's
    before = cal.cal_lift_proj.weight.detach().clone()
    train_steps(cal, batch, 5, lr=1e-2)
    assert not torch.equal(cal.cal_lift_proj.weight, before)
    # The same images told another camera: other table points, another action chunk.
    moved = dict(batch, calib=batch["calib"] + torch.tensor([0.05, 0.0, 0.0, 0, 0, 0, 0]))
    assert not torch.allclose(predict(cal, batch), predict(cal, moved), atol=1e-4)


def test_the_copied_encoder_trains_and_the_dps_stays() -> None:
    dp = build(DP)
    cal = stage2(dp, cal_lift_encoder="copy")
    batch = make_batch()
    assert torch.equal(predict(cal, batch), predict(dp, batch))
    frozen = cal.obs_encoder.rgbd_encoder.backbone
    assert all(torch.equal(a, b) for a, b in zip(cal.cal_backbone.parameters(), frozen.parameters()))
    train_steps(cal, batch, 3, lr=1e-2)
    dp_backbone = dp.obs_encoder.rgbd_encoder.backbone
    assert all(torch.equal(a, b) for a, b in zip(frozen.parameters(), dp_backbone.parameters()))
    assert any(not torch.equal(a, b) for a, b in zip(cal.cal_backbone.parameters(), frozen.parameters()))
    assert cal.cal_lift_aux is None  # no object loss in this config


def test_the_copied_encoder_learns_the_objects_from_its_lifted_keypoints() -> None:
    # With the preset's object loss the copy's keypoints must say where the objects are; behind
    # closed zero gates that head's gradient is the only one reaching the copy at the first step.
    dp = build(replace(DP, aux_object_weight=1.0, aux_object_dim=3, aux_object_frame="base"))
    cal = stage2(dp, cal_lift_encoder="copy", aux_object_weight=1.0, aux_object_dim=3, aux_object_frame="base")
    assert cal.cal_lift_aux is not None and cal.cal_lift_aux.weight.requires_grad
    batch = dict(make_batch(), object_base=torch.randn(B, 3, generator=torch.Generator().manual_seed(5)))
    cal.train()
    loss = cal.compute_loss(batch, generator=torch.Generator().manual_seed(7))
    loss.backward()
    grads = [p.grad for p in cal.cal_backbone.parameters()]
    assert any(g is not None and g.abs().sum() > 0 for g in grads)


def test_lifted_settings_are_refused_in_one_line() -> None:
    with pytest.raises(BadConfigError, match="pm_box_lo/pm_box_hi"):
        build(replace(LIFTED, extra={}))
    with pytest.raises(BadConfigError, match="below pm_box_hi"):
        build(replace(LIFTED, extra={"pm_box_lo": HI, "pm_box_hi": LO}))
    with pytest.raises(BadConfigError, match="small_cnn"):
        build(replace(LIFTED, encoder="resnet18_gn"))
    with pytest.raises(UnknownNameError, match="lifted-keypoint encoder"):
        build(replace(LIFTED, cal_lift_encoder="twin"))
    with pytest.raises(BadConfigError, match="pm_clip"):
        build(replace(LIFTED, extra={**BOX, "pm_clip": "x"}))


@pytest.mark.slow  # the lifted Cal. DP's two stages, an episode and the probes, end to end (~15 s): make test-slow, and CI, run it
def test_train_both_stages_and_evaluate_one_episode(tmp_path) -> None:
    from anyview.data.dataset import FreeViewDataset
    from anyview.data.generate import generate
    from anyview.evaluation import EvalConfig, evaluate
    from anyview.evaluation.probes import first_frame_features, grasp_steps, lifted_probe
    from anyview.train import TrainConfig, load_checkpoint, load_policy, train

    store = tmp_path / "s.zarr"
    generate("pick_cube", 10, store, image_size=32, workers=1, progress=False)
    policy = {"image_size": 32, "encoder_dim": 16, "state_embed_dim": 16, "down_dims": [16, 32, 64],
              "diffusion_step_embed_dim": 16, "n_groups": 4, "num_inference_steps": 2, "n_obs": 2,
              "n_obs_images": 1, "horizon": 8, "crop": 28}  # fmt: skip
    base = {"batch_size": 8, "epochs": 1, "warmup_steps": 1, "log_every": 1, "max_steps": 2, "val_fraction": 0.0}
    old = torch.get_num_threads()
    train("dp", store, tmp_path / "dp", TrainConfig.from_dict({**base, "policy": policy}), progress=False)
    cfg = TrainConfig.from_dict({**base, "policy": {**policy, "cal_input": "lifted"}})
    r = train("cal_dp", store, tmp_path / "cal", cfg, init=tmp_path / "dp", progress=False)
    torch.set_num_threads(old)
    assert r["steps"] == 2
    pc = load_checkpoint(tmp_path / "cal")["policy_config"]
    ws = TASKS["pick_cube"].workspace
    assert pc["cal_input"] == "lifted" and pc["extra"] == {"pm_box_lo": list(ws.lo), "pm_box_hi": list(ws.hi)}
    info = evaluate(EvalConfig(str(tmp_path / "cal"), "pick_cube", episodes=1, workers=1, n_action_steps=8),
                    tmp_path / "eval", progress=False)  # fmt: skip
    assert info["policy"] == "cal_dp" and info["aggregated"]["n_episodes"] == 1
    # The offline screen of the same idea: linear probes of the grasp position from the DP's
    # features with the calibration, and from its keypoints lifted onto the table.
    dp = load_policy(tmp_path / "dp")
    ds = FreeViewDataset(store, n_obs=2, horizon=8, normalizer=dp.normalizer)
    keep = grasp_steps(ds) >= 0
    feats, _ = first_frame_features(dp, ds)
    r = lifted_probe(dp, ds, feats[keep], keep, ds.action[grasp_steps(ds)[keep], :3])
    assert set(r) == {"features_calib_probe_mean_mm", "lifted_probe_mean_mm", "lifted_probe_median_mm"}
    assert all(np.isfinite(v) and v > 0 for v in r.values())
    # With its own encoder the twin is probed on the keypoints it is told; fresh from stage 1 the
    # copy is the DP's backbone, so both probes read the same keypoints.
    twin_cfg = replace(load_policy(tmp_path / "cal").config, cal_lift_encoder="copy")
    twin = make_policy(twin_cfg, dp.normalizer).eval()
    twin.load_stage1(dp.state_dict())
    t = lifted_probe(twin, ds, feats[keep], keep, ds.action[grasp_steps(ds)[keep], :3])
    assert t["twin_lifted_probe_mean_mm"] == pytest.approx(r["lifted_probe_mean_mm"], rel=1e-5)


def test_stage2_on_another_store_keeps_stage1s_normaliser(tmp_path) -> None:
    # Cross-fitting (stage 2 on episodes stage 1 never saw) must not refit the units the frozen DP
    # reads and writes; a store of another task is refused before anything is written.
    from anyview.data.dataset import FreeViewDataset, Normalizer
    from anyview.data.generate import generate
    from anyview.train import TrainConfig, load_checkpoint, train

    cached_generate("pick_cube", 3, tmp_path / "a.zarr", image_size=32, workers=1, progress=False)
    generate("pick_cube", 3, tmp_path / "b.zarr", image_size=32, seed=50, workers=1, progress=False)
    cached_generate("lift_cube", 2, tmp_path / "c.zarr", image_size=32, workers=1, progress=False)  # another task
    policy = {"image_size": 32, "encoder_dim": 16, "state_embed_dim": 16, "down_dims": [16, 32, 64],
              "diffusion_step_embed_dim": 16, "n_groups": 4, "num_inference_steps": 2, "n_obs": 2,
              "n_obs_images": 1, "horizon": 8, "crop": 28}  # fmt: skip
    cfg = TrainConfig.from_dict({"batch_size": 8, "epochs": 1, "warmup_steps": 1, "log_every": 1, "max_steps": 1,
                                 "val_fraction": 0.0, "policy": policy})  # fmt: skip
    old = torch.get_num_threads()
    train("dp", tmp_path / "a.zarr", tmp_path / "dp", cfg, progress=False)
    train("cal_dp", tmp_path / "b.zarr", tmp_path / "cal", cfg, init=tmp_path / "dp", progress=False)
    with pytest.raises(BadConfigError, match="trained on task 'pick_cube'"):
        train("cal_dp", tmp_path / "c.zarr", tmp_path / "bad", cfg, init=tmp_path / "dp", progress=False)  # lift_cube
    torch.set_num_threads(old)
    assert not (tmp_path / "bad").exists()
    want = Normalizer.from_json(load_checkpoint(tmp_path / "dp")["normalizer"])
    got = Normalizer.from_json(load_checkpoint(tmp_path / "cal")["normalizer"])
    refit = FreeViewDataset(tmp_path / "b.zarr", n_obs=2, horizon=8).normalizer  # what b alone would give
    assert not np.array_equal(refit.lo["state"], want.lo["state"])  # (so the check below can fail)
    for key in ("state", "action"):
        assert np.array_equal(got.lo[key], want.lo[key]) and np.array_equal(got.hi[key], want.hi[key])
