"""Training objectives shared by every diffusion-style policy: DDPM/DDIM and rectified flow.

An objective knows nothing about observations or calibration: it sees a ``net_fn(x_t, timestep)``
closure that the policy builds around its network, so that DP, FP and their calibration variants
differ only in what the closure computes. Sequences are ``[B, horizon, action_dim]``, normalised
to [-1, 1].
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor
from torch.nn import functional as F

from anyview.errors import UnknownNameError
from anyview.nn.noise_schedules import DDIMSchedule, DDPMSchedule, randn

NetFn = Callable[[Tensor, Tensor], Tensor]

SAMPLERS = ("ddim", "ddpm")
# Flow times in [0, 1] would barely move the sinusoidal step embedding (its lowest frequency is 1),
# so the network sees them on the same 0..1000 scale as diffusion steps.
FLOW_TIME_SCALE = 1000.0


class DiffusionObjective:
    """DDPM training (epsilon prediction, squared-cosine betas); DDIM or full DDPM sampling."""

    prediction_type = "epsilon"  # what the network predicts: the noise (DP3's subclass: the sample)

    def __init__(self, num_train_timesteps: int, num_inference_steps: int, sampler: str = "ddim") -> None:
        if sampler not in SAMPLERS:
            raise UnknownNameError("sampler", sampler, SAMPLERS)
        self.num_train_timesteps = int(num_train_timesteps)
        self.train_scheduler = DDPMSchedule(num_train_timesteps, self.prediction_type)
        self.sampler = sampler
        if sampler == "ddim":
            # The last DDIM step lands on the clean sample (alpha-bar 1), as in diffusion_policy.
            self.sample_scheduler = DDIMSchedule(num_train_timesteps, self.prediction_type)
            self.num_sample_steps = int(num_inference_steps)
        else:
            self.sample_scheduler = DDPMSchedule(num_train_timesteps, self.prediction_type)
            self.num_sample_steps = self.num_train_timesteps

    def loss(self, net_fn: NetFn, x0: Tensor, generator: torch.Generator | None = None) -> Tensor:
        noise = randn(tuple(x0.shape), generator, x0.device)
        if generator is None:
            t = torch.randint(0, self.num_train_timesteps, (x0.shape[0],), device=x0.device)
        else:
            t = torch.randint(0, self.num_train_timesteps, (x0.shape[0],), generator=generator, device=generator.device)
            t = t.to(x0.device)
        x_t = self.train_scheduler.add_noise(x0, noise, t)
        return F.mse_loss(net_fn(x_t, t), noise)

    @torch.no_grad()
    def sample(
        self, net_fn: NetFn, shape: tuple[int, ...], generator: torch.Generator | None, device: torch.device
    ) -> Tensor:
        sched = self.sample_scheduler
        sched.set_timesteps(self.num_sample_steps)
        x = randn(shape, generator, device)
        for t in sched.timesteps:
            eps = net_fn(x, t.to(device))
            # An int step: with a tensor, the scheduler's table lookups cost ~20% of its step.
            x = sched.step(eps, int(t), x, generator=generator)
        return x


class FlowObjective:
    """Rectified flow: x_t = (1 - t) noise + t x0, the network predicts x0 - noise; Euler sampling."""

    def __init__(self, num_inference_steps: int) -> None:
        self.num_sample_steps = int(num_inference_steps)

    def loss(self, net_fn: NetFn, x0: Tensor, generator: torch.Generator | None = None) -> Tensor:
        noise = randn(tuple(x0.shape), generator, x0.device)
        if generator is None:
            t = torch.rand(x0.shape[0], device=x0.device)
        else:
            t = torch.rand(x0.shape[0], generator=generator, device=generator.device).to(x0.device)
        tt = t[:, None, None]
        x_t = (1.0 - tt) * noise + tt * x0
        return F.mse_loss(net_fn(x_t, t * FLOW_TIME_SCALE), x0 - noise)

    @torch.no_grad()
    def sample(
        self, net_fn: NetFn, shape: tuple[int, ...], generator: torch.Generator | None, device: torch.device
    ) -> Tensor:
        x = randn(shape, generator, device)
        dt = 1.0 / self.num_sample_steps
        for i in range(self.num_sample_steps):
            t = torch.full((shape[0],), i * dt, device=device)
            x = x + dt * net_fn(x, t * FLOW_TIME_SCALE)
        return x


Objective = DiffusionObjective | FlowObjective
