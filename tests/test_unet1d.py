"""ConditionalUnet1D: shapes, the encode/decode/final split and the twin-decoder hooks.

Measured parameter counts of the default config (step embed 128, down_dims (256, 512, 1024),
kernel 5, 8 groups) with input_dim=10 — encoder / decoder / final in brackets:
- global_cond_dim=0:    64,900,234  (48,167,040 / 16,402,176 / 331,018)
- global_cond_dim=256:  68,832,394  (51,050,624 / 17,450,752 / 331,018)
- global_cond_dim=1152: 82,594,954  (61,143,168 / 21,120,768 / 331,018)
Each FiLM layer is Linear(128 + global_cond_dim, 2 * channels), so the count grows with the
condition width; input_dim only touches the first and last convs.
"""

from __future__ import annotations

import copy

import pytest
import torch

from anyview.nn.unet1d import Batch1Matmul, ConditionalUnet1D, Conv1d, ConvTranspose1d, Encoded, ShortConv1d

INPUT_DIM, COND_DIM, DOWN = 7, 12, (32, 64, 128)


def small_net(seed: int = 0) -> ConditionalUnet1D:
    torch.manual_seed(seed)
    return ConditionalUnet1D(INPUT_DIM, COND_DIM, diffusion_step_embed_dim=16, down_dims=DOWN)


def inputs(batch: int, horizon: int, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    sample = torch.randn(batch, horizon, INPUT_DIM, generator=g)
    timestep = torch.randint(0, 100, (batch,), generator=g)
    cond = torch.randn(batch, COND_DIM, generator=g)
    return sample, timestep, cond


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def net() -> ConditionalUnet1D:
    return small_net().eval()


@pytest.mark.parametrize("horizon", [8, 16, 5])
@pytest.mark.parametrize("batch", [1, 3])
def test_output_shape(net: ConditionalUnet1D, batch: int, horizon: int) -> None:
    with torch.no_grad():
        out = net(*inputs(batch, horizon))
    assert out.shape == (batch, horizon, INPUT_DIM)


def test_scalar_timestep_broadcasts(net: ConditionalUnet1D) -> None:
    sample, _, cond = inputs(3, 8)
    with torch.no_grad():
        a = net(sample, 42, cond)
        b = net(sample, torch.full((3,), 42), cond)
    assert torch.equal(a, b)


def test_forward_is_final_decode_encode(net: ConditionalUnet1D) -> None:
    args = inputs(3, 8)
    with torch.no_grad():
        enc = net.encode(*args)
        assert isinstance(enc, Encoded) and len(enc.skips) == len(DOWN)
        assert torch.equal(net(*args), net.final(net.decode(enc)))


def test_levels_match_residual_slots_and_zero_residuals_are_neutral(net: ConditionalUnet1D) -> None:
    with torch.no_grad():
        enc = net.encode(*inputs(3, 8))
        h, levels = net.decode(enc, return_levels=True)
        assert len(levels) == 3 and levels[-1] is h
        # T=8: two downsamples give 2, the up path returns 4, 8, 8.
        assert [tuple(x.shape) for x in levels] == [(3, 64, 4), (3, 32, 8), (3, 32, 8)]
        zeros = [torch.zeros_like(x) for x in levels]
        assert torch.equal(net.final(net.decode(enc, residuals=zeros)), net.final(h))
        bumped = [torch.zeros_like(x) for x in levels]
        bumped[0] += 0.5  # only the deepest level, so the change must travel through the rest
        assert not torch.allclose(net.final(net.decode(enc, residuals=bumped)), net.final(h))


def test_wrong_residual_count_raises(net: ConditionalUnet1D) -> None:
    enc = net.encode(*inputs(1, 8))
    with pytest.raises(ValueError):
        net.decode(enc, residuals=[torch.zeros(1, 64, 4)])


def test_output_depends_on_timestep_and_condition(net: ConditionalUnet1D) -> None:
    sample, timestep, cond = inputs(3, 8)
    with torch.no_grad():
        base = net(sample, timestep, cond)
        assert not torch.allclose(base, net(sample, timestep + 17, cond))
        assert not torch.allclose(base, net(sample, timestep, cond + 1.0))


def test_gradients_reach_every_parameter() -> None:
    model = small_net()
    model(*inputs(2, 8)).square().mean().backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not missing


def test_deepcopied_decoder_is_a_faithful_twin(net: ConditionalUnet1D) -> None:
    twin = copy.deepcopy(net.decoder_modules)
    assert all(a is not b for a, b in zip(twin.parameters(), net.decoder_modules.parameters()))
    with torch.no_grad():
        enc = net.encode(*inputs(3, 16))
        _, ours = net.decode(enc, return_levels=True)
        _, theirs = twin(enc, return_levels=True)
    assert all(torch.equal(a, b) for a, b in zip(ours, theirs))


def test_parameter_groups_partition_the_model(net: ConditionalUnet1D) -> None:
    groups = [net.encoder_modules, net.decoder_modules, net.final_modules]
    ids = [id(p) for g in groups for p in g.parameters()]
    assert len(ids) == len(set(ids)) == len(list(net.parameters()))


def test_calibration_twin_round_trip() -> None:
    """The stage-2 wiring: shared encoder on the calibration sequence, twin levels into U."""
    model = small_net()
    twin = copy.deepcopy(model.decoder_modules)
    model.encoder_modules.requires_grad_(False)
    sample, timestep, cond = inputs(2, 8)
    calib = torch.randn_like(sample)
    _, twin_levels = twin(model.encode(calib, timestep, cond), return_levels=True)
    out = model.final(model.decode(model.encode(sample, timestep, cond), residuals=twin_levels))
    out.square().mean().backward()
    assert all(p.grad is None for p in model.encoder_modules.parameters())
    assert all(p.grad is not None for p in twin.parameters())
    assert all(p.grad is not None for p in model.final_modules.parameters())


@pytest.mark.parametrize("horizon", [8, 5])
def test_film_cache_equals_the_plain_path(net: ConditionalUnet1D, horizon: int) -> None:
    sample, timestep, cond = inputs(3, horizon)
    with torch.no_grad():
        cache = net.precompute_cond(cond)
        for t in (timestep, 7):  # one cache serves every denoising step
            assert torch.allclose(net(sample, t, cond, cache), net(sample, t, cond), atol=1e-5)
        # A twin decoder's own cache over U's cached encoding.
        twin = copy.deepcopy(net.decoder_modules)
        enc = net.encode(sample, timestep, cond, cache)
        _, cached = twin(enc, return_levels=True, cache=twin.precompute(cond))
        _, plain = twin(net.encode(sample, timestep, cond), return_levels=True)
        assert all(torch.allclose(a, b, atol=1e-5) for a, b in zip(cached, plain))
        # A cache is tied to its condition: another one gives another output.
        assert not torch.allclose(
            net(sample, timestep, cond, net.precompute_cond(cond + 1.0)), net(sample, timestep, cond)
        )
        with pytest.raises(ValueError, match="batch"):
            net(sample[:1], timestep[:1], cond[:1], cache)


def test_film_cache_passes_gradients() -> None:
    model = small_net()
    sample, timestep, cond = inputs(2, 8)
    cond.requires_grad_(True)
    model(sample, timestep, cond, model.precompute_cond(cond)).square().mean().backward()
    assert cond.grad is not None and cond.grad.abs().sum() > 0
    assert all(p.grad is not None for p in model.parameters())


@pytest.mark.parametrize("length", [1, 2, 3, 4, 5, 9])
def test_short_conv_equals_conv1d(length: int) -> None:
    torch.manual_seed(0)
    ref = torch.nn.Conv1d(6, 10, 5, padding=2)
    short = ShortConv1d(6, 10, 5, padding=2)
    short.load_state_dict(ref.state_dict())
    x = torch.randn(3, 6, length)
    with torch.no_grad():
        assert torch.allclose(short(x), ref(x), atol=1e-5)
    x.requires_grad_(True)
    short(x).sum().backward()
    assert x.grad is not None and short.weight.grad is not None


# (in, out, kernel, stride, padding): the UNet's same-padded, 1x1, stride-2 and transposed
# convs, and others that the matmul path must get right as well.
CONVS = [(6, 10, 5, 1, 2), (6, 10, 3, 1, 1), (6, 10, 1, 1, 0), (6, 10, 3, 2, 1), (4, 5, 4, 2, 0), (4, 5, 3, 3, 2)]
CONV_TRANSPOSES = [(6, 10, 4, 2, 1), (6, 10, 3, 2, 1), (4, 5, 3, 1, 1), (4, 5, 5, 3, 0)]
CASES = [(Conv1d, torch.nn.Conv1d, spec) for spec in CONVS] + [
    (ConvTranspose1d, torch.nn.ConvTranspose1d, spec) for spec in CONV_TRANSPOSES
]


@pytest.mark.parametrize(("ours_cls", "ref_cls", "spec"), CASES)
@pytest.mark.parametrize("length", [1, 2, 3, 4, 7, 8, 9])
def test_batch1_matmul_conv_equals_native(ours_cls: type, ref_cls: type, spec: tuple[int, ...], length: int) -> None:
    cin, cout, k, stride, pad = spec
    if ref_cls is torch.nn.Conv1d and length + 2 * pad < k:
        pytest.skip("no output")
    torch.manual_seed(0)
    ref = ref_cls(cin, cout, k, stride, pad)
    ours = ours_cls(cin, cout, k, stride, pad)
    ours.load_state_dict(ref.state_dict())
    x = torch.randn(1, cin, length)
    with torch.no_grad():
        got = ours(x)
        assert ours._plan is not None, "batch 1 without autograd must take the matmul path"
        assert got.shape == ref(x).shape and torch.allclose(got, ref(x), atol=1e-5)


def test_batch1_plan_follows_weight_updates() -> None:
    """The prepared weights are cached; in-place updates (optimiser, EMA, load_state_dict) and a
    bias-only change must each invalidate them."""
    torch.manual_seed(0)
    ref = torch.nn.Conv1d(6, 10, 5, padding=2)
    ours = ShortConv1d(6, 10, 5, padding=2)
    ours.load_state_dict(ref.state_dict())
    x = torch.randn(1, 6, 4)
    with torch.no_grad():
        ours(x)
        for change in (lambda m: m.weight.mul_(2.0), lambda m: m.bias.add_(1.0)):
            change(ref), change(ours)
            assert torch.allclose(ours(x), ref(x), atol=1e-5)
        other = torch.nn.Conv1d(6, 10, 5, padding=2)
        ref.load_state_dict(other.state_dict()), ours.load_state_dict(other.state_dict())
        assert torch.allclose(ours(x), ref(x), atol=1e-5)


def test_batch1_under_inference_mode() -> None:
    """Weights made under inference_mode have no version counter; the path must still be right."""
    torch.manual_seed(0)
    with torch.inference_mode():
        conv = Conv1d(6, 10, 3, padding=1)
        x = torch.randn(1, 6, 4)
        first = conv(x)
        conv.weight.mul_(2.0)
        assert torch.allclose(conv(x), torch.nn.functional.conv1d(x, conv.weight, conv.bias, padding=1), atol=1e-5)
        assert not torch.allclose(first, conv(x))


def test_batch1_with_autograd_keeps_the_native_path() -> None:
    torch.manual_seed(0)
    conv = Conv1d(6, 10, 3, padding=1)
    x = torch.randn(1, 6, 4, requires_grad=True)
    conv(x).square().sum().backward()
    assert conv._plan is None and conv.weight.grad is not None and x.grad is not None


@pytest.mark.parametrize("horizon", [8, 5, 16])
def test_unet_batch1_matmul_path_equals_native(net: ConditionalUnet1D, horizon: int) -> None:
    sample, timestep, cond = inputs(1, horizon)
    with torch.no_grad():
        fast = net(sample, timestep, cond, net.precompute_cond(cond))
        try:
            Batch1Matmul.enabled = False
            native = net(sample, timestep, cond, net.precompute_cond(cond))
        finally:
            Batch1Matmul.enabled = True
    assert torch.allclose(fast, native, atol=1e-5), (fast - native).abs().max()
