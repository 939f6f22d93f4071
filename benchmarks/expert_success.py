"""Scripted-expert success: closed-loop episodes of each task's expert over many seeds.

    python benchmarks/expert_success.py --seeds 100 [--tasks pick_cube,pull_drawer] [--workers 2]

Writes JSON (per task: successes, episodes, mean episode length, failed seeds) and prints a
markdown table. Episodes run without rendering (the expert reads the scene, not the image).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

import anyview  # noqa: F401


def run_seeds(task: str, seeds: list[int]) -> list[dict]:
    from anyview import geometry as geo
    from anyview.sim.env import FreeViewEnv

    env = FreeViewEnv(task, image_size=96, images=False)
    out = []
    for seed in seeds:
        obs, info = env.reset(seed)
        # framing: every key point (gripper, task objects) projects inside the 96 px image
        pts = np.array([kp.position for kp in env.task.key_points(env.scene).values()])
        uv, z = geo.project_base_points(pts, obs["extrinsics"], obs["intrinsics"])
        framed = bool(np.all((z > 0) & (uv >= 0).all(axis=1) & (uv <= 95).all(axis=1)))
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(env.expert.act(obs))
            done = term or trunc
        out.append({"task": task, "seed": seed, "success": bool(info["success"]), "failure": bool(info["failure"]), "steps": info["t"], "framed": framed})
    env.close()
    return out


def _job(args):
    return run_seeds(*args)


def main(argv=None):
    from anyview.sim.tasks import task_names

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", default="all", help="comma-separated task names, or all (default)")
    ap.add_argument("--seeds", type=int, default=100, help="episodes per task, seeds 0..N-1 (default: 100)")
    ap.add_argument("--first-seed", type=int, default=0, help="first seed (default: 0)")
    ap.add_argument("--workers", type=int, default=2, help="processes (default: 2)")
    ap.add_argument("--chunk", type=int, default=10, help="seeds per job (default: 10)")
    ap.add_argument("--out", default="outputs/bench/expert_success.json", help="JSON output path")
    args = ap.parse_args(argv)
    tasks = [t for t in task_names() if t != "lift_cube"] if args.tasks == "all" else args.tasks.split(",")
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    jobs = [(t, seeds[i : i + args.chunk]) for t in tasks for i in range(0, len(seeds), args.chunk)]
    t0 = time.time()
    rows = []
    with mp.get_context("spawn").Pool(args.workers) as pool, tqdm(total=len(tasks) * len(seeds), unit="ep", desc="expert") as bar:
        for res in pool.imap_unordered(_job, jobs):
            rows += res
            bar.update(len(res))
            bar.set_postfix(success=f"{np.mean([r['success'] for r in rows]):.2f}")
    summary = {}
    for t in tasks:
        rs = sorted((r for r in rows if r["task"] == t), key=lambda r: r["seed"])
        summary[t] = {
            "episodes": len(rs),
            "successes": sum(r["success"] for r in rs),
            "success_rate": float(np.mean([r["success"] for r in rs])),
            "mean_steps": float(np.mean([r["steps"] for r in rs])),
            "mean_steps_success": float(np.mean([r["steps"] for r in rs if r["success"]])) if any(r["success"] for r in rs) else None,
            "failed_seeds": [r["seed"] for r in rs if not r["success"]],
            "framed_rate_default_view": float(np.mean([r["framed"] for r in rs])),
        }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"benchmark": "expert_success", "seeds": seeds[:1] + seeds[-1:], "wall_s": time.time() - t0, "tasks": summary}, indent=2))
    print("\n| task | expert success | episodes | mean length (steps) | all in frame (default view) | failed seeds |")
    print("|---|---|---|---|---|---|")
    for t, s in summary.items():
        print(f"| {t} | {100 * s['success_rate']:.0f}% | {s['episodes']} | {s['mean_steps']:.1f} | "
              f"{100 * s['framed_rate_default_view']:.0f}% | {s['failed_seeds'][:10]} |")  # fmt: skip
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
