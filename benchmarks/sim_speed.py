"""Simulator speed: control steps/s of FreeViewEnv with RGB-D rendering.

Measures, per image size (64, 96, 128 px):
  - physics only (one 10 Hz control step of the OSC controller, no picture),
  - rendering only (one RGB-D frame of the free camera),
  - full steps (physics + RGB-D observation) in one process, and in N processes at once,
and, at 96 px, the render settings one could choose (MSAA, reflections, shadows), with
robosuite's own camera observation (``use_camera_obs``, same size, depth on) run side by
side as the baseline. Writes JSON.

    python benchmarks/sim_speed.py --out outputs/bench/sim_speed.json [--steps 150]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

import anyview  # noqa: F401  (headless GL before mujoco)


def _env(size, settings=None, mesh_max_faces=2000):
    from anyview.sim.env import FreeViewEnv

    return FreeViewEnv("lift_cube", image_size=size, render=settings, mesh_max_faces=mesh_max_faces)


def _run_steps(env, steps, render=True, seed=0):
    """Expert actions, new episode when one ends; returns seconds for ``steps`` steps."""
    obs, _ = env.reset(seed)
    elapsed = 0.0
    for i in range(steps):
        a = env.expert.act(obs)
        t0 = time.perf_counter()
        if render:
            obs, _, term, trunc, _ = env.step(a)
        else:  # the physics of a step without the observation
            env.simulate(np.asarray(a, dtype=np.float64))
            obs = {"state": env.state()}
            term = trunc = env.t >= env.max_steps
        elapsed += time.perf_counter() - t0
        if term or trunc:
            seed += 1
            obs, _ = env.reset(seed)
    return elapsed


def _render_rate(env, frames):
    env.reset(0)
    t0 = time.perf_counter()
    for _ in range(frames):
        env.renderer.render(env.scene.data, env.scene.camera_id)
    return frames / (time.perf_counter() - t0)


def _worker(size, steps, barrier, queue, lp_threads):
    if lp_threads:
        os.environ["LP_NUM_THREADS"] = str(lp_threads)
    env = _env(size)
    _run_steps(env, 10)  # warm-up: numba JIT in robosuite's controller, GL shader compile
    barrier.wait()
    t0 = time.perf_counter()
    _run_steps(env, steps)
    queue.put(steps / (time.perf_counter() - t0))


def parallel_rate(size, steps, procs, lp_threads=None):
    ctx = mp.get_context("spawn")
    barrier, queue = ctx.Barrier(procs), ctx.Queue()
    ps = [ctx.Process(target=_worker, args=(size, steps, barrier, queue, lp_threads)) for _ in range(procs)]
    for p in ps:
        p.start()
    rates = [queue.get(timeout=600) for _ in ps]
    for p in ps:
        p.join()
    return {"per_process": float(np.mean(rates)), "min_process": float(np.min(rates)), "aggregate": float(np.sum(rates))}


def robosuite_baseline(size, steps):
    """robosuite's stock Lift with its own RGB-D camera observation: what a user gets without us."""
    from anyview.sim.scene import osc_absolute_config, robosuite

    env = robosuite.make(
        "Lift", robots="Panda", controller_configs=osc_absolute_config(), has_renderer=False,
        has_offscreen_renderer=True, use_camera_obs=True, camera_names="agentview",
        camera_heights=size, camera_widths=size, camera_depths=True, control_freq=10, hard_reset=False,
    )  # fmt: skip
    obs = env.reset()
    hold = np.concatenate([obs["robot0_eef_pos"], [np.pi, 0, 0], [-1]])
    for _ in range(10):
        env.step(hold)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(hold)
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return rate


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="outputs/bench/sim_speed.json", help="JSON output path")
    ap.add_argument("--steps", type=int, default=150, help="timed control steps per measurement (default: 150)")
    ap.add_argument("--sizes", default="64,96,128", help="comma-separated image sizes (default: 64,96,128)")
    ap.add_argument("--procs", type=int, default=2, help="processes for the parallel measurement (default: 2)")
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]

    import mujoco

    from anyview.sim.render import RenderSettings

    result = {
        "benchmark": "sim_speed",
        "task": "lift_cube",
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": sys.version.split()[0],
                    "mujoco": mujoco.__version__, "MUJOCO_GL": os.environ.get("MUJOCO_GL")},  # fmt: skip
        "steps": args.steps,
        "target": "≥ 20 control steps/s per process at 96 px",
        "sizes": {},
    }
    for size in sizes:
        env = _env(size)
        _run_steps(env, 10)
        physics = args.steps / _run_steps(env, args.steps, render=False)
        render = _render_rate(env, args.steps)
        full = args.steps / _run_steps(env, args.steps)
        env.close()
        par = parallel_rate(size, args.steps, args.procs)
        par1 = parallel_rate(size, args.steps, args.procs, lp_threads=1)
        row = {
            "physics_steps_per_s": physics,
            "rgbd_frames_per_s": render,
            "steps_per_s_1proc": full,
            f"steps_per_s_{args.procs}proc": par,
            f"steps_per_s_{args.procs}proc_LP_NUM_THREADS=1": par1,
        }
        result["sizes"][size] = row
        print(f"{size:4d}px  physics {physics:6.1f}/s  render {render:6.1f}/s  step {full:5.1f}/s  "
              f"{args.procs}proc {par['per_process']:5.1f}/s each ({par['aggregate']:5.1f} total)  "
              f"LP1 {par1['per_process']:5.1f}/s each", flush=True)  # fmt: skip

    variants = {
        "default (no shadows, no reflections, no MSAA)": RenderSettings(),
        "default, robosuite's full meshes (no decimation)": (RenderSettings(), None),
        "msaa4": RenderSettings(msaa_samples=4),
        "reflections": RenderSettings(reflections=True),
        "shadows": RenderSettings(shadows=True),
        "shadows+reflections+msaa4 (robosuite look, lit)": RenderSettings(shadows=True, reflections=True, msaa_samples=4),
    }
    result["render_settings_96px"] = {}
    for name, settings in variants.items():
        settings, faces = settings if isinstance(settings, tuple) else (settings, 2000)
        env = _env(96, settings, faces)
        _run_steps(env, 10)
        row = {"rgbd_frames_per_s": _render_rate(env, args.steps), "steps_per_s_1proc": args.steps / _run_steps(env, args.steps)}
        env.close()
        result["render_settings_96px"][name] = row
        print(f"96px {name:50s} render {row['rgbd_frames_per_s']:6.1f}/s  step {row['steps_per_s_1proc']:5.1f}/s", flush=True)

    base = robosuite_baseline(96, args.steps)
    ours = result["sizes"].get(96, {}).get("steps_per_s_1proc")
    result["baseline_robosuite_camera_obs_96px"] = {"steps_per_s_1proc": base}
    if ours:
        result["ratio_vs_robosuite_96px"] = ours / base
    print(f"baseline robosuite Lift + agentview RGB-D 96px: {base:5.1f} steps/s" + (f"  (ours {ours / base:.2f}x)" if ours else ""))

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
