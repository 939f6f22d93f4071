"""Held-out action error: how far a policy's predicted chunks are from the expert's, on the
validation episodes of its own run (never trained on), with fixed sampling noise.

    python benchmarks/offline_error.py RUN_OR_CKPT [RUN_OR_CKPT ...] [--out F.json]

A finer-grained signal than closed-loop success when success rates are all near 0 or 100%:
reports the mean position error (mm) over the chunk and at its first step, the gripper error
and the orientation error (degrees) of the predicted [horizon, 9] chunks.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

import anyview  # noqa: F401


def heldout_error(checkpoint: str, batch: int = 64, seed: int = 0) -> dict:
    from anyview.data.dataset import FreeViewDataset
    from anyview.evaluation.probes import run_meta
    from anyview.train import load_checkpoint, load_policy

    ck = load_checkpoint(checkpoint)
    cfg = ck["config"]
    meta = run_meta(checkpoint)
    val = meta["val_episodes"]
    if not val:
        raise SystemExit(f"{checkpoint}: the run has no validation episodes")
    policy = load_policy(checkpoint)
    pc = policy.config
    ds = FreeViewDataset(meta["dataset"], episodes=val, n_obs=pc.n_obs, horizon=pc.horizon, normalizer=policy.normalizer)
    g = torch.Generator().manual_seed(seed)
    pos, first, grip, ang = [], [], [], []
    for i in range(0, len(ds), batch):
        items = [ds[j] for j in range(i, min(len(ds), i + batch))]
        b = {k: torch.stack([it[k] for it in items]) for k in items[0]}
        obs = dict(b, state=policy.normalizer.unnormalize("state", b["state"]))
        pred = policy.predict_action(obs, generator=g).numpy()
        true = policy.normalizer.unnormalize("action", b["action"]).numpy()
        d = np.linalg.norm(pred[..., :3] - true[..., :3], axis=-1)
        pos.append(d.mean(1))
        first.append(d[:, 0])
        grip.append(np.abs(pred[..., 7:9] - true[..., 7:9]).mean((1, 2)))
        qp = pred[..., 3:7] / np.linalg.norm(pred[..., 3:7], axis=-1, keepdims=True)
        dots = np.abs((qp * true[..., 3:7]).sum(-1)).clip(0, 1)
        ang.append(np.degrees(2 * np.arccos(dots)).mean(1))
    cat = lambda xs: float(np.concatenate(xs).mean())
    return {
        "checkpoint": str(checkpoint), "policy": pc.policy, "cal_fusion": pc.cal_fusion if "cal" in pc.policy else None,
        "train_step": ck.get("step"), "val_episodes": len(val), "windows": len(ds),
        "pos_err_mm": 1000 * cat(pos), "first_step_pos_err_mm": 1000 * cat(first),
        "gripper_err_m": cat(grip), "rot_err_deg": cat(ang), "seed": seed, "train_config_seed": cfg.get("seed"),
    }  # fmt: skip


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--seed", type=int, default=0, help="sampling-noise seed (the same for every checkpoint)")
    ap.add_argument("--out", default="outputs/bench/offline_error.json")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    for c in args.checkpoints:
        r = heldout_error(c, seed=args.seed)
        print(json.dumps(r))
        rows.append(r)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"benchmark": "offline_error", "runs": rows}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
