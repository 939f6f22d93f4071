"""What a new environment costs before its first frame, and what a reset costs.

Two things measured in one process, each against its baseline in the same run:

  - the renderer: a new ``RgbdRenderer`` on a GL context of its own (``share_context=False``,
    what every renderer had before) against one on the thread's shared EGL context (the
    default), for each task in turn, in the order a gallery or a test run builds them;
  - a reset: ``env.reset`` alone (a policy's episode: the expert is planned only when asked for)
    against ``env.reset`` followed by ``env.expert`` (an expert's episode, and what every reset
    paid before the plan was made lazily).

  - a worker pool: a 2-worker evaluation of the random policy (2 episodes of pick_cube), its
    workers spawned (each imports torch, MuJoCo and robosuite; what they were before) against
    forked from the forkserver (``anyview.worker_processes``), the server's first pool and a
    later one.

Both renderers draw the same pixels (tests/test_env.py checks it bit for bit). Writes JSON.

    python benchmarks/env_startup.py --out docs/results/speed/env_startup.json [--resets 20]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

import anyview  # noqa: F401  (headless GL before mujoco)


def _pools() -> dict:
    """Seconds of a 2-worker, 2-episode evaluation: spawned workers, then the forkserver's first
    pool (the server imports the evaluator) and a second one (the server is up)."""
    import multiprocessing as mp
    import tempfile

    from anyview import worker_processes
    from anyview.evaluation import EvalConfig, evaluate

    def timed() -> float:
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory() as d:
            evaluate(EvalConfig("random", "pick_cube", episodes=2, workers=2), Path(d), progress=False)
        return time.perf_counter() - t0

    chosen = worker_processes.worker_context  # what worker_pool starts its pools with
    worker_processes.worker_context = lambda preload: mp.get_context("spawn")
    try:
        spawn_s = timed()
    finally:
        worker_processes.worker_context = chosen
    first_s, later_s = timed(), timed()
    print(f"2-worker evaluation: spawn {spawn_s:.1f} s, forkserver {first_s:.1f} s (first pool), {later_s:.1f} s (later)")
    return {"spawn_s": spawn_s, "forkserver_first_s": first_s, "forkserver_later_s": later_s,
            "speedup_first": spawn_s / first_s, "speedup_later": spawn_s / later_s}  # fmt: skip


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="JSON file to write")
    p.add_argument("--tasks", nargs="+", default=None, help="tasks to build (default: all)")
    p.add_argument("--image-size", type=int, default=64, help="renderer size in pixels")
    p.add_argument("--resets", type=int, default=20, help="resets timed per task and way")
    p.add_argument("--no-pools", dest="pools", action="store_false", help="skip the worker-pool timing")
    args = p.parse_args(argv)

    from anyview.sim.env import FreeViewEnv
    from anyview.sim.render import RgbdRenderer
    from anyview.sim.tasks import task_names

    tasks = args.tasks or task_names()
    size = args.image_size
    rows = []
    # A throwaway first renderer: the process's first GL context also pays llvmpipe's one-off
    # start (~0.5 s more), which neither way avoids.
    warm = FreeViewEnv(tasks[0], image_size=size, images=False)
    warm.reset(0)
    RgbdRenderer(warm.scene.model, size, size, share_context=False).close()
    for task in tasks:
        env = FreeViewEnv(task, image_size=size, images=False)
        env.reset(0)
        cam = env.scene.camera_id
        row = {"task": task}
        frames = {}
        for way, share in (("own_context", False), ("shared_context", True)):
            t0 = time.perf_counter()
            r = RgbdRenderer(env.scene.model, size, size, share_context=share)
            frames[way] = r.render(env.scene.data, cam)  # the first frame is part of the start
            row[f"renderer_{way}_s"] = time.perf_counter() - t0
            if share:
                keep = r  # the shared context lives while a renderer uses it, as in a real run
            else:
                r.close()
        row["same_pixels"] = bool(all(np.array_equal(a, b) for a, b in zip(frames["own_context"], frames["shared_context"])))
        keep.close()
        for way, ask in (("reset_s", False), ("reset_and_expert_s", True)):
            t0 = time.perf_counter()
            for seed in range(args.resets):
                env.reset(seed)
                if ask:
                    env.expert  # noqa: B018  (planned on first access)
            row[way] = (time.perf_counter() - t0) / args.resets
        row["renderer_speedup"] = row["renderer_own_context_s"] / row["renderer_shared_context_s"]
        row["reset_speedup"] = row["reset_and_expert_s"] / row["reset_s"]
        env.close()
        rows.append(row)
        print(f"{task:18s} renderer own {row['renderer_own_context_s']:.2f} s, shared {row['renderer_shared_context_s']:.2f} s"
              f" (x{row['renderer_speedup']:.2f}); reset {1000 * row['reset_s']:.0f} ms, with the expert"
              f" {1000 * row['reset_and_expert_s']:.0f} ms (x{row['reset_speedup']:.2f})")
    warm.close()
    pools = _pools() if args.pools else None
    out = {
        "benchmark": "env_startup",
        "host": {"machine": platform.machine(), "processor": platform.processor(), "python": platform.python_version()},
        "image_size": size,
        "resets_per_task": args.resets,
        "tasks": rows,
        "total_renderer_own_context_s": sum(r["renderer_own_context_s"] for r in rows),
        "total_renderer_shared_context_s": sum(r["renderer_shared_context_s"] for r in rows),
        "all_same_pixels": all(r["same_pixels"] for r in rows),
        "eval_pool": pools,
    }
    out["renderer_speedup_total"] = out["total_renderer_own_context_s"] / out["total_renderer_shared_context_s"]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(f"renderers: x{out['renderer_speedup_total']:.2f} in all; same pixels: {out['all_same_pixels']}; wrote {args.out}")
    return out


if __name__ == "__main__":  # (the guard also keeps spawned workers from running it)
    main()
