"""Helpers shared by the policy tests."""

import numpy as np
import torch

from anyview.data.dataset import Normalizer
from anyview.policies.base import PolicyConfig

# The policy tests' tiny diffusion-policy size: 2 observation frames of 32 px, 8-step chunks.
TINY_N_OBS, TINY_HORIZON, TINY_SIZE = 2, 8, 32
TINY_DIFFUSION = PolicyConfig(
    n_obs=TINY_N_OBS,
    horizon=TINY_HORIZON,
    image_size=TINY_SIZE,
    encoder_dim=32,
    state_embed_dim=16,
    down_dims=(16, 32, 64),
    diffusion_step_embed_dim=16,
    num_inference_steps=4,
)


def tiny_normalizer() -> Normalizer:
    """Min-max statistics of random states and actions (the policy tests' normaliser)."""
    rng = np.random.default_rng(0)
    return Normalizer.fit({"state": rng.normal(size=(64, 9)) * 0.3, "action": rng.normal(size=(64, 9)) * 0.3})


def predict(policy, obs, seed: int = 123) -> torch.Tensor:
    """Actions with the sampling noise fixed by ``seed``."""
    return policy.predict_action(obs, generator=torch.Generator().manual_seed(seed))


def fit_one_batch(policy, batch, steps: int, lr: float, stop_below: float | None = None) -> list[float]:
    """Train on one batch with fixed noise; the losses per step. Cosine decay as the trainer's:
    a sharp mixture (BC-T) keeps swapping modes at a constant lr. ``stop_below``: stop at the
    first step whose loss is under that fraction of the first (an overfit test's bar, reached
    within ``steps``: the rest of the schedule would only cost time)."""
    policy.train()
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    losses = []
    for _ in range(steps):
        loss = policy.compute_loss(batch, generator=torch.Generator().manual_seed(7))
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(loss.item())
        if stop_below is not None and losses[-1] < losses[0] * stop_below:
            break
    policy.eval()
    return losses


def train_steps(policy, batch, n: int, lr: float = 1e-3, stop_below: float | None = None) -> list[float]:
    """``n`` Adam steps at a constant ``lr`` on the policy's trainable parameters (stage 2 trains
    only the twin), fixed noise; the losses per step. Leaves the policy in eval mode.
    ``stop_below`` as in :func:`fit_one_batch`."""
    policy.train()
    opt = torch.optim.Adam(policy.trainable_parameters(), lr=lr)
    losses = []
    for _ in range(n):
        loss = policy.compute_loss(batch, generator=torch.Generator().manual_seed(7))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
        if stop_below is not None and losses[-1] < losses[0] * stop_below:
            break
    policy.eval()
    return losses
