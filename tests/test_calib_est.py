"""The calibration estimator (issue 10): its pose maths against anyview.geometry, the running
mean over an episode, its errors, overfitting one batch, and training through `anyview train`."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from cli_inprocess import anyview
from policy_helpers import fit_one_batch, tiny_normalizer
from store_cache import generate as cached_generate

from anyview import geometry as geo
from anyview.errors import BadConfigError
from anyview.nn.pose import calib_to_pose, quat_to_mat, rot6d_to_mat
from anyview.policies import PolicyConfig, make_policy
from anyview.policies.calib_est.modeling import RunningCalibration, calib_errors, project_rotation, to_calib

CFG = PolicyConfig(
    policy="calib_est", n_obs=1, image_size=32, extra={"est_width": 16, "est_keypoints": 8, "est_hidden": 32}
)


def cameras(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    eyes = np.stack([rng.uniform(1.2, 2.0, n), rng.uniform(-0.8, 0.8, n), rng.uniform(0.6, 1.4, n)], -1)
    calib = np.stack([geo.pose_to_calib(geo.pose_inv(geo.look_at(e, (0.5, 0.0, 0.0)))) for e in eyes])
    return eyes, calib


def test_torch_pose_maths_match_geometry():
    _, calib = cameras(5)
    t = calib_to_pose(torch.tensor(calib))
    for i in range(5):
        np.testing.assert_allclose(t[i].numpy(), geo.calib_to_pose(calib[i]), atol=1e-9)
    r = quat_to_mat(torch.tensor(calib[:, 3:]))
    six = torch.cat([r[..., 0], r[..., 1]], dim=-1) * 3.0  # scale does not matter
    np.testing.assert_allclose(rot6d_to_mat(six).numpy(), r.numpy(), atol=1e-9)


def test_to_calib_running_mean_and_errors():
    eyes, calib = cameras(1)
    r = geo.calib_to_pose(calib[0])[:3, :3]
    np.testing.assert_allclose(to_calib(eyes[0], r), calib[0], atol=1e-9)
    # Two estimates 2 cm either side of the centre and +-3 degrees about one axis average to the truth.
    tilt = geo.quat_to_mat(geo.quat_from_rotvec([0.0, 0.0, np.radians(3.0)]))
    run = RunningCalibration()
    run.add(eyes[0] + [0.02, 0, 0], tilt @ r)
    mean = run.add(eyes[0] - [0.02, 0, 0], tilt.T @ r)
    e = calib_errors(mean, calib[0])
    assert e["centre_mm"] < 1e-6 and e["rot_deg"] < 0.01
    one = calib_errors(to_calib(eyes[0] + [0.0, 0.03, 0.04], tilt @ r), calib[0])
    assert one["centre_mm"] == pytest.approx(50.0) and one["rot_deg"] == pytest.approx(3.0, abs=1e-6)
    assert np.allclose(project_rotation(r + 1e-3), r, atol=2e-3)


def batch(n: int = 8, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    _, calib = cameras(n, seed)
    return {
        "rgb": torch.randint(0, 256, (n, 1, 3, 32, 32), generator=g, dtype=torch.uint8),
        "depth": torch.rand(n, 1, 1, 32, 32, generator=g) + 0.5,
        "state": torch.rand(n, 1, 9, generator=g),
        "calib": torch.tensor(calib, dtype=torch.float32),
        "intrinsics": torch.tensor(geo.intrinsics_from_fovy(60.0, 32, 32), dtype=torch.float32).expand(n, 4),
        "action": torch.zeros(n, 8, 9),
    }


def test_shapes_overfit_and_refusals():
    torch.manual_seed(0)
    est = make_policy(CFG, tiny_normalizer())
    c, r = est.estimate(batch())
    assert c.shape == (8, 3) and r.shape == (8, 3, 3)
    np.testing.assert_allclose((r @ r.transpose(1, 2)).numpy(), np.broadcast_to(np.eye(3), (8, 3, 3)), atol=1e-5)
    losses = fit_one_batch(est, batch(), steps=150, lr=3e-3)
    assert losses[-1] < losses[0] / 10
    with pytest.raises(BadConfigError, match="no random crop"):
        make_policy(replace(CFG, crop=28), None)
    with pytest.raises(BadConfigError, match="unknown calibration-estimator settings"):
        make_policy(replace(CFG, extra={"est_nope": 1}), None)
    with pytest.raises(BadConfigError, match="estimates calibrations"):
        est.predict_action(batch())


def test_noise_curriculum_ramps_and_keeps_clean_samples():
    cfg = PolicyConfig(policy="cal_dp", image_size=32, encoder_dim=16, state_embed_dim=16, down_dims=(16, 32, 64),
                       diffusion_step_embed_dim=16, n_groups=4, calib_noise=0.1, calib_noise_schedule="curriculum")  # fmt: skip
    pol = make_policy(cfg, tiny_normalizer())
    g = torch.Generator().manual_seed(0)
    pol.set_progress(0.0)
    assert torch.count_nonzero(pol.noise_std(1000, g, torch.device("cpu"))) == 0
    pol.set_progress(0.25)  # half way up the ramp (ramp = first half of the stage)
    s = pol.noise_std(4000, g, torch.device("cpu"))
    assert 0.45 < (s == 0).float().mean() < 0.55 and s.max() <= 0.05 and s.max() > 0.049
    pol.set_progress(0.9)
    s = pol.noise_std(4000, g, torch.device("cpu"))
    assert s.max() <= 0.1 and s.max() > 0.099
    const = make_policy(replace(cfg, calib_noise_schedule="constant"), tiny_normalizer())
    assert torch.equal(const.noise_std(3, g, torch.device("cpu")), torch.full((3,), 0.1))
    with pytest.raises(Exception, match="calibration noise schedule"):
        make_policy(replace(cfg, calib_noise_schedule="nope"), None)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_train_estimator_and_evaluate_with_its_estimate(tmp_path):
    import json

    from anyview.evaluation.calib_est import held_out_errors
    from anyview.train import TrainConfig, train

    store = tmp_path / "s.zarr"
    cached_generate("lift_cube", 2, store, image_size=32, workers=1, progress=False)
    tiny = {
        "batch_size": 8,
        "epochs": 1,
        "warmup_steps": 1,
        "log_every": 1,
        "max_steps": 3,
        "val_fraction": 0.5,
        "threads": 1,
    }
    net = {"image_size": 32, "encoder_dim": 16, "state_embed_dim": 16, "down_dims": [16, 32, 64], "diffusion_step_embed_dim": 16,
           "n_groups": 4, "num_inference_steps": 2, "n_obs": 2}  # fmt: skip
    train(
        "calib_est",
        store,
        tmp_path / "est",
        TrainConfig.from_dict({**tiny, "policy": {**net, "extra": CFG.extra}}),
        progress=False,
    )
    train("cal_dp", store, tmp_path / "pol", TrainConfig.from_dict({**tiny, "policy": net}), progress=False)
    err = held_out_errors(tmp_path / "est", store)
    assert len(err["episodes"]) == 1 and err["per_episode"][0]["frames"] > 5
    assert np.isfinite(err["summary"]["episode_mean_centre_mm_median"])

    base = ["eval", "--checkpoint", str(tmp_path / "pol"), "--task", "lift_cube", "--episodes", "1", "--workers", "1"]
    r = anyview(*base, "--calib", "estimated", "--estimator", tmp_path / "est", "--out", tmp_path / "ev")
    assert r.returncode == 0, r.stderr
    info = json.loads((tmp_path / "ev" / "eval_info.json").read_text())
    assert info["calib_source"] == "estimated"
    e = info["per_episode"][0]["calib_estimate_error"]
    assert set(e["first"]) == {"centre_mm", "rot_deg", "rms_component"} and e["last"]["centre_mm"] >= 0
    for extra, msg in ((["--calib", "estimated"], "needs --estimator"),
                       (["--calib", "estimated", "--estimator", str(tmp_path / "pol")], "not a calib_est run"),
                       (["--calib", "estimated", "--estimator", str(tmp_path / "est"), "--calib-noise", "0.1"], "exclude each other")):  # fmt: skip
        r = anyview(*base, *extra, "--out", tmp_path / "bad")
        assert r.returncode == 2 and msg in r.stderr and r.stderr.count("\n") == 1, r.stderr
    r = anyview(*base[:2], tmp_path / "est", *base[3:], "--out", tmp_path / "bad")
    assert r.returncode == 2 and "is a calibration estimator" in r.stderr


def test_cpu_preset_crop_is_off_for_the_estimator_but_an_explicit_crop_is_refused(capsys):
    # `anyview benchmark --suite calib_free --scale cpu` trains calib_est with the cpu preset,
    # whose 56 px crop the estimator must not take (it moves the principal point).
    from anyview.train import TrainConfig, apply_overrides, load_preset

    assert load_preset("cpu", "dp")["policy"]["crop"] == 56
    est = TrainConfig.from_dict(load_preset("cpu", "calib_est"))
    assert est.policy.crop is None and "policy.crop=56 is off for calib_est" in capsys.readouterr().out
    make_policy(replace(est.policy, policy="calib_est", n_obs=1, n_obs_images=1), None)  # builds: no crop
    forced = TrainConfig.from_dict(apply_overrides(load_preset("cpu", "calib_est"), ["policy.crop=56"]))
    with pytest.raises(BadConfigError, match="no random crop"):
        make_policy(replace(forced.policy, policy="calib_est", n_obs=1, n_obs_images=1), None)
