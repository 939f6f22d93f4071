"""Start-up costs that every process pays before its first step, new against old in one run.

  - a diffusion policy's process: ``import torch`` and build the DDPM/DDIM objective, with our
    schedules (anyview.nn.noise_schedules) against diffusers' (which imports torch._dynamo);
  - an environment that never renders (``images=False``: experts, task checks, the
    generator's probe): FreeViewEnv now makes its renderer on first use; the old cost is the
    same env with the renderer made at once.

Each is measured in a fresh interpreter per repetition (imports are cached within one), the
two variants interleaved so that a busy machine slows both alike. Writes JSON with the
medians and their ratios (old / new).

    python benchmarks/startup.py --out outputs/bench/startup.json [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
from pathlib import Path

CASES = {
    "policy_process": {
        "new": "from anyview.policies.objectives import DiffusionObjective\nDiffusionObjective(100, 10, 'ddim')",
        "old": (
            "import torch\nfrom diffusers import DDIMScheduler, DDPMScheduler\n"
            "c = dict(num_train_timesteps=100, beta_schedule='squaredcos_cap_v2', clip_sample=True, prediction_type='epsilon')\n"
            "DDPMScheduler(**c); DDIMScheduler(**c, set_alpha_to_one=True, steps_offset=0)"
        ),
    },
    "env_without_images": {
        "new": "from anyview.sim.env import FreeViewEnv\nFreeViewEnv('pick_cube', image_size=96, images=False)",
        "old": "from anyview.sim.env import FreeViewEnv\nFreeViewEnv('pick_cube', image_size=96, images=False).renderer",
    },
}

TIMED = "import time\nt0 = time.perf_counter()\n{code}\nprint(time.perf_counter() - t0)\n"


def once(code: str) -> float:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    r = subprocess.run([sys.executable, "-c", TIMED.format(code=code)], capture_output=True, text=True, env=env, check=False)
    if r.returncode:
        raise SystemExit(f"benchmark case failed:\n{code}\n{r.stderr[-2000:]}")
    return float(r.stdout.strip().splitlines()[-1])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="outputs/bench/startup.json", help="JSON file to write")
    ap.add_argument("--repeats", type=int, default=5, help="fresh interpreters per variant (default: 5)")
    a = ap.parse_args(argv)
    results = {}
    for name, variants in CASES.items():
        times = {"new": [], "old": []}
        for _ in range(a.repeats):
            for v in ("old", "new"):
                times[v].append(once(variants[v]))
        med = {v: statistics.median(t) for v, t in times.items()}
        results[name] = {"median_s": med, "times_s": times, "ratio_old_over_new": med["old"] / med["new"],
                         "saved_s": med["old"] - med["new"]}  # fmt: skip
        print(f"{name}: old {med['old']:.2f} s, new {med['new']:.2f} s, x{med['old'] / med['new']:.2f}", flush=True)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    info = {"machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count()},
            "repeats": a.repeats, "cases": results}  # fmt: skip
    out.write_text(json.dumps(info, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
