"""The STN baselines (paper A.5) and the canonical view they align to: `generate --canonical-view`
writes extra arrays and leaves the free-view ones bit-identical, one canonical camera per task,
stores with and without them validate, the STN starts as the identity, overfits a batch,
rebuilds from its weights, refuses stores without canonical frames, and trains end to end."""

from __future__ import annotations

import shutil
from dataclasses import replace

import numpy as np
import pytest
import torch
import zarr
from policy_helpers import fit_one_batch, predict, tiny_normalizer
from store_cache import generate as cached_generate

from anyview.data.dataset import FreeViewDataset, Normalizer
from anyview.data.generate import canonical_camera, generate, render_canonical
from anyview.data.store import (
    CANONICAL_CAMERA,
    CANONICAL_DATA,
    DATA,
    META,
    StoreError,
    StoreWriter,
    open_store,
    store_summary,
)
from anyview.errors import BadConfigError
from anyview.nn.encoders import small_cnn
from anyview.policies import POLICIES, STN_POLICIES, PolicyConfig, make_policy
from anyview.policies.stn import SpatialTransformer, STNBackbone

B, N_OBS, HORIZON, SIZE = 4, 2, 8, 32
BASE = PolicyConfig(
    n_obs=N_OBS, horizon=HORIZON, image_size=SIZE, encoder_dim=16, state_embed_dim=16,
    down_dims=(16, 32, 64), diffusion_step_embed_dim=16, n_groups=4, num_inference_steps=4,
    bct_width=32, bct_layers=1, bct_heads=2, bct_dropout=0.0, extra={"stn_hidden": 8},
)  # fmt: skip
NAMES = ("stn_dp", "stn_bct")


pytestmark = pytest.mark.usefixtures("one_thread")


# ---------------------------------------------------------------- canonical-view generation


@pytest.fixture(scope="module")
def stores(tmp_path_factory) -> tuple:
    d = tmp_path_factory.mktemp("stn")
    plain, canon = d / "plain.zarr", d / "canon.zarr"
    cached_generate("lift_cube", 2, plain, image_size=SIZE, workers=1, progress=False)
    generate("lift_cube", 2, canon, image_size=SIZE, workers=1, progress=False, canonical_view=True)
    return plain, canon


def test_canonical_arrays_and_free_view_bit_identical(stores) -> None:
    plain, canon = stores
    p, c = open_store(plain), open_store(canon)
    n = c["data/state"].shape[0]
    assert c["data/canonical_rgb"].shape == (n, SIZE, SIZE, 3) and c["data/canonical_rgb"].dtype == np.uint8
    assert c["data/canonical_depth"].shape == (n, SIZE, SIZE) and c["data/canonical_depth"].dtype == np.uint16
    assert c["meta/canonical_extrinsics"].shape == (4, 4) and c["meta/canonical_intrinsics"].shape == (4,)
    assert c.attrs["canonical_view"] is True and "canonical_view" not in p.attrs
    assert not any(f"data/{k}" in p for k in CANONICAL_DATA)
    # Rendering the canonical view between frames changes nothing of the SPEC §4 arrays.
    for group, specs in (("data", DATA), ("meta", META)):
        for k in specs:
            assert np.array_equal(p[f"{group}/{k}"][:], c[f"{group}/{k}"][:]), f"{group}/{k}"
    crgb, cdepth = c["data/canonical_rgb"][:], c["data/canonical_depth"][:]
    assert not np.array_equal(crgb, c["data/rgb"][:])  # another camera
    assert (cdepth > 0).mean() > 0.9 and 300 < np.median(cdepth[cdepth > 0]) < 3000  # the table, in mm
    assert crgb.std() > 5  # not a blank image
    assert store_summary(c)["canonical_view"] and not store_summary(p)["canonical_view"]


def test_canonical_camera_is_the_same_for_every_episode(stores) -> None:
    from anyview.sim.env import FreeViewEnv

    _, canon = stores
    root = open_store(canon)
    with FreeViewEnv("lift_cube", image_size=SIZE) as env:
        cam = canonical_camera(env)
        np.testing.assert_allclose(root["meta/canonical_extrinsics"][...], cam.extrinsics, atol=1e-6)
        np.testing.assert_allclose(root["meta/canonical_intrinsics"][...], cam.intrinsics, atol=1e-6)
        # The free cameras of the two episodes differ; the canonical one is theirs both.
        assert not np.allclose(root["meta/extrinsics"][0], root["meta/extrinsics"][1])
        frames = []
        for seed in (0, 1):
            env.reset(seed)
            assert np.allclose(canonical_camera(env).extrinsics, cam.extrinsics)
            before = env.observe()
            frames.append(render_canonical(env, cam))
            after = env.observe()  # the free camera is back where it was
            assert np.array_equal(before["rgb"], after["rgb"]) and np.array_equal(before["depth"], after["depth"])
        # Two scenes from one fixed camera: the static table and background mostly agree.
        same = (np.abs(frames[0][1].astype(int) - frames[1][1].astype(int)) <= 2).mean()
        assert same > 0.7, same
    # An episode rendered from another canonical camera is refused before anything is written.
    w = StoreWriter(zarr.open_group(str(canon), mode="r"))
    ep = {"state": np.zeros((1, 9)), "canonical_rgb": np.zeros((1, SIZE, SIZE, 3)), "canonical_depth": np.zeros((1, SIZE, SIZE)),
          "canonical_extrinsics": np.eye(4), "canonical_intrinsics": cam.intrinsics}  # fmt: skip
    with pytest.raises(StoreError, match="canonical_extrinsics differs"):
        w.append(ep)


def test_store_validation_with_canonical_arrays(stores, tmp_path) -> None:
    _, canon = stores
    missing = tmp_path / "missing.zarr"
    shutil.copytree(canon, missing)
    shutil.rmtree(missing / "meta/canonical_intrinsics")
    with pytest.raises(StoreError, match="meta/canonical_intrinsics is missing"):
        open_store(missing)
    short = tmp_path / "short.zarr"
    shutil.copytree(canon, short)
    a = zarr.open_group(str(short), mode="r+")["data/canonical_depth"]
    a.resize((a.shape[0] - 1, *a.shape[1:]))
    with pytest.raises(StoreError, match="incomplete"):  # what a killed write leaves: --resume cuts it
        open_store(short)
    attrs = dict(zarr.open_group(str(short), mode="r").attrs)
    with pytest.raises(StoreError, match="with --canonical-view"):
        StoreWriter.resume(short, {k: v for k, v in attrs.items() if k != "canonical_view"})
    w = StoreWriter.resume(short, attrs)  # cuts the interrupted episode, canonical arrays too
    assert w.n_episodes == 1 and open_store(short)["data/canonical_rgb"].shape[0] == w.n_frames
    a = zarr.open_group(str(short), mode="r+")["data/canonical_depth"]
    a.resize((a.shape[0] + 2, *a.shape[1:]))  # rows past every episode: not a write order we make
    with pytest.raises(StoreError, match="data/canonical_depth has"):
        open_store(short)
    wrong = tmp_path / "wrong.zarr"
    shutil.copytree(canon, wrong)
    root = zarr.open_group(str(wrong), mode="r+")
    del root["data/canonical_rgb"]
    root.create_array("data/canonical_rgb", shape=(root["data/state"].shape[0], SIZE, SIZE), dtype="uint8")
    with pytest.raises(StoreError, match=r"data/canonical_rgb has shape"):
        open_store(wrong)


def test_merge_carries_the_canonical_arrays(stores, tmp_path) -> None:
    from anyview.data.merge import merge

    _, canon = stores
    out = tmp_path / "merged.zarr"
    merge([canon], out, 2, progress=False)
    a, b = open_store(canon), open_store(out)
    for key in [f"data/{k}" for k in CANONICAL_DATA] + [f"meta/{k}" for k in CANONICAL_CAMERA]:
        assert np.array_equal(a[key][...], b[key][...]), key


def test_dataset_returns_canonical_frames(stores) -> None:
    plain, canon = stores
    ds = FreeViewDataset(canon, n_obs=N_OBS, horizon=HORIZON, canonical=True)
    item = ds[5]
    assert item["canonical_rgb"].shape == (N_OBS, 3, SIZE, SIZE) and item["canonical_rgb"].dtype == torch.uint8
    assert item["canonical_depth"].shape == (N_OBS, 1, SIZE, SIZE) and item["canonical_depth"].dtype == torch.float32
    root = open_store(canon)
    assert np.array_equal(item["canonical_rgb"][-1].permute(1, 2, 0).numpy(), root["data/canonical_rgb"][5])
    assert "canonical_rgb" not in FreeViewDataset(canon, n_obs=N_OBS, horizon=HORIZON)[5]
    with pytest.raises(BadConfigError, match="--canonical-view"):
        FreeViewDataset(plain, n_obs=N_OBS, horizon=HORIZON, canonical=True)


def test_generate_help_names_the_flag() -> None:
    from anyview.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command").choices["generate"]
    assert "--canonical-view" in sub.format_help()
    assert sub.parse_args(["--out", "x.zarr", "--canonical-view"]).canonical_view is True
    assert sub.parse_args(["--out", "x.zarr"]).canonical_view is False


# ---------------------------------------------------------------- the policies


@pytest.fixture(scope="module")
def normalizer() -> Normalizer:
    return tiny_normalizer()


def make_batch(seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "rgb": torch.randint(0, 256, (B, N_OBS, 3, SIZE, SIZE), generator=g, dtype=torch.uint8),
        "depth": 0.6 + torch.rand(B, N_OBS, 1, SIZE, SIZE, generator=g) * 0.8,
        "canonical_rgb": torch.randint(0, 256, (B, N_OBS, 3, SIZE, SIZE), generator=g, dtype=torch.uint8),
        "canonical_depth": 0.6 + torch.rand(B, N_OBS, 1, SIZE, SIZE, generator=g) * 0.8,
        "state": torch.rand(B, N_OBS, 9, generator=g) * 2 - 1,
        "action": torch.rand(B, HORIZON, 9, generator=g) * 2 - 1,
        "calib": torch.zeros(B, 7),
        "intrinsics": torch.zeros(B, 4),
    }


def free_view(batch: dict) -> dict:
    return {k: v for k, v in batch.items() if not k.startswith("canonical_")}


def build(normalizer: Normalizer, name: str, seed: int = 0, **overrides):
    torch.manual_seed(seed)
    return make_policy(replace(BASE, policy=name, **overrides), normalizer).eval()


def test_registered() -> None:
    assert set(NAMES) == set(STN_POLICIES) and set(NAMES) <= set(POLICIES)


@pytest.mark.parametrize("name", NAMES)
def test_shapes_and_gradients(normalizer: Normalizer, name: str) -> None:
    policy = build(normalizer, name)
    assert policy.config.policy == name
    a = predict(policy, free_view(make_batch()))  # at test the free view alone
    assert a.shape == (B, HORIZON, 9) and torch.isfinite(a).all()
    policy.train()
    loss = policy.compute_loss(make_batch(1))
    assert loss.ndim == 0 and torch.isfinite(loss) and policy.last_losses["align"] > 0
    loss.backward()
    assert all(p.grad is not None for p in policy.parameters()), [
        n for n, p in policy.named_parameters() if p.grad is None
    ]
    # The transform learns from the start (its zero-initialised output layer gets gradient).
    stn = [m for m in policy.modules() if isinstance(m, SpatialTransformer)]
    assert len(stn) == 1 and stn[0].to_theta.weight.grad.abs().sum() > 0


def test_identity_at_init() -> None:
    torch.manual_seed(0)
    stn = SpatialTransformer(16, 8)
    fmap = torch.randn(3, 16, 5, 7)
    assert torch.allclose(stn(fmap), fmap, atol=1e-5)
    assert torch.equal(stn.theta(fmap), torch.tensor([[1.0, 0, 0], [0, 1.0, 0]]).expand(3, 2, 3))
    inner = small_cnn(4, 16)
    wrapped = STNBackbone(inner, 8)
    x = torch.randn(2, 4, SIZE, SIZE)
    assert torch.allclose(wrapped(x), inner(x), atol=1e-5)
    assert wrapped.feature_map(x).shape == (2, 64, 4, 4)


def test_stn_dp_one_batch_overfits(normalizer: Normalizer) -> None:
    policy = build(normalizer, "stn_dp")
    batch = make_batch()
    losses = fit_one_batch(policy, batch, 120, 2e-3, stop_below=0.1)
    assert losses[-1] < losses[0] / 10, (losses[0], losses[-1])


def test_stn_bct_one_batch_overfits(normalizer: Normalizer) -> None:
    # BC-T's NLL goes negative as the mixture sharpens: measured as in test_baselines, by a fall
    # of the total loss of 3 nats per dimension and the alignment term falling too.
    policy = build(normalizer, "stn_bct")
    batch = make_batch()
    policy.train()
    policy.compute_loss(batch)
    align0 = policy.last_losses["align"]
    losses = fit_one_batch(policy, batch, 120, 2e-3)
    policy.train()
    policy.compute_loss(batch)
    assert losses[-1] < losses[0] - 3.0, (losses[0], losses[-1])
    assert policy.last_losses["align"] < align0 / 2, (align0, policy.last_losses["align"])


@pytest.mark.parametrize("name", NAMES)
def test_state_dict_round_trip(normalizer: Normalizer, name: str) -> None:
    trained = build(normalizer, name)
    fit_one_batch(trained, make_batch(), 3, 1e-2)
    fresh = build(normalizer, name, seed=5)
    obs = free_view(make_batch(2))
    assert not torch.equal(predict(fresh, obs), predict(trained, obs))
    fresh.load_state_dict(trained.state_dict())
    assert torch.equal(predict(fresh, obs), predict(trained, obs))


def test_bad_inputs(normalizer: Normalizer) -> None:
    policy = build(normalizer, "stn_dp").train()
    with pytest.raises(BadConfigError, match="--canonical-view"):
        policy.compute_loss(free_view(make_batch()))
    with pytest.raises(BadConfigError, match="stn_hiden"):
        build(normalizer, "stn_bct", extra={"stn_hiden": 4})
    with pytest.raises(BadConfigError, match="stn_align_weight"):
        build(normalizer, "stn_dp", extra={"stn_align_weight": -1})


# ---------------------------------------------------------------- training


def _cfg():
    from anyview.train import TrainConfig

    pol = {k: v for k, v in BASE.to_dict().items() if k != "policy"}
    return TrainConfig.from_dict({
        "batch_size": 4, "lr": 1e-3, "epochs": 1, "warmup_steps": 1, "log_every": 1, "checkpoint_every": 1000,
        "val_fraction": 0.0, "max_steps": 2, "policy": pol,
    })  # fmt: skip


def test_train_two_steps(stores, tmp_path) -> None:
    from anyview.train import load_checkpoint, load_policy, train

    _, canon = stores
    r = train("stn_dp", canon, tmp_path / "run", _cfg(), progress=False)
    assert r["steps"] == 2 and load_checkpoint(r["checkpoint"])["policy_config"]["policy"] == "stn_dp"
    policy = load_policy(r["checkpoint"])
    item = FreeViewDataset(canon, n_obs=N_OBS, horizon=HORIZON)[3]
    obs = {k: v[None] for k, v in item.items()}
    obs["state"] = policy.normalizer.unnormalize("state", obs["state"])
    a = predict(policy, obs)
    assert a.shape == (1, HORIZON, 9) and torch.isfinite(a).all()


def test_train_on_a_store_without_canonical_frames_fails_clearly(stores, tmp_path) -> None:
    from anyview.train import train

    plain, _ = stores
    with pytest.raises(BadConfigError, match="no canonical-view frames") as e:
        train("stn_bct", plain, tmp_path / "run", _cfg(), progress=False)
    assert "\n" not in str(e.value)
    assert not (tmp_path / "run").exists()  # refused before the run folder was touched
