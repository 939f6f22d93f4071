"""Batch-1 inference latency of the diffusion policies, matmul convolutions against native kernels.

    python benchmarks/inference_speed.py [--preset cpu] [--policies dp,cal_dp] [--threads 1,2]
                                         [--repeats 40] [--out outputs/bench/inference_speed.json]

Target (policies issue): DDIM-10 <= 30 ms at batch 1 on this CPU. At batch 1 without autograd
the UNet runs every convolution as two small matmuls (``anyview.nn.unet1d.Batch1Matmul``); the
baseline is the same model with that path switched off (PyTorch's native conv kernels). Both
are timed in the same process, interleaved repeat by repeat, so that a busy or throttled machine
slows both alike; the ratio is native / matmul. Also DDPM-100, one UNet call, and the largest
difference between the two paths' actions for the same noise. Writes JSON.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import time
from pathlib import Path

import numpy as np
import torch
from train_speed import batch

import anyview  # noqa: F401


def stats(ts: list[float]) -> dict[str, float]:
    ms = 1000 * np.asarray(ts)
    return {
        "median_ms": float(np.median(ms)),
        "p10_ms": float(np.percentile(ms, 10)),
        "p90_ms": float(np.percentile(ms, 90)),
    }


def interleaved(fns: dict[str, callable], repeats: int, block: int = 5) -> dict[str, dict[str, float]]:
    """Time each function ``repeats`` times in blocks of ``block`` calls, alternating between the
    functions block by block; each block starts with one untimed call, so that every timed call
    finds its own weights in cache, as consecutive predictions do."""
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(max(1, repeats // block)):
        for name, fn in fns.items():
            fn()
            for _ in range(block):
                t0 = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - t0)
    return {name: stats(ts) for name, ts in times.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="cpu", help="training preset whose policy shape is timed")
    ap.add_argument("--policies", default="dp,cal_dp", help="comma-separated diffusion policies")
    ap.add_argument("--threads", default="1,2", help="torch intra-op thread counts to time (the evaluator uses 1)")
    ap.add_argument("--repeats", type=int, default=40, help="timed DDIM predictions per path (DDPM-100: a quarter)")
    ap.add_argument("--out", default="outputs/bench/inference_speed.json")
    args = ap.parse_args(argv)
    from anyview.data.dataset import Normalizer
    from anyview.nn.unet1d import Batch1Matmul
    from anyview.policies import DIFFUSION_POLICIES, make_policy
    from anyview.policies.base import PolicyConfig
    from anyview.policies.dp.modeling import make_objective
    from anyview.train import TrainConfig, load_preset

    cfg = TrainConfig.from_dict(load_preset(args.preset))
    rng = np.random.default_rng(0)
    norm = Normalizer.fit({"state": rng.random((100, 9)) * 2 - 1, "action": rng.random((100, 9)) * 2 - 1})
    torch.manual_seed(0)
    obs = {k: v[:1] for k, v in batch(cfg, 1).items() if k != "action"}
    obs["state"] = torch.as_tensor(norm.unnormalize("state", obs["state"].numpy()))

    def with_path(fn, matmul: bool):
        def run():
            Batch1Matmul.enabled = matmul
            try:
                return fn()
            finally:
                Batch1Matmul.enabled = True

        return run

    res = {"benchmark": "inference_speed", "preset": args.preset, "cpus": os.cpu_count(), "repeats": args.repeats,
           "baseline": "native conv kernels (Batch1Matmul.enabled = False), same model, interleaved", "runs": []}  # fmt: skip
    for name in args.policies.split(","):
        if name not in DIFFUSION_POLICIES:
            raise SystemExit(f"error: {name!r} is not a diffusion policy (choose from {', '.join(DIFFUSION_POLICIES)})")
        pol = make_policy(PolicyConfig.from_dict({**cfg.policy.to_dict(), "policy": name}), norm).eval()
        if hasattr(pol, "start_stage2"):
            pol.start_stage2()
        for threads in (int(t) for t in args.threads.split(",")):
            torch.set_num_threads(threads)
            row = {"policy": name, "threads": threads}
            for sampler, steps, reps in (("ddim", cfg.policy.num_inference_steps, args.repeats),
                                         ("ddpm", cfg.policy.num_train_timesteps, max(3, args.repeats // 4))):  # fmt: skip
                pol.config.sampler = sampler
                pol.objective = make_objective(pol.config)  # the sampler is fixed when the objective is built
                predict = functools.partial(seeded_predict, pol, obs)
                with torch.no_grad():
                    fast, slow = with_path(predict, True), with_path(predict, False)
                    diff = float((fast() - slow()).abs().max())
                    t = interleaved({"matmul": fast, "native": slow}, reps)
                key = f"{sampler}{steps}"
                row[key] = {
                    **t,
                    "speedup_median": t["native"]["median_ms"] / t["matmul"]["median_ms"],
                    "max_abs_action_diff": diff,
                }
            row["unet_call"] = unet_call(pol, obs, with_path, args.repeats * 10)
            res["runs"].append(row)
            d = row[f"ddim{cfg.policy.num_inference_steps}"]
            print(f"{name:7s} threads {threads}  DDIM-{cfg.policy.num_inference_steps} matmul {d['matmul']['median_ms']:6.1f} ms "
                  f"(p10 {d['matmul']['p10_ms']:.1f})  native {d['native']['median_ms']:6.1f} ms  x{d['speedup_median']:.2f}  "
                  f"UNet call {row['unet_call']['matmul']['median_ms']:.2f} / {row['unet_call']['native']['median_ms']:.2f} ms  "
                  f"max |action diff| {d['max_abs_action_diff']:.1e}", flush=True)  # fmt: skip
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    print(f"wrote {out}")


def seeded_predict(pol, obs):
    return pol.predict_action(obs, torch.Generator().manual_seed(1))


def unet_call(pol, obs, with_path, repeats: int) -> dict[str, dict[str, float]]:
    """One denoising network call of DP's UNet (the twin's share is in Cal. DP's DDIM numbers)."""
    with torch.no_grad():
        cond = pol.obs_encoder(dict(obs, state=pol.normalizer.normalize("state", obs["state"].float())))
        cache = pol.unet.precompute_cond(cond)
        x = torch.randn(1, pol.config.horizon, pol.config.action_dim)
        t = torch.tensor(50)
        return interleaved(
            {p: with_path(lambda: pol.unet(x, t, cond, cache), p == "matmul") for p in ("matmul", "native")}, repeats
        )


if __name__ == "__main__":
    main()
