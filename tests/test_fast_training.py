"""The fast training path: the vectorised batch reader and its prefetch thread give the same
batches, bf16 autocast stays within a stated tolerance of float32, the crop-first point map is
the full map's crop, and a run with all of it (and sparse `last` checkpoints) still resumes
exactly."""

import json

import numpy as np
import pytest
import torch
from store_cache import generate as cached_generate

from anyview.data.dataset import FreeViewDataset
from anyview.errors import BadConfigError
from anyview.train import TrainConfig, _batches, autocast, load_checkpoint, prefetch, train

pytestmark = pytest.mark.usefixtures("one_thread")

FAST = {"precision": "bf16", "fused_adamw": True, "prefetch": True}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("fast") / "t.zarr"
    cached_generate("lift_cube", 3, path, image_size=32, workers=1, progress=False)
    return path


def tiny(**kw) -> TrainConfig:
    d = {
        "batch_size": 8, "lr": 1e-3, "epochs": 2, "warmup_steps": 2, "log_every": 2, "checkpoint_every": 1000,
        "val_fraction": 0.0, "max_steps": 9,
        "policy": {"image_size": 32, "encoder_dim": 16, "state_embed_dim": 16, "down_dims": [16, 32, 64],
                   "diffusion_step_embed_dim": 16, "n_groups": 4, "num_inference_steps": 4, "n_obs": 2, "crop": 28},
    }  # fmt: skip
    d.update(kw)
    return TrainConfig.from_dict(d)


def test_batch_gather_equals_stacked_samples(store):
    ds = FreeViewDataset(store, n_obs=3, horizon=5, object_target=True)
    idx = np.random.default_rng(0).permutation(len(ds))[:17]
    idx[0], idx[1] = 0, len(ds) - 1  # episode edges: the first frame and the last action repeat
    stacked = {k: torch.stack([ds[int(i)][k] for i in idx]) for k in ds[0]}
    gathered = ds.batch(idx)
    assert gathered.keys() == stacked.keys()
    for k, v in stacked.items():
        assert gathered[k].dtype == v.dtype and torch.equal(gathered[k], v), k


def test_prefetch_yields_the_same_batches_and_raises_the_readers_error(store):
    ds = FreeViewDataset(store, n_obs=2, horizon=4)
    plain = list(_batches(ds, 8, 3, 1))
    ahead = list(prefetch(_batches(ds, 8, 3, 1)))
    assert len(plain) == len(ahead) > 2
    assert all(torch.equal(a[k], b[k]) for a, b in zip(plain, ahead) for k in a)

    def broken():
        yield plain[0]
        raise ValueError("corrupt chunk")

    it = prefetch(broken())
    assert torch.equal(next(it)["rgb"], plain[0]["rgb"])
    with pytest.raises(ValueError, match="corrupt chunk"):
        next(it)
    import threading

    early = prefetch(_batches(ds, 8, 3, 1))
    next(early)
    early.close()  # a consumer that stops mid-epoch stops the reader thread
    assert not any(t.name == "anyview-prefetch" and t.is_alive() for t in threading.enumerate())


@pytest.mark.parametrize("policy", ["dp", "pm_dp"])
def test_bf16_autocast_within_tolerance_of_fp32(store, policy):
    """The same weights, batch and noise: the bf16 loss within 3% of float32's, and the sampled
    actions (normalised units, DDIM 4 steps from the same noise) within 0.05 of them."""
    from anyview.policies import make_policy
    from anyview.policies.base import PolicyConfig
    from anyview.train import _with_point_map_box

    cfg = tiny()
    cfg = _with_point_map_box(cfg, policy, "lift_cube")
    ds = FreeViewDataset(store, n_obs=2, horizon=cfg.policy.horizon)
    torch.manual_seed(0)
    pol = make_policy(PolicyConfig.from_dict({**cfg.policy.to_dict(), "policy": policy}), ds.normalizer)
    batch = ds.batch(np.arange(16))
    dev = torch.device("cpu")
    losses = {}
    for precision in ("fp32", "bf16"):
        with autocast(dev, precision):
            pol.train()
            losses[precision] = float(pol.compute_loss(batch, generator=torch.Generator().manual_seed(1)).detach())
    assert abs(losses["bf16"] - losses["fp32"]) <= 0.03 * losses["fp32"], losses
    pol.eval()
    obs = {k: v for k, v in batch.items() if k != "action"}
    obs["state"] = ds.normalizer.unnormalize("state", obs["state"])
    acts = {}
    for precision in ("fp32", "bf16"):
        with autocast(dev, precision):
            acts[precision] = pol.predict_action(obs, generator=torch.Generator().manual_seed(2)).float()
    a, b = (ds.normalizer.normalize("action", acts[p]) for p in ("fp32", "bf16"))
    assert (a - b).abs().max() < 0.05, float((a - b).abs().max())
    assert not torch.equal(a, b)  # the bf16 path really ran in bf16


def test_crop_first_point_map_is_the_full_maps_crop():
    from anyview.geometry import depth_to_base_points, depth_to_point_map
    from anyview.nn.encoders import CropAugment, shift_intrinsics

    g = torch.Generator().manual_seed(0)
    n, h, w = 3, 20, 24
    depth = torch.rand(n, 1, h, w, generator=g) * 2
    depth[:, :, :2] = 0  # no reading
    intr = torch.tensor([[30.0, 31.0, 11.5, 9.5], [25.0, 25.0, 12.25, 10.0], [40.0, 40.0, 11.0, 9.0]])
    q = torch.randn(n, 4, generator=g)
    calib = torch.cat([torch.randn(n, 3, generator=g), q / q.norm(dim=1, keepdim=True)], 1)
    xyz, valid = depth_to_point_map(depth, intr, calib)
    ref, ref_valid = depth_to_base_points(depth[:, 0], intr, calib)
    torch.testing.assert_close(xyz.permute(0, 2, 3, 1).reshape(n, -1, 3), ref, atol=1e-5, rtol=0)
    assert torch.equal(valid.flatten(1), ref_valid)
    crop = CropAugment((12, 16)).train()
    torch.manual_seed(5)
    corners = crop.windows(n, h, w)
    part, part_valid = depth_to_point_map(crop.crop_at(depth, corners), shift_intrinsics(intr, corners), calib)
    for i, (t, l) in enumerate(zip(*corners)):
        torch.testing.assert_close(part[i], xyz[i, :, t : t + 12, l : l + 16], atol=1e-6, rtol=0)
        assert torch.equal(part_valid[i], valid[i, :, t : t + 12, l : l + 16])


def test_fast_run_resumes_exactly_with_sparse_last_checkpoints(store, tmp_path):
    import anyview.train as T

    cfg = tiny(last_every=4, **FAST)
    full = train("pm_dp", store, tmp_path / "full", cfg, progress=False)

    class Stop(Exception):
        pass

    real = T.train_stage

    def interrupted(*a, **kw):
        def stop(step):
            if step == 7:  # logged at 2, 4, 6; `last` written at 4 only
                raise Stop

        return real(*a, on_step=stop, **kw)

    T.train_stage = interrupted
    try:
        with pytest.raises(Stop):
            train("pm_dp", store, tmp_path / "cut", cfg, progress=False)
    finally:
        T.train_stage = real
    assert load_checkpoint(tmp_path / "cut/checkpoints/last.pt")["step"] == 4
    train("pm_dp", store, tmp_path / "cut", cfg, progress=False)
    a, b = load_checkpoint(full["checkpoint"]), load_checkpoint(tmp_path / "cut/checkpoints/last.pt")
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    assert all(torch.equal(a["ema"][k], b["ema"][k]) for k in a["ema"] if isinstance(a["ema"][k], torch.Tensor))
    recs = [json.loads(x) for x in (tmp_path / "cut/metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in recs] == [2, 4, 6, 8, 9]  # step 6, logged before the kill, once
    ref = [json.loads(x) for x in (tmp_path / "full/metrics.jsonl").read_text().splitlines()]
    assert [r["loss"] for r in recs] == [r["loss"] for r in ref]


@pytest.mark.parametrize(("every", "kept"), [(3, ["step_3.pt", "step_6.pt", "step_9.pt"]), (0, [])])
def test_periodic_checkpoints_every_n_steps_or_none(store, tmp_path, every, kept):
    """``checkpoint_every: 0`` (what the benchmark's trainings run with) keeps last.pt alone."""
    train("dp", store, tmp_path / "run", tiny(checkpoint_every=every), progress=False)
    got = sorted(p.name for p in (tmp_path / "run/checkpoints").iterdir())
    assert got == sorted(["last.pt", *kept]) and load_checkpoint(tmp_path / "run/checkpoints/last.pt")["step"] == 9


@pytest.mark.parametrize(("key", "value", "match"), [
    ("precision", "fp16", "precision must be one of fp32, bf16"),
    ("last_every", 0, "last_every must be >= 1"),
    ("checkpoint_every", -1, "checkpoint_every must be >= 0"),
])  # fmt: skip
def test_bad_fast_settings_are_refused_before_training(store, tmp_path, key, value, match):
    with pytest.raises(BadConfigError, match=match):
        train("dp", store, tmp_path / "run", tiny(**{key: value}), progress=False)
    assert not (tmp_path / "run/checkpoints").exists()


@pytest.mark.parametrize("native", [True, False])
def test_auto_precision_is_bf16_only_where_it_is_native_and_the_run_records_which(store, tmp_path, monkeypatch, native):
    import anyview.train.loop as L

    monkeypatch.setattr(L, "native_bf16", lambda device: native)
    want = "bf16" if native else "fp32"
    assert L.resolve_precision("auto", torch.device("cpu")) == want
    assert L.resolve_precision("fp32", torch.device("cpu")) == "fp32"  # an explicit choice stands
    train("dp", store, tmp_path / "run", tiny(precision="auto", max_steps=1), progress=False)
    import yaml

    assert yaml.safe_load((tmp_path / "run/config.yaml").read_text())["precision"] == want


def test_cpu_fast_preset_is_the_cpu_preset_with_its_own_keys(tmp_path, monkeypatch):
    import anyview.train as T

    cpu, fast = T.load_preset("cpu"), T.load_preset("cpu_fast")
    assert fast["policy"] == cpu["policy"]  # the same networks, data and observation settings
    changed = {k for k in fast if fast[k] != cpu.get(k)}
    assert changed == {"batch_size", "lr", "precision", "fused_adamw", "prefetch", "last_every"}
    TrainConfig.from_dict(fast)
    (tmp_path / "a.yaml").write_text("base: b\nlr: 1.0\npolicy:\n  crop: 40\n")
    (tmp_path / "b.yaml").write_text("base: a\n")
    (tmp_path / "c.yaml").write_text("base: cpu\npolicy:\n  crop: 40\n")
    import anyview.train.config as C

    real = C.preset_path
    monkeypatch.setattr(C, "preset_path", lambda name: tmp_path / f"{name}.yaml" if name in {"a", "b", "c"} else real(name))
    with pytest.raises(BadConfigError, match="its own base"):
        T.load_preset("a")
    c = T.load_preset("c")
    assert c["policy"] == {**cpu["policy"], "crop": 40} and c["batch_size"] == cpu["batch_size"]
