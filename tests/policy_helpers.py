"""Helpers shared by the policy tests."""

import torch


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
