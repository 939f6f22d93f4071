"""Markerless self-calibration, measured (issue 34): how close `anyview calibrate --markerless` gets
to the true camera on rendered episodes of each task's `default` view space.

    python benchmarks/markerless.py --out docs/results/markerless/markerless.json            # 100 cameras x 8 tasks
    python benchmarks/markerless.py --tasks pick_cube --episodes 20 --out /tmp/mk.json      # a quick look
    python benchmarks/markerless.py --routine 5 --out docs/results/markerless/routine.json  # eval --self-routine's fits

For each task it generates (or reuses) a store of ``--episodes`` expert episodes from the test
seeds (``--seed``, default 200000: nothing was tuned on them) with `anyview generate`'s own code,
one worker, and fits every episode from ``--frames`` frames spread over it, starting from the
coarse search (nothing trained, no true pose). Reported per task and over all tasks:

- task-space error: the mean distance between the task's workspace box corners and centre
  (``anyview.sim.tasks.TASKS[task].workspace``) mapped into the camera through the true and the
  estimated ``T_cam_from_base``, median and 95th percentile in mm;
- rotation error (degrees), median and 95th percentile; the camera centre's error (mm);
- seconds per episode: process CPU time of the fit (one core; the mesh model is built once per
  process and not counted) and wall time;
- misses: episodes the fit refused (robot not in view, no convergence), with their one-line reason;
  a chosen frame that does not show the robot is left out as the command leaves it out
  (``frames_skipped``), the episode fitted from the others.
  Percentiles are over the fitted episodes; ``p95_with_misses`` counts a miss as an infinite error.

With ``--routine K`` the frames are instead those of the calibration routine that
``anyview eval --calib self --self-routine K`` shows before each episode (no store is made).

The JSON is rewritten after every task, so an interrupted run keeps what it measured; rerunning
with the same arguments skips the tasks already in it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from anyview import geometry as geo
from anyview.data.generate import generate
from anyview.data.store import open_store
from anyview.markerless import MarkerlessConfig, MarkerlessError, RobotMesh, fit_episode, store_frames
from anyview.sim.tasks import TASKS

# Cheapest first: if the run must stop early, the most tasks are done.
TASK_ORDER = ["pick_cube", "strike_ball", "push_stick", "pull_drawer", "plan_path", "insert_stick", "arrange_bottle", "classify_fruits"]


def _pct(x: list[float], q: float) -> float | None:
    # "higher": with misses counted as infinite, a percentile past the fitted ones is inf, not the
    # NaN that interpolating towards inf gives.
    return float(np.percentile(x, q, method="higher" if np.isinf(x).any() else "linear")) if len(x) else None


def summarise(rows: list[dict]) -> dict:
    ok = [r for r in rows if r.get("error") is None]
    ts = [r["task_space_mm"] for r in ok]
    rot = [r["rotation_deg"] for r in ok]
    with_miss = ts + [float("inf")] * (len(rows) - len(ok))
    return {
        "episodes": len(rows),
        "fitted": len(ok),
        "misses": len(rows) - len(ok),
        "task_space_mm": {
            "median": _pct(ts, 50), "p95": _pct(ts, 95), "max": max(ts) if ts else None,
            "p95_with_misses": _pct(with_miss, 95) if rows else None,
        },
        "rotation_deg": {"median": _pct(rot, 50), "p95": _pct(rot, 95), "max": max(rot) if rot else None},
        "centre_mm": {"median": _pct([r["centre_mm"] for r in ok], 50), "p95": _pct([r["centre_mm"] for r in ok], 95)},
        "residual_mm": {"median": _pct([r["residual_mm"] for r in ok], 50)},
        "cpu_s": {"mean": float(np.mean([r["cpu_s"] for r in ok])) if ok else None, "max": max((r["cpu_s"] for r in ok), default=None)},
        "wall_s": {"mean": float(np.mean([r["wall_s"] for r in ok])) if ok else None},
        "within_targets": {  # the issue's: median <= 5 mm and 0.5 deg, p95 <= 15 mm and 1.5 deg, < 2 s
            "median": bool(ts) and _pct(ts, 50) <= 5 and _pct(rot, 50) <= 0.5,
            "p95": bool(ts) and _pct(with_miss, 95) <= 15 and _pct(rot, 95) <= 1.5,
            "speed": bool(ok) and float(np.mean([r["cpu_s"] for r in ok])) < 2.0,
        },
    }


def _fit_row(row: dict, frames, intr, truth: np.ndarray, pts: np.ndarray, robot: RobotMesh, cfg: MarkerlessConfig) -> dict:
    """``row`` with the fit's errors against ``truth`` (or its one-line refusal in ``error``)."""
    try:
        r, skipped = fit_episode(frames, intr, robot, cfg)  # as `anyview calibrate --markerless` does
    except MarkerlessError as err:
        row["error"] = str(err)
        return row
    est = r.extrinsics
    row.update(
        task_space_mm=1000 * geo.task_space_error(est, truth, pts),
        rotation_deg=geo.rotation_angle_deg(est, truth),
        centre_mm=1000 * float(np.linalg.norm(geo.pose_inv(est)[:3, 3] - geo.pose_inv(truth)[:3, 3])),
        residual_mm=r.residual_mm, inlier_fraction=r.inlier_fraction, cpu_s=r.cpu_s, wall_s=r.wall_s,
        hypothesis=r.hypothesis, points=r.points, calib=r.calib, frames_used=r.frames, frames_skipped=skipped,
    )  # fmt: skip
    return row


def _episodes(task: str, args, n: int, meta: dict):
    """(row, frames, intrinsics, true T_cam_from_base) per camera: from a store of expert episodes
    (``--frames`` spread over each; ``meta`` gets the store and its generation time), or, with
    ``--routine K``, from the K poses of the calibration routine shown before each episode (no
    store: the env's reset and the routine's renders)."""
    if args.routine:
        from anyview.markerless import Frame
        from anyview.sim.calibration_routine import routine_frames
        from anyview.sim.env import FreeViewEnv

        with FreeViewEnv(task, image_size=args.image_size, view_space=args.view_space) as env:
            for e in range(n):
                obs, _ = env.reset(args.seed + e)
                shown = routine_frames(env, args.routine)
                frames = [Frame(f.depth, f.joints, i) for i, f in enumerate(shown)]
                row = {"episode": e, "seed": args.seed + e, "error": None, "poses": len(shown)}
                yield row, frames, obs["intrinsics"], np.asarray(obs["extrinsics"], np.float64)
        return
    store = Path(args.stores) / f"{task}-{args.view_space}-s{args.seed}-n{n}-{args.image_size}px.zarr"
    t0 = time.time()
    if not store.exists():
        generate(task, n, store, image_size=args.image_size, workers=1, seed=args.seed,
                 view_space=args.view_space, progress=not args.quiet)  # fmt: skip
    meta.update(store=str(store), generate_s=time.time() - t0)
    root = open_store(store)
    for e in range(int(root["meta/episode_ends"].shape[0])):
        frames, intr, _ = store_frames(root, e, args.frames, store)
        row = {"episode": e, "seed": int(root["meta/seed"][e]), "error": None}
        yield row, frames, intr, np.asarray(root["meta/extrinsics"][e], np.float64)


def run_task(task: str, args, robot: RobotMesh, cfg: MarkerlessConfig) -> dict:
    n = args.per_task.get(task, args.episodes)
    box = TASKS[task].workspace
    pts = np.vstack([box.corners(), box.center])
    rows, meta = [], {}
    t0 = time.time()
    for row, frames, intr, truth in _episodes(task, args, n, meta):
        rows.append(_fit_row(row, frames, intr, truth, pts, robot, cfg))
        if not args.quiet:
            msg = row["error"] or f"{row['task_space_mm']:.2f} mm {row['rotation_deg']:.3f} deg {row['cpu_s']:.2f} s"
            print(f"{task} ep {row['episode']}: {msg}", flush=True)
    return {"source": f"routine of {args.routine} poses" if args.routine else "expert episodes' frames", **meta,
            "wall_s": time.time() - t0, "summary": summarise(rows), "per_episode": rows}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", default=",".join(TASK_ORDER), help="comma-separated tasks (default: the eight paper tasks)")
    p.add_argument("--episodes", type=int, default=100, help="cameras (episodes) per task (default: 100)")
    p.add_argument("--episodes-of", default="", help="other counts for some tasks, e.g. push_stick=20,strike_ball=20")
    p.add_argument("--frames", type=int, default=4, help="frames per episode the fit uses (default: 4)")
    p.add_argument("--routine", type=int, default=0, metavar="POSES", help="fit the frames of the calibration routine "
                   "of this many poses (anyview eval --self-routine) instead of the expert episodes' (default: 0)")  # fmt: skip
    p.add_argument("--seed", type=int, default=200_000, help="first scene seed of the stores (default: 200000, test seeds)")
    p.add_argument("--view-space", default="default")
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--stores", default="outputs/markerless_stores", help="where the stores are made or found")
    p.add_argument("--out", required=True, help="the JSON report")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    args.per_task = {k.strip(): int(v) for k, v in (kv.split("=") for kv in args.episodes_of.split(",") if kv.strip())}
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        print(f"markerless benchmark: unknown task {unknown[0]!r}", file=sys.stderr)
        return 2
    out = Path(args.out)
    report = json.loads(out.read_text()) if out.exists() else {}
    same = {k: report.get("settings", {}).get(k) for k in ("episodes", "frames", "seed", "view_space", "image_size", "routine")}
    settings = {"episodes": args.episodes, "frames": args.frames, "seed": args.seed, "view_space": args.view_space,
                "image_size": args.image_size, "routine": args.routine}  # fmt: skip
    same["episodes_of"] = report.get("settings", {}).get("episodes_of", {})
    settings["episodes_of"] = args.per_task
    if same != settings:
        report = {}
    cfg = MarkerlessConfig()
    t0 = time.process_time()
    robot = RobotMesh.panda(cfg.spacing)
    report.update(
        settings=settings, config={k: v for k, v in vars(cfg).items()}, mesh_points=len(robot.local_points),
        mesh_build_cpu_s=time.process_time() - t0, machine={"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
        "note": "fits run one at a time in one process (one core)"},
    )  # fmt: skip
    report.setdefault("tasks", {})
    for task in tasks:
        if task in report["tasks"]:
            continue
        report["tasks"][task] = run_task(task, args, robot, cfg)
        rows = [r for t in report["tasks"].values() for r in t["per_episode"]]
        report["overall"] = summarise(rows)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(json.dumps(report, indent=1) + "\n")
        tmp.replace(out)
        s = report["tasks"][task]["summary"]
        print(f"{task}: {s['fitted']}/{s['episodes']} fitted, task-space {s['task_space_mm']['median']} mm median, "
              f"{s['task_space_mm']['p95']} p95; rotation {s['rotation_deg']['median']} deg median; "
              f"{s['cpu_s']['mean']} s CPU/episode", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
