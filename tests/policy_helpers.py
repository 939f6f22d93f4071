"""Helpers shared by the policy tests."""

import numpy as np
import torch

from anyview.data.dataset import Normalizer


def tiny_normalizer() -> Normalizer:
    """Min-max statistics of random states and actions (the policy tests' normaliser)."""
    rng = np.random.default_rng(0)
    return Normalizer.fit({"state": rng.normal(size=(64, 9)) * 0.3, "action": rng.normal(size=(64, 9)) * 0.3})


def predict(policy, obs, seed: int = 123) -> torch.Tensor:
    """Actions with the sampling noise fixed by ``seed``."""
    return policy.predict_action(obs, generator=torch.Generator().manual_seed(seed))


def fit_one_batch(policy, batch, steps: int, lr: float) -> list[float]:
    """Train on one batch with fixed noise; the losses per step. Cosine decay as the trainer's:
    a sharp mixture (BC-T) keeps swapping modes at a constant lr."""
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
    policy.eval()
    return losses
