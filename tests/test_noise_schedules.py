"""anyview.nn.noise_schedules against diffusers' own DDPM and DDIM schedulers (a dev
dependency, imported here only): the same configuration gives the same bits, noising and
sampling, for both prediction types."""

import pytest
import torch

from anyview.nn.noise_schedules import DDIMSchedule, DDPMSchedule, squaredcos_betas

COMMON = {"beta_schedule": "squaredcos_cap_v2", "clip_sample": True}


def same_bits(a: torch.Tensor, b: torch.Tensor) -> bool:
    # torch.equal counts -0.0 and 0.0 equal; the bit patterns do not.
    return a.dtype == b.dtype and torch.equal(a.contiguous().view(torch.int32), b.contiguous().view(torch.int32))


def theirs(kind: str, n: int, prediction_type: str):
    # Imported here, not at the top: diffusers pulls in torch._dynamo (~6 s), which every xdist
    # worker would otherwise pay while collecting, whether or not it runs these tests.
    diffusers = pytest.importorskip("diffusers")
    if kind == "ddim":
        return diffusers.DDIMScheduler(num_train_timesteps=n, prediction_type=prediction_type, set_alpha_to_one=True,
                                       steps_offset=0, **COMMON)  # fmt: skip
    return diffusers.DDPMScheduler(num_train_timesteps=n, prediction_type=prediction_type, **COMMON)


def test_betas_and_forward_noise_are_diffusers_bits():
    for n in (100, 1000):
        ref = theirs("ddpm", n, "epsilon")
        assert same_bits(squaredcos_betas(n), ref.betas)
        ours = DDPMSchedule(n)
        assert same_bits(ours.alphas_cumprod, ref.alphas_cumprod)
        g = torch.Generator().manual_seed(n)
        x0, noise = torch.rand(64, 16, 9, generator=g) * 2 - 1, torch.randn(64, 16, 9, generator=g)
        t = torch.randint(0, n, (64,), generator=g)
        assert same_bits(ours.add_noise(x0, noise, t), ref.add_noise(x0, noise, t))


@pytest.mark.parametrize("prediction_type", ["epsilon", "sample"])
@pytest.mark.parametrize("kind, n, steps", [("ddim", 100, 10), ("ddim", 100, 16), ("ddpm", 100, 100), ("ddpm", 50, 25)])
def test_sampling_chain_is_diffusers_bits(kind, n, steps, prediction_type):
    """A whole reverse chain with a fake network whose outputs depend on x and t (outputs beyond
    [-1, 1] exercise the clipping), the DDPM noise from the same seeded generator."""
    ref = theirs(kind, n, prediction_type)
    ours = (DDIMSchedule if kind == "ddim" else DDPMSchedule)(n, prediction_type)
    ref.set_timesteps(steps)
    ours.set_timesteps(steps)
    assert torch.equal(ours.timesteps, ref.timesteps)

    def net(x, t):
        return torch.tanh(x * 1.7 + 0.01 * t) * 1.3 + 0.1

    x_ref = x_ours = torch.randn(8, 16, 9, generator=torch.Generator().manual_seed(1))
    g_ref, g_ours = torch.Generator().manual_seed(2), torch.Generator().manual_seed(2)
    for t in ref.timesteps:
        x_ref = ref.step(net(x_ref, t), int(t), x_ref, generator=g_ref).prev_sample
        x_ours = ours.step(net(x_ours, t), int(t), x_ours, generator=g_ours)
        assert same_bits(x_ours, x_ref), int(t)


def test_bad_settings_are_refused():
    with pytest.raises(Exception, match="prediction type"):
        DDPMSchedule(100, "v_prediction")
    with pytest.raises(ValueError, match="1..100"):
        DDIMSchedule(100).set_timesteps(101)
    with pytest.raises(ValueError, match="set_timesteps"):
        DDIMSchedule(100).step(torch.zeros(1, 2, 3), 50, torch.zeros(1, 2, 3))
