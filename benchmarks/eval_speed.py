"""Evaluation throughput: closed-loop episodes per minute with 1 and 2 workers, side by side.

    python benchmarks/eval_speed.py [--checkpoint RUN] [--task pick_cube] [--episodes 20]

Without --checkpoint only the scripted expert runs (simulation + rendering cost of the loop);
with one, the trained policy too (adds its inference every --n-action-steps steps). Writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import anyview  # noqa: F401


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", help="a trained run or checkpoint (default: the expert only)")
    ap.add_argument("--task", default="pick_cube")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=200_000)
    ap.add_argument("--workers", default="1,2", help="worker counts to compare")
    ap.add_argument("--out", default="outputs/bench/eval_speed.json")
    args = ap.parse_args(argv)
    from anyview.evaluation import EvalConfig, evaluate

    agents = ["expert"] + ([args.checkpoint] if args.checkpoint else [])
    res = {"benchmark": "eval_speed", "task": args.task, "episodes": args.episodes, "cpus": os.cpu_count(), "runs": []}
    for agent in agents:
        base = None
        for w in [int(x) for x in args.workers.split(",")]:
            with tempfile.TemporaryDirectory() as d:
                info = evaluate(EvalConfig(agent, args.task, episodes=args.episodes, seed=args.seed, workers=w), d, progress=False)
            a = info["aggregated"]
            steps = sum(r["steps"] for r in info["per_episode"])
            row = {"agent": info["policy"], "workers": w, "episodes_per_min": a["episodes_per_min"], "eval_s": a["eval_s"],
                   "control_steps_per_s": steps / a["eval_s"], "pc_success": a["pc_success"], "mean_steps": steps / a["n_episodes"]}  # fmt: skip
            base = base or row["episodes_per_min"]
            row["speedup_vs_first"] = row["episodes_per_min"] / base
            res["runs"].append(row)
            print(json.dumps(row))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
