"""Offline probes of trained policies (anyview.evaluation.probes): image swap, grasp-step
error, a linear probe of the cube position from the frozen image features, keypoint spread.

    python benchmarks/probes.py RUN_OR_CKPT [RUN_OR_CKPT ...] [--out F.json]

A policy that works must lose accuracy when its images are swapped between episodes
(swap_ratio_median >> 1) and its image features must localise the cube (linear probe error
well under predict_mean_mm). Minutes on 2 cores; no rollouts.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch


def main(argv=None) -> None:
    from anyview.evaluation.probes import probe

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoints", nargs="+", help="run folders or checkpoints of `anyview train`")
    ap.add_argument("--seed", type=int, default=0, help="sampling-noise seed, the same for every probe (default: 0)")
    ap.add_argument("--threads", type=int, default=2, help="torch threads (default: 2)")
    ap.add_argument("--out", default="outputs/bench/probes.json", help="JSON output (default: outputs/bench/probes.json)")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    rows = []
    for c in a.checkpoints:
        r = probe(c, seed=a.seed)
        print(json.dumps(r), flush=True)
        rows.append(r)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps({"benchmark": "probes", "runs": rows}, indent=1))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
