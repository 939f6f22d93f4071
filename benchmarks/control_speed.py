"""The 500 Hz control loop: anyview.sim.control.FastControl against robosuite's controller stack.

Per task, the same expert actions (seed 0, then seed 1 with noise on them) run through
``FreeViewEnv.simulate`` (one 10 Hz control step: 50 physics substeps and their torques) with the
fast path and with robosuite's own ``_pre_action``, in the same process, alternated repeat by
repeat so that a busy machine slows both alike. Also one whole ``step`` with a 64 px RGB-D
observation, what an evaluation or generation pays per frame. The two paths give the same bits
(tests/test_fast_control.py); this says what that costs. Writes JSON with medians and ratios.

    python benchmarks/control_speed.py --out docs/results/speed/control.json [--steps 40 --repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

import anyview  # noqa: F401  (headless GL before mujoco)

TASKS = ("pick_cube", "insert_stick", "classify_fruits")


def _actions(env, steps: int) -> list[tuple[int, list[np.ndarray]]]:
    """Recorded actions of seeds 0 and 1 (1 perturbed), so both paths replay the same commands."""
    out = []
    for seed in (0, 1):
        obs, _ = env.reset(seed)
        rng, acts = np.random.default_rng(seed), []
        for _ in range(steps):
            a = env.expert.act(obs)
            if seed:
                a = a + np.r_[rng.normal(0, 0.01, 3), rng.normal(0, 0.02, 4), rng.normal(0, 0.004, 2)]
            acts.append(a)
            obs, _, done, _, _ = env.step(a)
            if done:
                break
        out.append((seed, acts))
    return out


def _time(env, episodes, observe: bool) -> float:
    """Seconds per control step over the recorded episodes."""
    total, n = 0.0, 0
    for seed, acts in episodes:
        env.reset(seed)
        for a in acts:
            t0 = time.perf_counter()
            if observe:
                env.step(a)
            else:
                env.simulate(np.asarray(a, np.float64))
            total += time.perf_counter() - t0
            n += 1
    return total / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="JSON file to write")
    ap.add_argument("--steps", type=int, default=40, help="control steps per episode (2 episodes per task)")
    ap.add_argument("--repeats", type=int, default=3, help="alternated repeats of each path")
    ap.add_argument("--tasks", default=",".join(TASKS), help="comma-separated tasks")
    args = ap.parse_args()
    from anyview.sim.env import FreeViewEnv

    results = {}
    for task in args.tasks.split(","):
        env = FreeViewEnv(task, image_size=64)
        fast = env._control
        episodes = _actions(env, args.steps)  # also warms numba's JIT and the renderer
        row = {}
        for observe, key in ((False, "simulate"), (True, "step_rgbd64")):
            times = {"robosuite": [], "fast": []}
            for _ in range(args.repeats):
                for name in ("robosuite", "fast"):
                    env._control = fast if name == "fast" else None
                    times[name].append(_time(env, episodes, observe))
            env._control = fast
            med = {k: statistics.median(v) * 1e3 for k, v in times.items()}
            row[key] = {"robosuite_ms": round(med["robosuite"], 2), "fast_ms": round(med["fast"], 2),
                        "speedup": round(med["robosuite"] / med["fast"], 2)}  # fmt: skip
        row["steps_timed"] = sum(len(a) for _, a in episodes)
        results[task] = row
        print(task, json.dumps(row), flush=True)
    out = {"benchmark": "control_speed", "repeats": args.repeats, "cpu": platform.processor() or platform.machine(),
           "cores": os.cpu_count(), "results": results}  # fmt: skip
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print("wrote", args.out)


if __name__ == "__main__":
    main()
