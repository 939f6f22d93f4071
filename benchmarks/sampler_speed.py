"""Training-sampler throughput: batches/s of FreeViewDataset through a torch DataLoader.

    python benchmarks/sampler_speed.py --dataset D.zarr [--batch 64] [--seconds 10]

The sampler must deliver batches >= 5x faster than training consumes them. The cpu-preset
training step is not built yet (policies issue); its target is 300 samples/s on 2 cores, so
the bar used here is 1,500 samples/s. Writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import torch

import anyview  # noqa: F401

TRAIN_TARGET = 300.0  # samples/s of the cpu preset (policies issue)


def rate(ds, batch, workers, seconds):
    dl = torch.utils.data.DataLoader(ds, batch_size=batch, shuffle=True, num_workers=workers, drop_last=True,
                                     persistent_workers=workers > 0)  # fmt: skip
    n, t0, it = 0, None, iter(dl)
    while True:
        try:
            b = next(it)
        except StopIteration:
            it = iter(dl)
            b = next(it)
        if t0 is None:  # first batch pays worker start-up
            t0 = time.perf_counter()
            continue
        n += b["state"].shape[0]
        if time.perf_counter() - t0 > seconds:
            return n / (time.perf_counter() - t0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--out", default="outputs/bench/sampler_speed.json")
    args = ap.parse_args(argv)
    from anyview.data.dataset import FreeViewDataset

    t0 = time.perf_counter()
    ds = FreeViewDataset(args.dataset)
    load_s = time.perf_counter() - t0
    torch.set_num_threads(1)
    res = {"benchmark": "sampler_speed", "dataset": args.dataset, "samples": len(ds), "batch": args.batch,
           "cpus": os.cpu_count(), "load_s": load_s, "train_target_samples_per_s": TRAIN_TARGET, "rates": {}}  # fmt: skip
    for workers in (0, 2):
        r = rate(ds, args.batch, workers, args.seconds)
        res["rates"][f"workers={workers}"] = {"samples_per_s": r, "ratio_vs_training_target": r / TRAIN_TARGET}
        print(f"num_workers={workers}: {r:8.0f} samples/s  ({r / TRAIN_TARGET:.1f}x the 300 samples/s training target)")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
