"""Where a training step of the cpu recipe goes, on a real store: the reader, the forward pass
(the point-map lifting and crop of pm_dp's input shown apart), the backward pass, AdamW and the EMA.

    python benchmarks/train_step_profile.py --dataset STORE [--policies dp,pm_dp] [--steps 20]
        [--set batch_size=256 --set precision=bf16 ...] [--out F]

The loop is `anyview train`'s step written out with a clock between the parts (the same reader,
autocast, optimiser and EMA settings as the preset plus ``--set``), after 3 warm-up steps.
Writes JSON with each part's mean milliseconds per step and the samples/s of the whole.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import time
from dataclasses import replace
from pathlib import Path

import torch


def profile(policy_name: str, dataset: str, overrides: list[str], steps: int) -> dict:
    from anyview.nn.ema import EMA
    from anyview.nn.encoders import newest_frames
    from anyview.policies import make_policy
    from anyview.policies.base import PolicyConfig
    from anyview.train import (
        TrainConfig,
        _aux_for,
        _batches,
        _datasets,
        _object_heads,
        _with_point_map_box,
        apply_overrides,
        autocast,  # fmt: skip
        load_preset,
    )

    cfg = TrainConfig.from_dict(apply_overrides(load_preset("cpu", policy_name), overrides))
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    cfg = _aux_for(cfg, policy_name, dataset)
    ds, _, _ = _datasets(dataset, cfg)
    if _object_heads(cfg.policy):
        cfg = replace(cfg, policy=replace(cfg.policy, aux_object_dim=int(ds.object_cam.shape[1])))
    cfg = _with_point_map_box(cfg, policy_name, ds.task)
    torch.manual_seed(cfg.seed)
    pol = make_policy(PolicyConfig.from_dict({**cfg.policy.to_dict(), "policy": policy_name}), ds.normalizer)
    opt = torch.optim.AdamW(pol.parameters(), lr=cfg.lr, betas=cfg.betas, weight_decay=cfg.weight_decay,
                            fused=True if cfg.fused_adamw else None)  # fmt: skip
    ema = EMA(pol) if cfg.ema else None
    dev = torch.device("cpu")
    pol.train()
    batches = itertools.chain.from_iterable(_batches(ds, cfg.batch_size, cfg.seed, e) for e in itertools.count())
    parts = dict.fromkeys(("data", "input", "forward", "backward", "optimizer", "ema"), 0.0)

    def input_only(batch):  # the image input the encoder builds (no grad): pm_dp's lifting and crop
        enc = pol.obs_encoder
        frame = getattr(enc, "frame_encoder", None) or getattr(enc, "rgbd_encoder", None)
        if frame is None:
            return
        k = enc.n_images
        rgb, depth = newest_frames(batch, k)
        with torch.no_grad(), autocast(dev, cfg.precision):
            if policy_name == "pm_dp":
                b = pol._inputs(batch, True, None)
                frame.preprocess(
                    rgb, depth, b["intrinsics"].repeat_interleave(k, 0), b["calib"].repeat_interleave(k, 0)
                )
            else:
                frame.preprocess(rgb, depth)

    for i in range(steps + 3):
        t0 = time.perf_counter()
        batch = next(batches)
        t1 = time.perf_counter()
        input_only(batch)
        t2 = time.perf_counter()
        with autocast(dev, cfg.precision):
            loss = pol.compute_loss(batch)
        t3 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        t4 = time.perf_counter()
        opt.step()
        t5 = time.perf_counter()
        if ema is not None:
            ema.update(pol)
        t6 = time.perf_counter()
        if i >= 3:
            for k, a, b in (("data", t0, t1), ("input", t1, t2), ("forward", t2, t3), ("backward", t3, t4),
                            ("optimizer", t4, t5), ("ema", t5, t6)):  # fmt: skip
                parts[k] += b - a
    total = sum(v for k, v in parts.items() if k != "input")  # the input is timed again inside the forward
    return {"batch_size": cfg.batch_size, "precision": cfg.precision, "threads": torch.get_num_threads(),
            "ms_per_step": {k: 1000 * v / steps for k, v in parts.items()}, "step_ms": 1000 * total / steps,
            "samples_per_s": cfg.batch_size * steps / total,
            "note": "input (pm_dp's lifting + crop, or DP's crop + scaling) is part of forward; timed alone beside it"}  # fmt: skip


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", required=True, help="a store to read batches from")
    ap.add_argument("--policies", default="dp,pm_dp", help="comma-separated (default: dp,pm_dp)")
    ap.add_argument("--steps", type=int, default=20, help="timed steps per policy (default: 20)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="overrides after the cpu preset")
    ap.add_argument("--out", default="outputs/bench/train_step_profile.json", help="where the JSON goes")
    args = ap.parse_args(argv)
    res = {
        "benchmark": "train_step_profile",
        "dataset": args.dataset,
        "overrides": args.set,
        "cpus": os.cpu_count(),
        "policies": {},
    }
    for name in args.policies.split(","):
        r = profile(name, args.dataset, args.set, args.steps)
        res["policies"][name] = r
        parts = ", ".join(f"{k} {v:.1f}" for k, v in r["ms_per_step"].items())
        print(
            f"{name}: {r['step_ms']:.1f} ms/step ({parts} ms), {r['samples_per_s']:.0f} samples/s at batch {r['batch_size']}"
        )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
