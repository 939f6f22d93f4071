"""Held-out error of a calibration estimator (issue 10): camera-centre error in mm, rotation error
in degrees and the RMS per-component error of the 7-vector (comparable with `--calib-noise`
sigma), from the first frame alone and averaged over each episode's frames.

    python benchmarks/calib_estimator.py --run RUN --dataset STORE [--extra-dataset STORE2] --out F.json

``--dataset``: the estimator's training store, scored on the run's validation episodes (held-out
viewpoints). ``--extra-dataset``: another store whose every episode is held out (e.g. the policy's).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="a calib_est run folder")
    p.add_argument("--dataset", required=True, help="its training store (scored on the run's validation episodes)")
    p.add_argument("--extra-dataset", help="a store none of whose episodes it trained on (all of them are scored)")
    p.add_argument("--out", required=True, help="JSON output")
    args = p.parse_args()
    torch.set_num_threads(1)
    from anyview.data.store import open_store
    from anyview.evaluation.calib_est import held_out_errors

    t0 = time.perf_counter()
    out = {"validation": held_out_errors(args.run, args.dataset)}
    if args.extra_dataset:
        n = int(open_store(args.extra_dataset)["meta/episode_ends"].shape[0])
        out["extra"] = held_out_errors(args.run, args.extra_dataset, episodes=list(range(n)))
    out["seconds"] = time.perf_counter() - t0
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    for k in ("validation", "extra"):
        if k in out:
            s = out[k]["summary"]
            print(
                f"{k} ({len(out[k]['episodes'])} episodes): first frame {s['first_frame_centre_mm_median']:.0f} mm / "
                f"{s['first_frame_rot_deg_median']:.1f} deg, episode mean {s['episode_mean_centre_mm_median']:.0f} mm / "
                f"{s['episode_mean_rot_deg_median']:.1f} deg (medians); rms component {s['episode_mean_rms_component_median']:.3f}"
            )


if __name__ == "__main__":
    main()
