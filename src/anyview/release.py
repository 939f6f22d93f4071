"""`anyview release`: a trained run as a small folder to ship and to evaluate without training.

    anyview release --checkpoint RUN --out releases/NAME [--dtype float16]

The folder holds ``policy.pt`` (the policy's config, its normaliser, the training data's
description that the evaluator checks seeds against, and the EMA weights alone: no raw
weights, no optimiser state, stored in ``--dtype``), the run's ``config.yaml`` and
``loss_curve.png`` where present, and ``release.json`` (where it came from: the source
checkpoint, its step, the git commit of the tree that made the release, the dtype). A release
folder is a checkpoint like a run folder: ``anyview eval --checkpoint releases/NAME`` and
``anyview serve`` read it, in float32 (half-precision weights are cast up on load).

Weights stored as float16 are not the trained weights: a release's published success must be
measured on the release itself (``anyview eval --checkpoint releases/NAME``), as its README does.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
from pathlib import Path

import torch

from anyview.errors import BadConfigError

RELEASE_FILE = "policy.pt"  # a release folder's checkpoint (anyview.run_layout.RUN_CHECKPOINTS)
DTYPES = {"float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}


def _git_commit() -> str | None:
    try:
        root = Path(__file__).resolve().parents[2]
        r = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
        return r.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def make_release(checkpoint: str | Path, out: str | Path, dtype: str = "float16") -> Path:
    """Write the release folder ``out`` from a run folder or checkpoint; returns its policy.pt."""
    from anyview.policies.loading import load_checkpoint, save_checkpoint
    from anyview.run_layout import run_checkpoint

    if dtype not in DTYPES:
        raise BadConfigError(f"unknown dtype {dtype!r}; valid: {', '.join(DTYPES)}")
    src = Path(checkpoint)
    ck_path = (run_checkpoint(src) or src) if src.is_dir() else src
    ck = load_checkpoint(ck_path)
    for key in ("policy_config", "normalizer", "model"):
        if key not in ck:
            raise BadConfigError(f"{ck_path} is not a policy checkpoint (no {key!r})")
    ema = ck.get("ema")
    weights = ema["averaged_model"] if ema is not None else ck["model"]  # what `anyview eval` runs by default
    cast = DTYPES[dtype]
    weights = {k: (v.to(cast) if v.is_floating_point() else v).clone() for k, v in weights.items()}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    policy = out / RELEASE_FILE
    meta = {"source_checkpoint": str(ck_path), "step": ck.get("step"), "dtype": dtype, "git_commit": _git_commit(),
            "ema": ema is not None, "policy": ck["policy_config"].get("policy"), "task": (ck.get("data") or {}).get("task")}  # fmt: skip
    save_checkpoint(policy, {"policy_config": ck["policy_config"], "normalizer": ck["normalizer"], "model": weights,
                             "ema": None, "step": ck.get("step"), "data": ck.get("data") or {}, "release": meta})  # fmt: skip
    run = ck_path.parent.parent  # RUN/checkpoints/last.pt -> RUN
    for name in ("config.yaml", "loss_curve.png"):
        if (run / name).exists():
            shutil.copyfile(run / name, out / name)
    (out / "release.json").write_text(json.dumps({**meta, "size_bytes": policy.stat().st_size}, indent=1))
    return policy


def run_cli(args: argparse.Namespace) -> int:
    policy = make_release(args.checkpoint, args.out, args.dtype)
    print(f"wrote {policy} ({policy.stat().st_size / 1e6:.1f} MB); evaluate it with "
          f"`anyview eval --checkpoint {args.out} --task TASK --seed 200000`")  # fmt: skip
    return 0
