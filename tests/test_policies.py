"""DP / Cal. DP / FP / Cal. FP: shapes, determinism, overfitting, and the stage-2 guarantees."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch
from policy_helpers import TINY_DIFFUSION, TINY_HORIZON, TINY_N_OBS, TINY_SIZE, predict, tiny_normalizer, train_steps

from anyview.data.dataset import Normalizer
from anyview.errors import BadConfigError, UnknownNameError
from anyview.nn.unet1d import Batch1Matmul
from anyview.policies import DIFFUSION_POLICIES, PolicyConfig, make_policy
from anyview.policies.cal_dp.modeling import CalibrationDiffusionPolicy
from anyview.policies.dp.modeling import DiffusionPolicy

B, N_OBS, HORIZON, SIZE = 4, TINY_N_OBS, TINY_HORIZON, TINY_SIZE
BASE = TINY_DIFFUSION


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def normalizer() -> Normalizer:
    return tiny_normalizer()


def make_batch(seed: int = 0) -> dict[str, torch.Tensor]:
    """A training batch (state and action normalised); as an observation its state is raw."""
    g = torch.Generator().manual_seed(seed)
    return {
        "rgb": torch.randint(0, 256, (B, N_OBS, 3, SIZE, SIZE), generator=g, dtype=torch.uint8),
        "depth": torch.rand(B, N_OBS, 1, SIZE, SIZE, generator=g) * 2.0,
        "state": torch.rand(B, N_OBS, 9, generator=g) * 2 - 1,
        "action": torch.rand(B, HORIZON, 9, generator=g) * 2 - 1,
        "calib": torch.randn(B, 7, generator=g),
        "intrinsics": torch.rand(B, 4, generator=g) * 100,
    }


def build(normalizer: Normalizer, seed: int = 0, **overrides) -> DiffusionPolicy:
    torch.manual_seed(seed)
    return make_policy(replace(BASE, **overrides), normalizer).eval()


def stage2(normalizer: Normalizer, dp: DiffusionPolicy, **overrides) -> CalibrationDiffusionPolicy:
    cal = build(normalizer, seed=1, policy="cal_dp", **overrides)
    cal.load_stage1(dp.state_dict())
    cal.start_stage2()
    return cal


@pytest.mark.parametrize("name", (*DIFFUSION_POLICIES, "dp3"))  # bct, act: deterministic at test time
@pytest.mark.parametrize("sampler", ["ddim", "ddpm"])
def test_predict_shape_and_determinism(normalizer: Normalizer, name: str, sampler: str) -> None:
    policy = build(normalizer, policy=name, sampler=sampler, num_train_timesteps=10)
    obs = make_batch()
    a = predict(policy, obs)
    assert a.shape == (B, HORIZON, 9) and torch.isfinite(a).all()
    assert torch.equal(a, predict(policy, obs))
    assert not torch.equal(a, predict(policy, obs, seed=124))
    loss = policy.compute_loss(make_batch())
    assert loss.ndim == 0 and torch.isfinite(loss)


@pytest.mark.parametrize("name", (*DIFFUSION_POLICIES, "dp3"))
def test_batch1_prediction_equals_the_native_conv_path(normalizer: Normalizer, name: str) -> None:
    """At batch 1 (the evaluator's case) the UNet's convs run as matmuls: the same actions."""
    policy = build(normalizer, policy=name)
    if name.startswith("cal_"):
        policy.start_stage2()
    obs = {k: v[:1] for k, v in make_batch().items()}
    fast = predict(policy, obs)
    try:
        Batch1Matmul.enabled = False
        native = predict(policy, obs)
    finally:
        Batch1Matmul.enabled = True
    assert torch.allclose(fast, native, atol=1e-5), (fast - native).abs().max()


def test_zero_gate_stage2_starts_as_the_dp_at_batch1(normalizer: Normalizer) -> None:
    dp = build(normalizer)
    cal = stage2(normalizer, dp, cal_fusion="zero_gate")
    obs = {k: v[:1] for k, v in make_batch().items()}
    assert torch.equal(predict(cal, obs), predict(dp, obs))


@pytest.mark.parametrize("name", ["dp", "fp"])
def test_one_batch_overfits(normalizer: Normalizer, name: str) -> None:
    # Fixed noise and timesteps make this plain regression: the gradient path must drive it down.
    policy = build(normalizer, policy=name)
    losses = train_steps(policy, make_batch(), 150, stop_below=0.1)
    assert losses[-1] < losses[0] / 10, (losses[0], losses[-1])


def test_zero_gate_stage2_starts_as_the_dp(normalizer: Normalizer) -> None:
    dp = build(normalizer)
    cal = stage2(normalizer, dp, cal_fusion="zero_gate")
    obs = make_batch()
    # Exact, not just close: a zero gate adds exact zeros to every decoder level.
    assert torch.equal(predict(cal, obs), predict(dp, obs))


def test_add_fusion_stage2_does_not_start_as_the_dp(normalizer: Normalizer) -> None:
    # Why zero_gate exists: plain addition perturbs the trained DP before stage 2 has taught anything.
    dp = build(normalizer)
    cal = stage2(normalizer, dp, cal_fusion="add")
    obs = make_batch()
    assert (predict(cal, obs) - predict(dp, obs)).abs().max() > 1e-3


@pytest.mark.parametrize("fusion", ["zero_gate", "add"])
def test_standard_stage2_trains_only_twin_and_final(normalizer: Normalizer, fusion: str) -> None:
    cal = stage2(normalizer, build(normalizer), cal_fusion=fusion)
    trainable = {id(p) for p in cal.trainable_parameters()}
    twin = [*cal.cal_decoder.parameters(), *cal.unet.final_modules.parameters()]
    if cal.cal_gates is not None:
        twin += list(cal.cal_gates.parameters())
    assert trainable == {id(p) for p in twin}
    before = {k: v.clone() for k, v in cal.named_parameters()}
    train_steps(cal, make_batch(), 3)
    for name, p in cal.named_parameters():
        changed = not torch.equal(p, before[name])
        if id(p) in trainable:
            # Behind closed zero gates the twin gets no gradient on step 1, so a few of its
            # parameters may still sit at their copied values; the last assert covers the twin.
            assert changed or (name.startswith("cal_decoder.") and fusion == "zero_gate"), name
        else:
            assert not changed, name
    # The gates open (and through them the twin gets gradients) from the first step on.
    assert any(not torch.equal(p, before[n]) for n, p in cal.named_parameters() if n.startswith("cal_decoder."))


def test_no_freeze_trains_everything(normalizer: Normalizer) -> None:
    cal = stage2(normalizer, build(normalizer), cal_mode="no_freeze")
    assert len(cal.trainable_parameters()) == len(list(cal.parameters()))
    before = {k: v.clone() for k, v in cal.named_parameters()}
    train_steps(cal, make_batch(), 2)
    for name in ("obs_encoder.state_mlp.net.0.weight", "unet.encoder_modules.down.0.res1.block1.0.weight"):
        assert not torch.equal(dict(cal.named_parameters())[name], before[name]), name


def test_from_scratch_works_without_stage1(normalizer: Normalizer) -> None:
    cal = build(normalizer, policy="cal_fp", cal_mode="from_scratch", cal_fusion="add")
    cal.start_stage2()
    assert len(cal.trainable_parameters()) == len(list(cal.parameters()))
    assert predict(cal, make_batch()).shape == (B, HORIZON, 9)


def test_random_input_ignores_the_calibration(normalizer: Normalizer) -> None:
    cal = stage2(normalizer, build(normalizer), cal_mode="random_input", cal_fusion="add")
    obs = make_batch()
    other = dict(obs, calib=obs["calib"] + 5.0)
    assert torch.equal(predict(cal, obs), predict(cal, other))
    # The real-calibration model, by contrast, does read it.
    real = stage2(normalizer, build(normalizer), cal_fusion="add")
    assert not torch.equal(predict(real, obs), predict(real, other))


def test_calib_noise_changes_the_loss_not_the_prediction(normalizer: Normalizer) -> None:
    dp = build(normalizer)
    clean = stage2(normalizer, dp, cal_fusion="add")
    noisy = stage2(normalizer, dp, cal_fusion="add", calib_noise=0.5)
    batch = make_batch()
    losses = [p.compute_loss(batch, generator=torch.Generator().manual_seed(3)).item() for p in (clean, noisy)]
    assert losses[0] != losses[1]
    assert torch.equal(predict(clean, batch), predict(noisy, batch))


def test_rot6d_input_is_the_same_for_q_and_minus_q(normalizer: Normalizer) -> None:
    # q and -q are one camera: the quaternion twin reads them as two, the rot6d twin as one.
    batch = make_batch()
    flipped = dict(batch, calib=torch.cat([batch["calib"][:, :3], -batch["calib"][:, 3:]], dim=-1))
    dp = build(normalizer)
    six = stage2(normalizer, dp, cal_fusion="add", cal_input="rot6d")
    assert torch.allclose(predict(six, batch), predict(six, flipped), atol=1e-5)
    quat = stage2(normalizer, dp, cal_fusion="add")
    assert not torch.allclose(predict(quat, batch), predict(quat, flipped), atol=1e-3)
    # ... and it still reads the calibration: another camera position changes the prediction.
    moved = dict(batch, calib=batch["calib"] + torch.tensor([0.5, 0, 0, 0, 0, 0, 0]))
    assert not torch.allclose(predict(six, batch), predict(six, moved), atol=1e-3)


def test_cal_aux_head_trains_the_twin_towards_base_frame_objects(normalizer: Normalizer) -> None:
    dp = build(normalizer)
    cal = stage2(normalizer, dp, cal_aux_weight=1.0, aux_object_dim=3)
    assert cal.cal_aux_head is not None and cal.cal_aux_head.weight.requires_grad
    batch = dict(make_batch(), object_base=torch.randn(B, 3, generator=torch.Generator().manual_seed(5)))
    plain = stage2(normalizer, dp)
    g = torch.Generator().manual_seed(3)
    extra = cal.train().compute_loss(batch, generator=g).item() - plain.train().compute_loss(batch, generator=torch.Generator().manual_seed(3)).item()  # fmt: skip
    assert extra > 0  # the head's MSE on top of the same diffusion loss
    # One step: behind closed zero gates only the head's gradient can reach the twin decoder.
    def twin_moved(policy) -> bool:
        train_steps(policy, batch, 1)
        return any(not torch.equal(a, b) for a, b in zip(policy.cal_decoder.parameters(), dp.unet.decoder_modules.parameters()))

    assert twin_moved(cal)
    assert not twin_moved(stage2(normalizer, dp))
    assert cal.eval().twin_objects(batch, t=3).shape == (B, 3)
    with pytest.raises(BadConfigError, match="no twin object head"):
        stage2(normalizer, dp).twin_objects(batch)
    # At inference it adds nothing: the zero-gated policy still starts as the DP.
    fresh = stage2(normalizer, dp, cal_aux_weight=1.0, aux_object_dim=3)
    assert torch.equal(predict(fresh, make_batch()), predict(dp, make_batch()))


def test_bad_calibration_input_settings_are_refused(normalizer: Normalizer) -> None:
    with pytest.raises(UnknownNameError, match="calibration input"):
        build(normalizer, policy="cal_dp", cal_input="euler")
    with pytest.raises(BadConfigError, match="does not fit"):
        build(normalizer, policy="cal_dp", cal_input="rot6d", action_dim=8)
    with pytest.raises(BadConfigError, match="cal_aux_weight"):
        build(normalizer, policy="cal_dp", cal_aux_weight=-1.0)


def test_make_policy_rejects_unknown_name(normalizer: Normalizer) -> None:
    with pytest.raises(UnknownNameError, match="policy"):
        make_policy(replace(BASE, policy="nope"), normalizer)


def test_resnet_encoder_with_crop(normalizer: Normalizer) -> None:
    policy = build(normalizer, policy="cal_dp", encoder="resnet18_gn", crop=28)
    assert predict(policy, make_batch()).shape == (B, HORIZON, 9)
    assert torch.isfinite(policy.train().compute_loss(make_batch()))


def test_config_round_trip_rebuilds_the_policy(normalizer: Normalizer) -> None:
    # A checkpoint is config dict + normaliser + weights: that must be enough to rebuild.
    cfg = replace(BASE, policy="cal_fp", crop=28, cal_mode="no_freeze", extra={"note": 1})
    assert PolicyConfig.from_dict(cfg.to_dict()) == cfg
    torch.manual_seed(0)
    policy = make_policy(cfg, normalizer).eval()
    rebuilt = make_policy(PolicyConfig.from_dict(cfg.to_dict()), Normalizer.from_json(normalizer.to_json())).eval()
    rebuilt.load_state_dict(policy.state_dict())
    obs = make_batch()
    assert torch.equal(predict(policy, obs), predict(rebuilt, obs))


def test_n_obs_images(normalizer: Normalizer) -> None:
    policy = build(normalizer, policy="cal_dp", n_obs_images=1)
    assert policy.obs_encoder.out_dim == 32 + N_OBS * 16
    assert predict(policy, make_batch()).shape == (B, HORIZON, 9)
    with pytest.raises(BadConfigError, match="n_obs_images"):
        build(normalizer, n_obs_images=N_OBS + 1)
