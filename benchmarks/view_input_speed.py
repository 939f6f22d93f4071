"""pm_dp's frame encoder with each view input: forward+backward+AdamW frames/s. Writes JSON.

    python benchmarks/view_input_speed.py [--threads 2] [--rounds 5] [--out docs/results/speed/view_input.json]

Issue 35 asks that a view-normalising input run at the cpu recipe's speed. This times the one
part of a training step the input changes, pm_dp's per-frame encoder (lifting, the view, the
crop, the small CNN and its keypoints, backward and AdamW), at the cpu recipe's 128 frames per
step (batch 64, 2 images each), for ``camera`` at 64 px (the cpu recipe as it is; the baseline)
and the workspace and top-down views from 64 px and from 128 px frames, each fed to the network
at 64 px (``pm_view_size``) and cropped to 56, and the top-down view as the training loop's
view cache hands it to the step (drawn once, outside the timed step). Variants alternate round by round, so a host
whose speed drifts slows all alike; the report is each one's median over rounds and its ratio
to the baseline. The rest of a step (the UNet, the sampler) does not depend on the view.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from anyview.policies.pm_dp.configuration import PointMapDiffusionConfig, PointMapSettings
from anyview.policies.pm_dp.modeling import make_point_map_encoder
from anyview.sim.camera import Camera

LO, HI = [0.3, -0.3, -0.112], [0.8, 0.3, 0.25]  # pick_cube's workspace
VARIANTS = (  # name, source side, extra settings
    ("camera 64", 64, {}),
    ("workspace 64", 64, {"pm_view": "workspace"}),
    ("workspace 128->64", 128, {"pm_view": "workspace", "pm_view_size": 64}),
    ("top_down 64", 64, {"pm_view": "top_down"}),
    ("top_down 128->64", 128, {"pm_view": "top_down", "pm_view_size": 64}),
    # The training loop's view cache (TrainConfig.view_cache): the views drawn once, outside the step.
    ("top_down 128->64 cached", 128, {"pm_view": "top_down", "pm_view_size": 64, "cached": True}),
)


def _frames(n: int, size: int) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(0)
    rng = np.random.default_rng(0)
    cams = [Camera(np.array([1.3, 0.0, 0.7]) + rng.uniform(-0.3, 0.3, 3), np.array([0.55, 0.0, 0.0]), 27.0, size, size)
            for _ in range(n)]  # fmt: skip
    intr = torch.tensor(np.stack([c.intrinsics for c in cams]), dtype=torch.float32)
    calib = torch.tensor(np.stack([c.calib for c in cams]), dtype=torch.float32)
    rgb = torch.randint(0, 256, (n, 3, size, size), generator=g, dtype=torch.uint8)
    depth = 1.2 + torch.rand(n, 1, size, size, generator=g) * 0.6
    return rgb, depth, intr, calib


def _encoder(size: int, extra: dict):
    torch.manual_seed(0)
    cfg = PointMapDiffusionConfig(image_size=size, encoder="small_cnn", encoder_dim=128, crop=56,
                                  extra={"pm_box_lo": LO, "pm_box_hi": HI, **extra})  # fmt: skip
    enc = make_point_map_encoder(cfg, PointMapSettings.from_config(cfg)).frame_encoder.train()
    return enc, torch.optim.AdamW(enc.parameters(), lr=1e-4)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=2, help="torch threads (default: 2, the cpu recipe's)")
    ap.add_argument("--frames", type=int, default=128, help="frames per step (default: 128, batch 64 x 2 images)")
    ap.add_argument("--iters", type=int, default=5, help="timed steps per variant per round (default: 5)")
    ap.add_argument("--rounds", type=int, default=5, help="rounds, the variants alternating (default: 5)")
    ap.add_argument("--out", type=Path, default=Path("docs/results/speed/view_input.json"), help="JSON report")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    setups = {}
    for name, size, extra in VARIANTS:
        extra = dict(extra)
        cached = extra.pop("cached", False)
        (enc, opt), frames = _encoder(size, extra), _frames(a.frames, size)
        view = enc.frame_view(*frames) if cached else None
        setups[name] = (enc, opt, frames, view)
    times: dict[str, list[float]] = {name: [] for name in setups}
    for r in range(a.rounds + 1):  # round 0 warms oneDNN's kernel choice and is dropped
        for name, (enc, opt, frames, view) in setups.items():
            t = time.perf_counter()
            for _ in range(a.iters):
                opt.zero_grad(set_to_none=True)
                enc(*frames, view=view).square().mean().backward()
                opt.step()
            if r:
                times[name].append((time.perf_counter() - t) / a.iters)
    base = float(np.median(times[VARIANTS[0][0]]))
    rows = [{"variant": name, "seconds_per_step": float(np.median(ts)), "frames_per_s": a.frames / float(np.median(ts)),
             "ratio_to_camera_64": float(np.median(ts)) / base, "rounds": ts} for name, ts in times.items()]  # fmt: skip
    report = {"what": "pm_dp frame encoder forward+backward+AdamW, 128 frames per step", "threads": a.threads,
              "frames_per_step": a.frames, "cpu": os.uname().machine, "rows": rows}  # fmt: skip
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(report, indent=2) + "\n")
    for row in rows:
        print(f"{row['variant']:>25}: {row['seconds_per_step'] * 1000:6.1f} ms/step  x{row['ratio_to_camera_64']:.2f}")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
