"""Policy speed: training samples/s and inference latency, on synthetic batches of the preset's shape.

    python benchmarks/train_speed.py [--preset cpu] [--policies dp,cal_dp] [--steps 20] [--set n_obs_images=8]

Targets (policies issue): cpu preset >= 300 training samples/s on 2 cores; DDIM-10 inference
<= 30 ms at batch 1 on this CPU. Also DDPM-100 latency and peak memory. Writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time
from pathlib import Path

import numpy as np
import torch
import yaml

import anyview  # noqa: F401


def _calib():
    from anyview import geometry as geo

    base_from_cam = geo.look_at((1.6, 0.0, 0.6), (0.56, 0.0, -0.1))
    return geo.pose_to_calib(geo.pose_inv(base_from_cam)).tolist()


CALIB = _calib()


def batch(cfg, b):
    p = cfg.policy
    s = p.image_size
    return {
        "rgb": torch.randint(0, 255, (b, p.n_obs, 3, s, s), dtype=torch.uint8),
        "depth": torch.rand(b, p.n_obs, 1, s, s) * 2,
        "state": torch.rand(b, p.n_obs, 9) * 2 - 1,
        "action": torch.rand(b, p.horizon, 9) * 2 - 1,
        # a real camera in front of the robot looking at the table, so DP3's crop keeps points
        "calib": torch.tensor(CALIB, dtype=torch.float32).expand(b, 7).clone(),
        "intrinsics": torch.tensor([s * 1.2, s * 1.2, (s - 1) / 2, (s - 1) / 2]).expand(b, 4).clone(),  # ~45 deg fovy
        # STN policies align to a canonical view recorded beside each frame
        "canonical_rgb": torch.randint(0, 255, (b, p.n_obs, 3, s, s), dtype=torch.uint8),
        "canonical_depth": torch.rand(b, p.n_obs, 1, s, s) * 2,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--policies", default="dp,cal_dp")
    ap.add_argument("--steps", type=int, default=20, help="timed training steps")
    ap.add_argument("--batch", type=int, help="batch size (default: the preset's)")
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--out", default="outputs/bench/train_speed.json")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a policy field of the preset (YAML value), e.g. n_obs_images=8")  # fmt: skip
    args = ap.parse_args(argv)
    from anyview.data.dataset import Normalizer
    from anyview.policies import DIFFUSION_POLICIES, make_policy
    from anyview.policies.base import PolicyConfig
    from anyview.policies.dp.modeling import make_objective
    from anyview.train import TrainConfig, load_preset

    preset = load_preset(args.preset)
    for item in args.set:
        key, _, value = item.partition("=")
        preset.setdefault("policy", {})[key] = yaml.safe_load(value)
    cfg = TrainConfig.from_dict(preset)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    bs = args.batch or cfg.batch_size
    norm = Normalizer.fit({"state": np.random.rand(100, 9) * 2 - 1, "action": np.random.rand(100, 9) * 2 - 1})
    res = {"benchmark": "train_speed", "preset": args.preset, "overrides": args.set, "batch": bs, "device": args.device, "cpus": os.cpu_count(),
           "threads": torch.get_num_threads(), "policies": {}}  # fmt: skip
    for name in args.policies.split(","):
        pol = make_policy(PolicyConfig.from_dict({**cfg.policy.to_dict(), "policy": name}), norm).to(args.device)
        if hasattr(pol, "start_stage2"):
            pol.start_stage2()
        params = pol.trainable_parameters() if hasattr(pol, "trainable_parameters") else pol.parameters()
        opt = torch.optim.AdamW([p for p in params if p.requires_grad], lr=1e-4)
        b = {k: v.to(args.device) for k, v in batch(cfg, bs).items()}
        pol.train()
        for i in range(args.steps + 3):
            if i == 3:
                if args.device == "cuda":
                    torch.cuda.synchronize()
                t0 = time.perf_counter()
            loss = pol.compute_loss(b)
            opt.zero_grad()
            loss.backward()
            opt.step()
        if args.device == "cuda":
            torch.cuda.synchronize()
        sps = args.steps * bs / (time.perf_counter() - t0)
        pol.eval()
        obs = {k: v[:1] for k, v in batch(cfg, 1).items() if k != "action"}
        obs = {k: v.to(args.device) for k, v in obs.items()}
        obs["state"] = torch.as_tensor(norm.unnormalize("state", obs["state"].cpu().numpy())).to(args.device)
        lat = {}
        if name not in DIFFUSION_POLICIES:  # bct, act: one forward pass; dp3: its own DDIM-10 (sample prediction)
            with torch.no_grad():
                pol.predict_action(obs)
                ts = []
                for _ in range(5):
                    t0 = time.perf_counter()
                    pol.predict_action(obs)
                    ts.append(time.perf_counter() - t0)
            lat["predict_ms_batch1"] = 1000 * float(np.median(ts))
        for sampler, steps in (("ddim", cfg.policy.num_inference_steps), ("ddpm", cfg.policy.num_train_timesteps)) if name in DIFFUSION_POLICIES else ():
            pol.config.sampler = sampler
            pol.objective = make_objective(pol.config)  # the sampler is fixed when the objective is built
            with torch.no_grad():
                pol.predict_action(obs)
                ts = []
                for _ in range(5 if sampler == "ddim" else 2):
                    t0 = time.perf_counter()
                    pol.predict_action(obs)
                    ts.append(time.perf_counter() - t0)
            lat[f"{sampler}{steps}_ms_batch1"] = 1000 * float(np.median(ts))
        n_params = sum(p.numel() for p in pol.parameters())
        res["policies"][name] = {"train_samples_per_s": sps, "params": n_params, **lat}
        print(f"{name:7s} train {sps:7.1f} samples/s  " + "  ".join(f"{k} {v:.1f}" for k, v in lat.items()) + f"  params {n_params / 1e6:.2f}M", flush=True)
    res["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if args.device == "cuda":
        res["peak_cuda_mb"] = torch.cuda.max_memory_allocated() / 2**20
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    print(f"peak RSS {res['peak_rss_mb']:.0f} MB; wrote {out}")


if __name__ == "__main__":
    main()
