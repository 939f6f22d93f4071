"""Calibration error in physical units (issue 34): a rigid error of a stated size, told to the
policy per episode at test (`anyview eval --calib-error 1cm,1deg`) and per sample in training
(`calib_error=3cm,3deg`), never changing the true camera."""

from __future__ import annotations

import numpy as np
import pytest
from store_cache import generate as cached_generate

from anyview import geometry as geo
from anyview.cli import main
from anyview.data.dataset import FreeViewDataset
from anyview.errors import BadConfigError
from anyview.evaluation import EvalConfig, evaluate
from anyview.evaluation.agents import ChunkAgent
from anyview.policies.calib_est.modeling import calib_errors


def sizes(told, true):
    """(centre distances in metres, rotation angles in degrees) between rows of calibrations."""
    errs = [calib_errors(x, y) for x, y in zip(np.atleast_2d(told), np.atleast_2d(true))]
    return np.asarray([e["centre_mm"] / 1000.0 for e in errs]), np.asarray([e["rot_deg"] for e in errs])


CAM = geo.pose_to_calib(geo.pose_inv(geo.look_at([1.1, 0.4, 1.3], [0.0, 0.0, 0.8])))  # T_cam_from_base


@pytest.mark.parametrize("spec,t,r", [("1cm,1deg", 0.01, 1.0), ("5mm,0.5deg", 0.005, 0.5), ("0.03m,0.05rad", 0.03, np.degrees(0.05)), ("0,0", 0, 0)])
def test_parse_and_the_error_has_the_norm_and_angle_asked(spec, t, r):
    assert geo.parse_calib_error(spec) == pytest.approx((t, r))
    rng = np.random.default_rng(3)
    for _ in range(20):
        d = geo.random_unit_vectors(rng, 2)
        told = geo.calib_with_error(CAM, d[0] * t, d[1] * np.radians(r))
        dist, ang = sizes(told, CAM)
        assert dist[0] == pytest.approx(t, abs=1e-9) and ang[0] == pytest.approx(r, abs=1e-5)


@pytest.mark.parametrize("bad", ["1,1", "1cm", "1cm,1deg,1", "xcm,1deg", "-1cm,1deg", "1cm,1m", "nancm,1deg"])
def test_bad_sizes_are_named(bad):
    with pytest.raises(ValueError, match="calibration error"):
        geo.parse_calib_error(bad)


def test_a_rotation_turns_the_camera_about_its_own_centre():
    down = geo.calib_to_pose(CAM)[1, :3]  # the camera's y axis in the base frame, square to its view
    told = geo.calib_with_error(CAM, np.zeros(3), down * np.radians(2.0))
    np.testing.assert_allclose(geo.camera_centre(told), geo.camera_centre(CAM), atol=1e-12)
    # A base point 1 m straight ahead of the camera is seen sin(2 deg) off the axis.
    t_true, t_told = geo.calib_to_pose(CAM), geo.calib_to_pose(told)
    p = geo.transform_points(geo.pose_inv(t_true), [0.0, 0.0, 1.0])  # 1 m in front of the true camera
    seen = geo.transform_points(t_told, p)
    assert np.linalg.norm(seen[:2]) == pytest.approx(np.sin(np.radians(2.0)), rel=1e-6)


def test_eval_error_is_per_episode_seeded_and_exact_in_size():
    agent = ChunkAgent(policy=None, n_obs=2, n_action_steps=1, calib_error=(0.02, 2.0))
    obs = {"calib": CAM.copy()}
    told = {}
    for seed in (7, 8, 7):
        agent.reset(seed)
        told.setdefault(seed, []).append(agent.told_calib(obs))
    np.testing.assert_array_equal(told[7][0], told[7][1])
    assert not np.allclose(told[7][0], told[8][0])
    dist, ang = sizes(np.stack([told[7][0], told[8][0]]), np.stack([CAM, CAM]))
    np.testing.assert_allclose(dist, 0.02, atol=1e-9)
    np.testing.assert_allclose(ang, 2.0, atol=1e-5)
    np.testing.assert_array_equal(obs["calib"], CAM)  # the true calibration is untouched


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("ce") / "s.zarr"
    cached_generate("lift_cube", 2, path, image_size=32, workers=1, progress=False)
    return path


def test_training_error_is_per_sample_and_epoch_bounded_and_leaves_the_truth(store):
    clean = FreeViewDataset(store, n_obs=2, horizon=4, demo_target="next_event")
    noisy = FreeViewDataset(store, n_obs=2, horizon=4, demo_target="next_event", calib_error=(0.03, 3.0), calib_error_seed=1)
    ts = np.arange(0, len(noisy), 7)
    a, b, again = noisy.batch(ts, epoch=0), noisy.batch(ts, epoch=1), noisy.batch(ts, epoch=0)
    ref = clean.batch(ts)
    np.testing.assert_array_equal(a["calib"].numpy(), again["calib"].numpy())  # a pure function of (seed, epoch, sample)
    assert not np.allclose(a["calib"].numpy(), b["calib"].numpy())  # a fresh error each epoch
    dist, ang = sizes(a["calib"].double().numpy(), ref["calib"].double().numpy())
    assert dist.max() <= 0.03 + 1e-5 and ang.max() <= 3.0 + 0.01
    assert dist.min() < 0.015 < dist.max() and len(np.unique(np.round(dist, 6))) == len(ts)  # sizes spread over [0, T]
    for k in ref:  # everything but the told calibration is the clean dataset's, the targets too
        if k != "calib":
            np.testing.assert_array_equal(a[k].numpy(), ref[k].numpy())
    np.testing.assert_array_equal(noisy.calib, clean.calib)
    np.testing.assert_array_equal(a["calib_true"].numpy(), ref["calib"].numpy())  # what the told one is off from
    assert "calib_true" not in ref
    # __getitem__ gives epoch 0's sample, as the batch reader does.
    np.testing.assert_array_equal(noisy[int(ts[1])]["calib"].numpy(), a["calib"][1].numpy())


def test_training_rejects_a_bad_size(store, tmp_path):
    from anyview.train import TrainConfig, train

    cfg = TrainConfig.from_dict({"batch_size": 4, "max_steps": 1, "calib_error": "3,3", "policy": {"image_size": 32}})
    with pytest.raises(BadConfigError, match="calib_error: calibration error '3,3'"):
        train("pm_dp", store, tmp_path / "run", cfg)
    assert not (tmp_path / "run" / "checkpoints").exists()


def test_cli_eval_records_the_error_and_refuses_bad_ones(tmp_path, capsys):
    out = tmp_path / "e"
    assert main(["eval", "--checkpoint", "expert", "--task", "lift_cube", "--episodes", "1", "--workers", "1",
                 "--calib-error", "1cm,1deg", "--out", str(out)]) == 0  # fmt: skip
    import json

    info = json.loads((out / "eval_info.json").read_text())
    assert info["calib_error"] == {"translation_m": 0.01, "rotation_deg": 1.0}
    cam = info["per_episode"][0]["camera"]  # where the camera stood (plot-views' axes)
    assert set(cam) == {"distance_m", "azimuth_deg", "elevation_deg", "fovy_deg"} and cam["distance_m"] > 0.3
    assert "calib error 1cm,1deg" in capsys.readouterr().out
    for args, msg in ((["--calib-error", "1,1"], "needs a number >= 0 and a unit"),
                      (["--calib-error", "1cm,1deg", "--calib-noise", "0.01"], "exclude each other")):  # fmt: skip
        assert main(["eval", "--checkpoint", "expert", "--task", "lift_cube", "--episodes", "1", *args, "--out", str(tmp_path / "x")]) != 0
        assert msg in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    with pytest.raises(BadConfigError):
        evaluate(EvalConfig("expert", "lift_cube", episodes=1, calib_error="2cm"), tmp_path / "y", progress=False)


def test_self_calibration_refines_the_told_rough_calibration(monkeypatch):
    """--calib self with --calib-error: the markerless fit starts from the rough calibration the
    cell was given, and the policy is told that one until a fit succeeds (never the true one)."""
    import anyview.markerless as mk

    starts = []

    def refuse(frames, intrinsics, robot, config=None, where="", start=None):
        starts.append(start)
        raise mk.MarkerlessError("the fit did not converge")

    monkeypatch.setattr(mk, "fit_episode", refuse)
    agent = ChunkAgent(policy=None, n_obs=2, n_action_steps=1, self_calib_frames=2, calib_error=(0.03, 3.0))
    agent.reset(11)
    obs = {"calib": CAM.copy(), "depth": np.zeros((8, 8), np.uint16), "joints": np.zeros(9), "intrinsics": np.array([8.0, 8.0, 3.5, 3.5])}
    agent._update_self_calib(obs)
    told = agent.told_calib(obs)
    dist, ang = sizes(told, CAM)
    np.testing.assert_allclose(dist, 0.03, atol=1e-9)
    np.testing.assert_allclose(ang, 3.0, atol=1e-5)
    np.testing.assert_allclose(starts[0], geo.calib_to_pose(told))  # the fit started from it
    assert agent.self_failures and "did not converge" in agent.self_failures[0]


def test_self_calibration_takes_one_frame_every_n_steps(monkeypatch):
    import anyview.markerless as mk

    seen = []

    def record(frames, intrinsics, robot, config=None, where="", start=None):
        seen.append([int(f.depth[0, 0]) for f in frames])
        raise mk.MarkerlessError("the fit did not converge")

    monkeypatch.setattr(mk, "fit_episode", record)
    agent = ChunkAgent(policy=None, n_obs=2, n_action_steps=1, self_calib_frames=3, calib_error=(0.01, 1.0), self_calib_every=4)
    agent.reset(3)
    for step in range(20):  # the step number written into each frame's depth, to see which the fit got
        obs = {"calib": CAM.copy(), "depth": np.full((8, 8), step, np.uint16), "joints": np.zeros(9), "intrinsics": np.array([8.0, 8.0, 3.5, 3.5])}
        agent._update_self_calib(obs)
    assert seen == [[0], [0, 4], [0, 4, 8]]  # steps 0, 4 and 8, then K = 3 frames are in
