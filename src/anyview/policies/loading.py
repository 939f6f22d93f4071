"""Checkpoints and policies from them: what evaluation, serving and releases read, with no
trainer imported (LeRobot's ``from_pretrained`` beside the policy). ``anyview train`` writes
the checkpoints (see its module for what one holds)."""

from __future__ import annotations

import os
from pathlib import Path

import torch

from anyview.data.dataset import Normalizer
from anyview.errors import BadConfigError, TrainingError
from anyview.policies.base import PolicyConfig
from anyview.run_layout import run_checkpoint


def save_checkpoint(path: Path, state: dict) -> None:
    """Write atomically: a crash mid-write never replaces a good checkpoint."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    torch.save(state, tmp)
    tmp.replace(path)


def load_checkpoint(path: str | Path) -> dict:
    path = Path(path)
    if path.is_dir():  # a run folder: its stage 2, else stage 1, else its own last checkpoint
        path = run_checkpoint(path) or path
    if not path.is_file():
        raise TrainingError(f"no checkpoint at {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 (torch raises many kinds for a bad file)
        raise TrainingError(f"{path}: not a readable checkpoint ({type(e).__name__})") from None


def export_checkpoint(policy, path: str | Path, data: dict | None = None, step: int = 0) -> Path:
    """Save a policy built outside `anyview train` (an untrained one, for a test or a latency
    benchmark) in the layout :func:`load_policy` reads: config, normaliser, weights, no EMA."""
    path = Path(path)
    save_checkpoint(path, {"policy_config": policy.config.to_dict(), "normalizer": policy.normalizer.to_json(),
                           "model": policy.state_dict(), "ema": None, "step": step, "data": data or {}})  # fmt: skip
    return path


def load_policy(checkpoint: str | Path, use_ema: bool = True, sampler: str | None = None, inference_steps: int | None = None):
    """Rebuild a trained policy from a checkpoint (or run folder) alone. ``sampler`` (ddim | ddpm |
    euler) and ``inference_steps`` replace the trained policy's sampling settings: they are
    inference-only (the same weights sample either way)."""
    from anyview.policies import make_policy

    ck = load_checkpoint(checkpoint)
    pc = dict(ck["policy_config"])
    flow = pc.get("policy") in ("fp", "cal_fp")
    if sampler is not None:
        from anyview.policies.objectives import SAMPLERS

        valid = ("euler",) if flow else SAMPLERS
        if sampler not in valid:
            raise BadConfigError(f"sampler {sampler!r} does not fit a {pc.get('policy')} policy; valid: {', '.join(valid)}")
        if not flow:
            pc["sampler"] = sampler
    if inference_steps is not None:
        if inference_steps < 1:
            raise BadConfigError(f"inference steps must be >= 1, got {inference_steps}")
        pc["num_inference_steps"] = int(inference_steps)
    policy = make_policy(PolicyConfig.from_dict(pc), Normalizer.from_json(ck["normalizer"]))
    policy.load_state_dict(ck["model"])
    if use_ema and ck.get("ema") is not None:
        from anyview.nn.ema import EMA

        ema = EMA(policy)
        ema.load_state_dict(ck["ema"])
        ema.copy_to(policy)
    policy.eval()
    return policy
