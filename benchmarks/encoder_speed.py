"""Image-encoder throughput: forward+backward images/s on this CPU. Writes JSON.

    python benchmarks/encoder_speed.py [--threads 2] [--out FILE]

The cpu preset trains at >= 300 samples/s with 8 observation frames each, i.e. the small CNN
must do >= 2,400 images/s forward+backward *plus* the rest of the model; the ResNet rows show
why the paper preset needs a GPU.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import torch

from anyview.nn.encoders import RgbdEncoder, resnet18_gn, small_cnn

CASES = [  # name, factory, image size, batch, timed iterations
    ("small_cnn", small_cnn, 64, 512, 8),
    ("resnet18_gn", resnet18_gn, 96, 32, 4),
    ("resnet18_gn", resnet18_gn, 256, 8, 3),
]


def images_per_s(factory, size: int, batch: int, iters: int) -> dict:
    torch.manual_seed(0)
    enc = RgbdEncoder(factory())
    opt = torch.optim.AdamW(enc.parameters(), lr=1e-4)
    rgb = torch.randint(0, 256, (batch, 3, size, size), dtype=torch.uint8)
    depth = torch.rand(batch, 1, size, size) * 3.0
    times = []
    for i in range(iters + 1):  # the first step pays oneDNN's kernel selection
        t = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        enc(rgb, depth).square().mean().backward()
        opt.step()
        if i:
            times.append(time.perf_counter() - t)
    best, median = min(times), sorted(times)[len(times) // 2]
    return {"batch": batch, "size": size, "s_per_step_median": round(median, 4),
            "images_per_s_median": round(batch / median, 1), "images_per_s_best": round(batch / best, 1)}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's choice)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    report = {"torch": torch.__version__, "threads": torch.get_num_threads(), "cpus": os.cpu_count(), "results": []}
    for name, factory, size, batch, iters in CASES:
        row = {"encoder": name, **images_per_s(factory, size, batch, iters)}
        row["params"] = sum(p.numel() for p in factory().parameters())
        report["results"].append(row)
    small = report["results"][0]
    report["small_cnn_s_per_64x8_batch"] = round(512 / small["images_per_s_median"], 3)
    text = json.dumps(report, indent=1)
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
