"""The SPEC §7 baselines BC-T, ACT and DP3: shapes, overfitting one batch, weights that rebuild the
same policy, DP3's point cloud landing on the cube in the base frame, and 2-step training runs
whose checkpoints the evaluator's agent can drive."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from policy_helpers import fit_one_batch, predict, tiny_normalizer
from store_cache import generate as cached_generate

from anyview import geometry as geo
from anyview.data.dataset import Normalizer
from anyview.errors import BadConfigError
from anyview.policies import BASELINES, POLICIES, PolicyConfig, make_policy
from anyview.policies.dp3.modeling import depth_to_base_points, farthest_point_sample, in_box, sample_cloud

NAMES = ("bct", "act", "dp3")
B, N_OBS, HORIZON, SIZE = 4, 2, 8, 32
BASE = PolicyConfig(
    n_obs=N_OBS, horizon=HORIZON, image_size=SIZE, encoder_dim=16, state_embed_dim=16,
    down_dims=(16, 32, 64), diffusion_step_embed_dim=16, n_groups=4, num_inference_steps=4,
    bct_width=32, bct_layers=1, bct_heads=2, bct_dropout=0.0,
    act_width=32, act_heads=2, act_enc_layers=1, act_dec_layers=1, act_cvae_layers=1, act_ff_dim=64,
    act_dropout=0.0, dp3_n_points=64, dp3_point_dim=16,
)  # fmt: skip


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def normalizer() -> Normalizer:
    return tiny_normalizer()


def camera() -> tuple[np.ndarray, np.ndarray]:
    """intrinsics and calib of a camera in front of the table looking at its centre."""
    base_from_cam = geo.look_at((1.3, 0.2, 0.5), (0.55, 0.0, -0.1))
    intr = geo.intrinsics_from_fovy(60.0, SIZE, SIZE)
    return intr, geo.pose_to_calib(geo.pose_inv(base_from_cam))


def make_batch(seed: int = 0) -> dict[str, torch.Tensor]:
    """A training batch (state, action normalised); depths of 0.6-1.4 m so that DP3's crop keeps
    points; as an observation its state counts as raw."""
    g = torch.Generator().manual_seed(seed)
    intr, calib = camera()
    return {
        "rgb": torch.randint(0, 256, (B, N_OBS, 3, SIZE, SIZE), generator=g, dtype=torch.uint8),
        "depth": 0.6 + torch.rand(B, N_OBS, 1, SIZE, SIZE, generator=g) * 0.8,
        "state": torch.rand(B, N_OBS, 9, generator=g) * 2 - 1,
        "action": torch.rand(B, HORIZON, 9, generator=g) * 2 - 1,
        "calib": torch.tensor(calib, dtype=torch.float32).expand(B, 7).clone(),
        "intrinsics": torch.tensor(intr, dtype=torch.float32).expand(B, 4).clone(),
    }


def build(normalizer: Normalizer, name: str, seed: int = 0, **overrides):
    torch.manual_seed(seed)
    return make_policy(replace(BASE, policy=name, **overrides), normalizer).eval()


def test_registered() -> None:
    assert set(NAMES) <= set(POLICIES) and set(BASELINES) == set(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_shapes_and_determinism(normalizer: Normalizer, name: str) -> None:
    policy = build(normalizer, name)
    obs = make_batch()
    a = predict(policy, obs)
    assert a.shape == (B, HORIZON, 9) and torch.isfinite(a).all()
    assert torch.equal(a, predict(policy, obs))
    # BC-T (best mode's mean) and ACT (z = 0) are deterministic; DP3 samples.
    assert torch.equal(a, predict(policy, obs, seed=124)) == (name != "dp3")
    policy.train()
    loss = policy.compute_loss(make_batch(1))
    assert loss.ndim == 0 and torch.isfinite(loss)
    loss.backward()
    # Every parameter reaches the loss: DDP runs without find_unused_parameters.
    assert all(p.grad is not None for p in policy.parameters()), [
        n for n, p in policy.named_parameters() if p.grad is None
    ]


@pytest.mark.parametrize("name", ["act", "dp3"])
def test_one_batch_overfits(normalizer: Normalizer, name: str) -> None:
    policy = build(normalizer, name)
    losses = fit_one_batch(policy, make_batch(), 150, 2e-3, stop_below=0.1)
    assert losses[-1] < losses[0] / 10, (losses[0], losses[-1])


def test_bct_one_batch_overfits(normalizer: Normalizer) -> None:
    # The NLL turns negative as the mixture sharpens, so "10x lower" is measured on the error of
    # the predicted chunk (the heaviest mode's mean) instead, and the NLL must fall by 3 nats per
    # dimension (a per-dimension std of ~0.05 around the targets). Some seeds end with a sample
    # whose heaviest mode sits on another sample's action (the mixture swaps modes): the error
    # then falls ~4x only, while the NLL still does.
    policy = build(normalizer, "bct")
    batch = make_batch()
    obs = dict(batch, state=normalizer.unnormalize("state", batch["state"]))

    def error() -> float:
        return (normalizer.normalize("action", predict(policy, obs)) - batch["action"]).abs().mean().item()

    before = error()
    losses = fit_one_batch(policy, batch, 150, 2e-3)
    assert error() < before / 10, (before, error())
    assert losses[-1] < losses[0] - 3.0, (losses[0], losses[-1])


@pytest.mark.parametrize("name", NAMES)
def test_state_dict_round_trip(normalizer: Normalizer, name: str) -> None:
    trained = build(normalizer, name)
    fit_one_batch(trained, make_batch(), 2, 1e-3)  # weights that differ from any fresh init
    fresh = build(normalizer, name, seed=5)
    obs = make_batch(2)
    assert not torch.equal(predict(fresh, obs), predict(trained, obs))
    fresh.load_state_dict(trained.state_dict())
    assert torch.equal(predict(fresh, obs), predict(trained, obs))


def test_bad_configs(normalizer: Normalizer) -> None:
    with pytest.raises(BadConfigError, match="bct_heads"):
        build(normalizer, "bct", bct_width=30, bct_heads=4)
    with pytest.raises(BadConfigError, match="act_heads"):
        build(normalizer, "act", act_width=36, act_heads=8)
    with pytest.raises(BadConfigError, match="multiple of 4"):
        build(normalizer, "act", act_width=30, act_heads=2)
    with pytest.raises(BadConfigError, match="dp3_crop"):
        build(normalizer, "dp3", dp3_crop_lo=[0.9, 0.0, 0.0], dp3_crop_hi=[0.2, 1.0, 1.0])


# ---------------------------------------------------------------- DP3's point cloud


def test_farthest_point_sampling() -> None:
    pts = torch.tensor([[[0.0, 0, 0], [9.0, 9, 9], [1.0, 0, 0], [0.1, 0, 0], [0.0, 1, 0]]])
    valid = torch.tensor([[True, False, True, True, True]])
    # Starts at the first valid point, then the farthest valid one each time; the invalid
    # far point is never picked; with 4 valid points the 5th and 6th repeat earlier picks.
    idx = farthest_point_sample(pts, valid, 6)[0].tolist()
    assert idx[:4] == [0, 2, 4, 3] and set(idx[4:]) <= {0, 2, 3, 4}
    first_valid = farthest_point_sample(pts, torch.tensor([[False, False, True, True, True]]), 1)
    assert first_valid.item() == 2


def test_cloud_crop_and_empty_cloud() -> None:
    intr, calib = camera()
    lo, hi = torch.tensor([0.2, -0.4, -0.12]), torch.tensor([0.9, 0.4, 0.5])
    depth = torch.stack([torch.full((SIZE, SIZE), 1.0), torch.zeros(SIZE, SIZE)])
    intr_t = torch.tensor(intr, dtype=torch.float32).expand(2, 4)
    calib_t = torch.tensor(calib, dtype=torch.float32).expand(2, 7)
    cloud, nonempty = sample_cloud(depth, intr_t, calib_t, lo, hi, 32)
    assert nonempty.tolist() == [True, False]
    assert in_box(cloud[0], lo, hi).all() and cloud[0].unique(dim=0).shape[0] == 32
    assert torch.equal(cloud[1], torch.zeros(32, 3))


def test_dp3_cloud_cache_changes_nothing(normalizer: Normalizer, monkeypatch) -> None:
    """The memoised clouds equal freshly sampled ones, and a frame seen before is not sampled again."""
    from anyview.policies.dp3 import modeling

    policy = make_policy(replace(BASE, policy="dp3"), normalizer)
    batch = make_batch(3)
    first = policy.point_clouds(batch)
    assert len(policy._cloud_cache) == B * N_OBS
    calls: list[int] = []
    real = modeling.sample_cloud
    monkeypatch.setattr(modeling, "sample_cloud", lambda d, *a: calls.append(d.shape[0]) or real(d, *a))
    mixed = {k: torch.cat([v[:2], make_batch(4)[k][:2]]) for k, v in batch.items()}
    again = policy.point_clouds(mixed)
    assert calls == [2 * N_OBS]  # only the two new samples' frames
    assert torch.equal(again[:2], first[:2])
    fresh = make_policy(replace(BASE, policy="dp3"), normalizer)
    assert torch.equal(fresh.point_clouds(mixed), again)


def test_point_cloud_lands_on_the_cube() -> None:
    """Depth back-projected with the recorded intrinsics and calibration puts the cube's pixels
    on the cube in the base frame (against the simulator's own cube pose)."""
    from anyview.sim.env import FreeViewEnv

    env = FreeViewEnv("lift_cube", image_size=64)
    try:
        checked = 0
        for seed in (3, 4):
            obs, _ = env.reset(seed=seed)
            seg = env.segmentation()
            cube = env.task.key_points(env.scene)["cube"]
            rot = env.scene.body_pose(cube.bodies[0])[:3, :3]  # cube frame -> base frame
            mask = np.isin(seg, list(env.scene.geom_ids_of_body(cube.bodies[0]))).reshape(-1)
            if mask.sum() < 5:
                continue
            depth = torch.from_numpy(geo.depth_from_mm(obs["depth"]))[None]
            pts, valid = depth_to_base_points(
                depth, torch.from_numpy(obs["intrinsics"])[None], torch.from_numpy(obs["calib"])[None]
            )
            # The same cloud as anyview.geometry's numpy back-projection through the extrinsics.
            ref, _ = geo.depth_to_points(geo.depth_from_mm(obs["depth"]), obs["intrinsics"], obs["extrinsics"])
            np.testing.assert_allclose(pts[0].numpy(), ref, atol=1e-4)
            p = pts[0][torch.from_numpy(mask) & valid[0]].double().numpy()
            # In the cube's own frame every surface point lies within its half-size (2 cm), up
            # to depth quantisation (1 mm) and the float32 pose: measured within 0.3 mm.
            local = (p - cube.position) @ rot
            assert np.abs(local).max() < 0.02 + 0.004, np.abs(local).max(0)
            # And some of them on the top face: the top is in view of every default camera.
            top = local[:, 2] > 0.015
            assert top.sum() >= 3
            np.testing.assert_allclose(p[top].mean(0)[:2], cube.position[:2], atol=0.01)
            checked += 1
        assert checked >= 1
    finally:
        env.close()


# ---------------------------------------------------------------- training and evaluation


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("baselines") / "t.zarr"
    cached_generate("lift_cube", 3, path, image_size=32, workers=1, progress=False)
    return path


@pytest.mark.parametrize("name", NAMES)
def test_train_two_steps_and_act_in_the_evaluator(store, tmp_path, name: str) -> None:
    from anyview.data.store import open_store
    from anyview.evaluation.agents import ChunkAgent
    from anyview.train import TrainConfig, load_checkpoint, load_policy, train

    pol = {k: v for k, v in BASE.to_dict().items() if k not in ("policy", "extra")}
    cfg = TrainConfig.from_dict({
        "batch_size": 4, "lr": 1e-3, "epochs": 1, "warmup_steps": 1, "log_every": 1, "checkpoint_every": 1000,
        "val_fraction": 0.0, "max_steps": 2, "policy": pol,
    })  # fmt: skip
    r = train(name, store, tmp_path / name, cfg, progress=False)
    assert r["steps"] == 2 and load_checkpoint(r["checkpoint"])["policy_config"]["policy"] == name
    policy = load_policy(r["checkpoint"])
    root = open_store(store)
    ep = 0
    frame = {
        "state": root["data/state"][0], "rgb": root["data/rgb"][0], "depth": root["data/depth"][0],
        "intrinsics": root["meta/intrinsics"][ep], "extrinsics": root["meta/extrinsics"][ep],
        "calib": root["meta/calib"][ep],
    }  # fmt: skip
    agent = ChunkAgent(policy, BASE.n_obs, n_action_steps=4)
    agent.reset(seed=0)
    action = agent.act(frame)
    assert action.shape == (9,) and np.all(np.isfinite(action)) and agent.plan.shape == (HORIZON, 9)
