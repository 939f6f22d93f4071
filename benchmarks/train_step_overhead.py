"""What a training step spends outside the network (the crop, the optimiser, the EMA), the crop
and the EMA against the implementations they replaced, in the same run, on the cpu preset's shapes.

    python benchmarks/train_step_overhead.py [--policy cal_dp] [--rounds 5] [--steps 8] [--out F]

Whole training steps (loss, backward, AdamW, EMA) alternate between the two settings, round by
round, so a host whose speed drifts (it does here: a third within one training) slows both alike:
- ``baseline``: the advanced-indexing crop gather, an EMA that walks the module tree and lerps
  tensor by tensor;
- ``current``: what `anyview train` runs now (stacked slices on CPU, one cached foreach lerp).
Both use `anyview train`'s AdamW (torch's per-tensor loop on CPU: ``foreach=True`` measured no
faster inside a step, ``fused=True`` is faster but rounds differently). Both produce the same
bits (tests/test_train_overhead.py checks it); only the time differs.
Writes JSON with each part's median milliseconds and the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from contextlib import contextmanager, nullcontext
from pathlib import Path

import numpy as np
import torch
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
import train_speed  # noqa: E402  (the synthetic batch of the preset's shapes)


class LoopEMA:
    """The EMA update as it was: a dict of the average's parameters, then one lerp per tensor."""

    def __init__(self, ema):
        self.ema = ema

    @torch.no_grad()
    def update(self, model):
        e = self.ema
        e.decay = e.get_decay(e.optimization_step)
        avg = dict(e.averaged_model.named_parameters())
        for name, p in model.named_parameters():
            if not p.requires_grad:
                avg[name].copy_(p)
            else:
                avg[name].lerp_(p.detach().to(avg[name].dtype), 1.0 - e.decay)
        bufs = dict(e.averaged_model.named_buffers())
        for name, b in model.named_buffers():
            bufs[name].copy_(b)
        e.optimization_step += 1


@contextmanager
def gather_crops():
    """Every crop through the advanced-indexing gather (the former implementation)."""
    from anyview.nn import encoders
    from anyview.policies.cal_dp import modeling as cal

    saved = encoders.crop_windows, cal.crop_windows
    encoders.crop_windows = cal.crop_windows = encoders.gather_windows
    try:
        yield
    finally:
        encoders.crop_windows, cal.crop_windows = saved


def build(policy: str, preset: str, sets: list[str]):
    from anyview.data.dataset import Normalizer
    from anyview.policies import make_policy
    from anyview.policies.base import PolicyConfig
    from anyview.train import TrainConfig, _with_point_map_box, load_preset

    p = load_preset(preset)
    for item in sets:
        key, _, value = item.partition("=")
        p.setdefault("policy", {})[key] = yaml.safe_load(value)
    cfg = _with_point_map_box(TrainConfig.from_dict(p), policy, "pick_cube")  # as `anyview train` fills it
    norm = Normalizer.fit({"state": np.random.rand(100, 9) * 2 - 1, "action": np.random.rand(100, 9) * 2 - 1})
    pol = make_policy(PolicyConfig.from_dict({**cfg.policy.to_dict(), "policy": policy}), norm)
    return cfg, pol


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", default="cal_dp", help="policy to time (default: cal_dp)")
    ap.add_argument("--preset", default="cpu", help="training preset whose shapes are used (default: cpu)")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="policy override (YAML value); default: the one-stage lifted Cal. DP recipe")  # fmt: skip
    ap.add_argument("--rounds", type=int, default=5, help="alternations of the two settings (default: 5)")
    ap.add_argument("--steps", type=int, default=8, help="timed training steps per setting and round (default: 8)")
    ap.add_argument("--out", default="outputs/bench/train_step_overhead.json", help="JSON written here")
    args = ap.parse_args(argv)
    from anyview.nn.ema import EMA

    recipe = ["cal_input=lifted", "cal_lift_encoder=copy", "cal_mode=from_scratch", "aux_object_frame=base"]
    sets = args.set if args.set is not None else recipe
    cfg, pol = build(args.policy, args.preset, sets)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    pol.train()
    b = train_speed.batch(cfg, cfg.batch_size)
    # the auxiliary object head's targets (a cube somewhere on the table), camera and base frame
    b["object_cam"] = torch.rand(cfg.batch_size, 3) * 0.4 + torch.tensor([-0.2, -0.2, 1.0])
    b["object_base"] = torch.rand(cfg.batch_size, 3) * 0.4 + torch.tensor([0.35, -0.2, 0.0])
    params = [p for p in pol.parameters() if p.requires_grad]
    setups = {
        "baseline": (torch.optim.AdamW(params, lr=1e-4), LoopEMA(EMA(pol)), gather_crops),
        "current": (torch.optim.AdamW(params, lr=1e-4), EMA(pol), nullcontext),
    }
    parts = {name: {"step": [], "optimizer": [], "ema": []} for name in setups}

    def one_step(opt, ema):
        t0 = time.perf_counter()
        loss = pol.compute_loss(b)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        t1 = time.perf_counter()
        opt.step()
        t2 = time.perf_counter()
        ema.update(pol)
        t3 = time.perf_counter()
        return t3 - t0, t2 - t1, t3 - t2

    for r in range(args.rounds + 1):  # round 0 warms both up and is not counted
        for name, (opt, ema, ctx) in setups.items():
            with ctx():
                for _ in range(args.steps):
                    s, o, e = one_step(opt, ema)
                    if r:
                        parts[name]["step"].append(s)
                        parts[name]["optimizer"].append(o)
                        parts[name]["ema"].append(e)
        print(f"round {r}/{args.rounds}", flush=True)
    from anyview.nn.encoders import crop_windows, gather_windows

    x = torch.randint(0, 255, (cfg.batch_size * cfg.policy.n_obs, 4, cfg.policy.image_size, cfg.policy.image_size),
                      dtype=torch.uint8)  # fmt: skip
    c = cfg.policy.crop or cfg.policy.image_size
    top = torch.randint(0, cfg.policy.image_size - c + 1, (x.shape[0],))
    left = torch.randint(0, cfg.policy.image_size - c + 1, (x.shape[0],))
    crop = {}
    for name, fn in (("baseline", gather_windows), ("current", crop_windows)):
        ts = []
        for _ in range(30):
            t0 = time.perf_counter()
            fn(x, top, left, c, c)
            ts.append(time.perf_counter() - t0)
        crop[name] = 1000 * float(np.median(ts))
    ms = {name: {k: 1000 * float(np.median(v)) for k, v in d.items()} for name, d in parts.items()}
    for name in ms:
        ms[name]["crop_one_call"] = crop[name]
    res = {
        "benchmark": "train_step_overhead",
        "policy": args.policy,
        "preset": args.preset,
        "overrides": sets,
        "batch": cfg.batch_size,
        "threads": torch.get_num_threads(),
        "cpus": os.cpu_count(),
        "rounds": args.rounds,
        "steps_per_round": args.steps,
        "median_ms": ms,
        "ratio_baseline_over_current": {k: ms["baseline"][k] / ms["current"][k] for k in ms["current"]},
        "steps_per_s": {name: 1000.0 / ms[name]["step"] for name in ms},
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    for k, v in res["ratio_baseline_over_current"].items():
        print(f"{k:14s} baseline {ms['baseline'][k]:8.2f} ms  current {ms['current'][k]:8.2f} ms  x{v:.2f}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
