"""pm_dp's views drawn once per store (TrainConfig.view_cache): a training that reads them is
the training that draws them every step, bit for bit; the cache steps aside wherever a frame's
view is not the frame's alone; the dataset carries per-frame arrays as it carries rgb."""

import numpy as np
import pytest
import torch
from store_cache import generate as cached_generate

from anyview.data.dataset import FreeViewDataset
from anyview.policies import make_policy
from anyview.policies.base import PolicyConfig
from anyview.policies.pm_dp.modeling import VIEW_KEYS
from anyview.train import TrainConfig, load_checkpoint, train

pytestmark = pytest.mark.usefixtures("one_thread")

POLICY = {
    "image_size": 32, "encoder_dim": 16, "state_embed_dim": 16, "down_dims": [16, 32, 64],
    "diffusion_step_embed_dim": 16, "n_groups": 4, "num_inference_steps": 4, "n_obs": 2, "crop": 12,
    "aux_demo_target": "next_event",
}  # fmt: skip
BOX = {"pm_box_lo": [0.3, -0.3, -0.112], "pm_box_hi": [0.8, 0.3, 0.25]}  # pick_cube's workspace


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("view_cache") / "t.zarr"
    cached_generate("pick_cube", 3, path, image_size=32, workers=1, progress=False)
    return path


def tiny(extra: dict, **kw) -> TrainConfig:
    d = {
        "batch_size": 8, "lr": 1e-3, "epochs": 2, "warmup_steps": 2, "log_every": 2, "checkpoint_every": 1000,
        "val_fraction": 0.0, "max_steps": 6, "policy": {**POLICY, "extra": extra},
    }  # fmt: skip
    d.update(kw)
    return TrainConfig.from_dict(d)


@pytest.mark.parametrize(
    "extra",
    [{"pm_view": "top_down", "pm_view_size": 16}, {"pm_view": "workspace", "pm_view_size": 16}],
    ids=["top_down", "workspace"],
)
def test_a_run_on_the_cached_views_is_the_run_that_draws_them(store, tmp_path, capsys, extra):
    runs = {}
    for cache in (False, True):
        train("pm_dp", store, tmp_path / str(cache), tiny(extra, view_cache=cache), progress=False)
        runs[cache] = load_checkpoint(tmp_path / str(cache) / "checkpoints" / "last.pt")
    assert "drew the views of" in capsys.readouterr().out  # the cached run said so, once
    for part, a, b in (
        ("model", runs[False]["model"], runs[True]["model"]),
        ("ema", runs[False]["ema"]["averaged_model"], runs[True]["ema"]["averaged_model"]),
        ("adam", runs[False]["optimizer"]["state"], runs[True]["optimizer"]["state"]),
    ):
        assert a.keys() == b.keys()
        for k in a:
            x, y = (a[k], b[k]) if part != "adam" else (a[k]["exp_avg_sq"], b[k]["exp_avg_sq"])
            assert torch.equal(x, y), (part, k)
    # the runs learnt something (the comparison is not of two untouched initialisations)
    first = make_policy(PolicyConfig.from_dict({**runs[True]["policy_config"]}), None).state_dict()
    assert any(not torch.equal(first[k], runs[True]["model"][k]) for k in first if first[k].is_floating_point())


def test_the_cached_views_are_the_views_a_step_draws(store):
    cfg = PolicyConfig.from_dict(
        {**POLICY, "policy": "pm_dp", "extra": {"pm_view": "top_down", "pm_view_size": 16, **BOX}}
    )
    policy = make_policy(cfg, None)
    ds = FreeViewDataset(store, n_obs=2, horizon=8)
    arrays = policy.view_cache(ds, chunk=7)  # chunks that cut across batches and episodes
    assert set(arrays) == set(VIEW_KEYS) and all(len(a) == len(ds) for a in arrays.values())
    assert arrays["view_rgb"].dtype == np.uint8 and arrays["view_xyz"].dtype == np.float32
    assert arrays["view_valid"].dtype == np.bool_ and arrays["view_valid"].mean() > 0.3
    idx = [0, 5, len(ds) - 1]
    batch = ds.batch(idx)
    enc = policy.obs_encoder.frame_encoder
    drawn = enc.frame_view(batch["rgb"][:, -1], batch["depth"][:, -1], batch["intrinsics"], batch["calib"])
    for key, v in zip(VIEW_KEYS, drawn):
        assert np.array_equal(arrays[key][idx], v.numpy()), key
    ds.attach_frames(arrays)
    batch, item = ds.batch(idx), ds[idx[1]]
    for key in VIEW_KEYS:
        assert batch[key].shape == (3, 2, *arrays[key].shape[1:])
        assert torch.equal(batch[key][1], item[key])  # the sample's window of frames, as rgb
    with pytest.raises(ValueError, match="rows"):
        ds.attach_frames({"x": arrays["view_rgb"][:-1]})
    with pytest.raises(ValueError, match="names of their own"):
        ds.attach_frames({"rgb": arrays["view_rgb"]})
    # the camera input draws no view and refuses one
    with pytest.raises(ValueError, match="no view"):
        make_policy(
            PolicyConfig.from_dict({**POLICY, "policy": "pm_dp", "extra": BOX}), None
        ).obs_encoder.frame_encoder.frame_view(
            batch["rgb"][:, -1], batch["depth"][:, -1], batch["intrinsics"], batch["calib"]
        )


@pytest.mark.parametrize(
    "extra, policy_kw, ds_kw",
    [
        ({}, {}, {}),  # the camera input crops before it lifts: nothing to draw once
        ({"pm_view": "top_down"}, {"calib_noise": 0.01}, {}),  # the paper's sigma, fresh each step
        ({"pm_view": "top_down"}, {}, {"calib_error": (0.01, 1.0)}),  # a wrong calibration per sample
        ({"pm_view": "top_down"}, {"background_removal": "workspace"}, {}),  # its own masks before the view
    ],
    ids=["camera", "calib_noise", "calib_error", "background"],
)
def test_the_cache_steps_aside_where_a_view_is_not_the_frames_alone(store, extra, policy_kw, ds_kw):
    bg = {"bg_box_lo": BOX["pm_box_lo"], "bg_box_hi": BOX["pm_box_hi"]} if policy_kw.get("background_removal") else {}
    cfg = PolicyConfig.from_dict({**POLICY, "policy": "pm_dp", **policy_kw, **bg, "extra": {**extra, **BOX}})
    ds = FreeViewDataset(store, n_obs=2, horizon=8, **ds_kw)
    assert make_policy(cfg, None).view_cache(ds) is None
