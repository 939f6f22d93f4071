"""DDPM and DDIM noise schedules: the squared-cosine betas, forward noising, one reverse step.

The same arithmetic as diffusers' ``DDPMScheduler`` and ``DDIMScheduler`` (0.27-0.43) in the one
configuration our policies use (``beta_schedule="squaredcos_cap_v2"``, ``clip_sample=True`` to
[-1, 1], ``timestep_spacing="leading"``, ``steps_offset=0``; DDPM's ``fixed_small`` variance;
DDIM with ``eta=0`` and ``set_alpha_to_one=True``), written so that every operation runs in the
same order on the same 0-d float32 tensors: the results are the same bits, which
``tests/test_noise_schedules.py`` checks against diffusers itself. We keep our own because
importing diffusers imports ``torch._dynamo`` (1.5-3 s), which every process that builds a
diffusion policy paid: each evaluation worker, each server, each training.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from anyview.errors import UnknownNameError

PREDICTION_TYPES = ("epsilon", "sample")
MAX_BETA = 0.999


def squaredcos_betas(num_train_timesteps: int) -> Tensor:
    """Betas from the cosine alpha-bar of Nichol & Dhariwal (2021), capped at 0.999, in float32."""

    def alpha_bar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    n = int(num_train_timesteps)
    betas = [min(1 - alpha_bar((i + 1) / n) / alpha_bar(i / n), MAX_BETA) for i in range(n)]
    return torch.tensor(betas, dtype=torch.float32)


def randn(shape: tuple[int, ...], generator: torch.Generator | None, device: torch.device, dtype=None) -> Tensor:
    """Standard normal noise on ``device``, drawn on the generator's own device (diffusers'
    randn_tensor does the same), so that a seeded CPU generator fixes a GPU run's noise too."""
    if generator is None:
        return torch.randn(shape, device=device, dtype=dtype)
    return torch.randn(shape, generator=generator, device=generator.device, dtype=dtype).to(device)


class _Schedule:
    def __init__(self, num_train_timesteps: int, prediction_type: str = "epsilon") -> None:
        if prediction_type not in PREDICTION_TYPES:
            raise UnknownNameError("prediction type", prediction_type, PREDICTION_TYPES)
        self.num_train_timesteps = int(num_train_timesteps)
        self.prediction_type = prediction_type
        self.alphas_cumprod = torch.cumprod(1.0 - squaredcos_betas(self.num_train_timesteps), dim=0)
        self.one = torch.tensor(1.0)  # alpha-bar before the first step
        self.num_inference_steps: int | None = None
        self.timesteps = torch.from_numpy(np.arange(0, self.num_train_timesteps)[::-1].copy().astype(np.int64))

    def set_timesteps(self, num_inference_steps: int) -> None:
        """``num_inference_steps`` evenly spaced steps from the noisiest ("leading" spacing)."""
        n = int(num_inference_steps)
        if not 1 <= n <= self.num_train_timesteps:
            raise ValueError(f"inference steps must be in 1..{self.num_train_timesteps}, got {n}")
        self.num_inference_steps = n
        ratio = self.num_train_timesteps // n
        self.timesteps = torch.from_numpy((np.arange(0, n) * ratio).round()[::-1].copy().astype(np.int64))

    def add_noise(self, x0: Tensor, noise: Tensor, timesteps: Tensor) -> Tensor:
        """The forward process: sqrt(abar_t) x0 + sqrt(1 - abar_t) noise, per sample."""
        abar = self.alphas_cumprod.to(device=x0.device, dtype=x0.dtype)[timesteps.to(x0.device)]
        shape = (-1,) + (1,) * (x0.dim() - 1)
        return (abar**0.5).flatten().view(shape) * x0 + ((1 - abar) ** 0.5).flatten().view(shape) * noise

    def _clean_estimate(self, model_output: Tensor, sample: Tensor, alpha_prod_t: Tensor, beta_prod_t: Tensor) -> Tensor:
        if self.prediction_type == "epsilon":
            x0 = (sample - beta_prod_t**0.5 * model_output) / alpha_prod_t**0.5
        else:
            x0 = model_output
        return x0.clamp(-1.0, 1.0)


class DDPMSchedule(_Schedule):
    """DDPM (Ho et al. 2020): ancestral sampling with the posterior's variance ("fixed_small")."""

    def _previous(self, t: int) -> int:
        # The next of the evenly spaced inference steps (-1 after the last), t - 1 before set_timesteps.
        ratio = 1 if self.num_inference_steps is None else self.num_train_timesteps // self.num_inference_steps
        return t - ratio if t - ratio >= 0 else -1

    def step(self, model_output: Tensor, t: int, sample: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """x_{t-1} from x_t and the network's output at step ``t``."""
        t = int(t)
        prev_t = self._previous(t)
        alpha_prod_t = self.alphas_cumprod[t]
        alpha_prod_t_prev = self.alphas_cumprod[prev_t] if prev_t >= 0 else self.one
        beta_prod_t = 1 - alpha_prod_t
        beta_prod_t_prev = 1 - alpha_prod_t_prev
        current_alpha_t = alpha_prod_t / alpha_prod_t_prev
        current_beta_t = 1 - current_alpha_t
        x0 = self._clean_estimate(model_output, sample, alpha_prod_t, beta_prod_t)
        x0_coeff = alpha_prod_t_prev**0.5 * current_beta_t / beta_prod_t
        sample_coeff = current_alpha_t**0.5 * beta_prod_t_prev / beta_prod_t
        prev = x0_coeff * x0 + sample_coeff * sample
        variance_term: Tensor | int = 0  # added even when 0, as diffusers does (-0.0 + 0 is +0.0)
        if t > 0:
            noise = randn(tuple(model_output.shape), generator, model_output.device, model_output.dtype)
            # The posterior variance, recomputed as diffusers does (1 - abar_t/abar_prev, not current_beta_t).
            beta_t = 1 - alpha_prod_t / alpha_prod_t_prev
            variance = torch.clamp((1 - alpha_prod_t_prev) / (1 - alpha_prod_t) * beta_t, min=1e-20)
            variance_term = variance**0.5 * noise
        return prev + variance_term


class DDIMSchedule(_Schedule):
    """DDIM (Song et al. 2021), deterministic (eta = 0); the last step lands on the clean sample."""

    def step(self, model_output: Tensor, t: int, sample: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """x at the previous inference step from x_t and the network's output at step ``t``."""
        if self.num_inference_steps is None:
            raise ValueError("DDIMSchedule.step needs set_timesteps first")
        t = int(t)
        prev_t = t - self.num_train_timesteps // self.num_inference_steps
        alpha_prod_t = self.alphas_cumprod[t]
        alpha_prod_t_prev = self.alphas_cumprod[prev_t] if prev_t >= 0 else self.one
        beta_prod_t = 1 - alpha_prod_t
        if self.prediction_type == "epsilon":
            x0 = (sample - beta_prod_t**0.5 * model_output) / alpha_prod_t**0.5
            eps = model_output
        else:
            x0 = model_output
            eps = (sample - alpha_prod_t**0.5 * x0) / beta_prod_t**0.5
        x0 = x0.clamp(-1.0, 1.0)
        # eta = 0: diffusers' std_dev_t is 0 * variance ** 0.5, kept so the arithmetic is its own.
        beta_prod_t_prev = 1 - alpha_prod_t_prev
        variance = beta_prod_t_prev / beta_prod_t * (1 - alpha_prod_t / alpha_prod_t_prev)
        std_dev_t = 0.0 * variance**0.5
        direction = (1 - alpha_prod_t_prev - std_dev_t**2) ** 0.5 * eps
        return alpha_prod_t_prev**0.5 * x0 + direction
