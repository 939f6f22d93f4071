"""The diagnostic ladder (issue "Policies that actually work"): one command per rung, each the
real `anyview generate / train / eval` commands a user would type, resumable, its results
published with their eval_info.json files.

    python benchmarks/ladder.py --task pick_cube --rung 0    # DP on privileged state (sim only)
    python benchmarks/ladder.py --task pick_cube --rung 1    # DP from one fixed camera
    python benchmarks/ladder.py --task pick_cube --rung 2    # DP and Cal. DP from free views
    python benchmarks/ladder.py --task pick_cube --rung 2 --methods pm_dp   # the point-map policy

Rung 0 gives DP the task objects' poses (``policy.privileged=true``, no image encoder): it
proves actions, chunking, normalisation and the controller. Rung 1 trains DP from images of
the task's ``fixed`` view space (one camera); rung 2 trains DP and then Cal. DP's stage 2 from
that DP on the ``default`` (free-view) space, and evaluates Cal. DP again with calibration
noise (if it uses the calibration, noise must cost it success). Every rung evaluates on
``--eval-episodes`` episodes in the store's view space, from seed 100000 (the development
seeds, ``--split dev``) or from seed 200000 (the test seeds, ``--split test``: run once a
recipe is chosen; folders ``test_eval*``), and runs the offline probes (benchmarks/probes.py).

Everything lands in ``--out/<task>/`` (stores, runs, evals); a rerun skips what is finished and
resumes an interrupted training. ``--publish`` copies each run's eval_info.json, probes.json,
config.yaml and loss curve to ``docs/results/ladder/<task>/`` and appends a row per
evaluation to ``ladder.json`` there. ``--tag`` and ``--set`` run a variant (a lever being
screened) beside the recipe: ``--tag nocrop --set policy.crop=null``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def anyview(*args: str, log: Path) -> float:
    """Run one `anyview` command (its output to ``log``); returns its wall time in seconds."""
    cmd = [sys.executable, "-m", "anyview", *args]
    print("$ anyview " + " ".join(args), flush=True)
    t0 = time.time()
    with open(log, "a") as f:
        f.write("$ anyview " + " ".join(args) + "\n")
        f.flush()
        r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=dict(os.environ, OMP_WAIT_POLICY="PASSIVE"))
    if r.returncode:
        raise SystemExit(f"failed (exit {r.returncode}): anyview {' '.join(args)}; see {log}")
    return time.time() - t0


def _times(run: Path) -> dict:
    p = run / "ladder_times.json"
    return json.loads(p.read_text()) if p.exists() else {}


def _add_time(run: Path, key: str, seconds: float) -> None:
    t = _times(run)
    t[key] = t.get(key, 0.0) + seconds  # an interrupted and resumed phase adds up
    (run / "ladder_times.json").write_text(json.dumps(t, indent=1))


def store(out: Path, task: str, space: str, episodes: int, image_size: int, log: Path) -> Path:
    s = out / f"{task}_{space}_{episodes}.zarr"
    args = ["generate", "--task", task, "--episodes", str(episodes), "--view-space", space, "--out", str(s),
            "--image-size", str(image_size), "--seed", "0", "--workers", "2"]  # fmt: skip
    if s.exists():
        from anyview.data.store import StoreError, open_store

        try:
            n = open_store(s, check_values=False)["meta/seed"].shape[0]
        except StoreError:
            n = -1
        if n == episodes:
            return s
        args.append("--resume")
    anyview(*args, log=log)
    return s


def train(run: Path, policy: str, data: Path, steps: int, overrides: list[str], log: Path, init: Path | None = None,
          stage2_steps: int | None = None) -> None:  # fmt: skip
    done = run / ("stage2" if policy == "cal_dp" else "") / "checkpoints" / "last.pt"
    final = (run / "ladder_times.json").exists() and "train_s" in _times(run)
    if final and done.exists():
        return
    args = ["train", "--policy", policy, "--dataset", str(data), "--out", str(run), "--preset", "cpu"]
    args += ["--max-steps", str(stage2_steps if policy == "cal_dp" else steps)]
    if init is not None:
        args += ["--init", str(init)]
    _add_time(run, "train_s", anyview(*args, *overrides, log=log))


# The development seeds choose a recipe; the test seeds, evaluated once after the choice, report it.
SPLIT_SEEDS = {"dev": 100_000, "test": 200_000}


def evaluate(run: Path, task: str, name: str, episodes: int, log: Path, extra: list[str] = (), seed: int = SPLIT_SEEDS["dev"]) -> dict:
    ev = run / name
    if not (ev / "eval_info.json").exists():
        dt = anyview("eval", "--checkpoint", str(run), "--task", task, "--episodes", str(episodes), "--seed", str(seed),
                     "--workers", "2", "--videos", "4", "--out", str(ev), *extra, log=log)  # fmt: skip
        _add_time(run, f"{name}_s", dt)
    return json.loads((ev / "eval_info.json").read_text())


def probes(run: Path, log: Path) -> dict:
    p = run / "probes.json"
    if not p.exists():
        from anyview.evaluation.probes import probe

        with open(log, "a") as f:
            f.write(f"probes {run}\n")
        p.write_text(json.dumps(probe(run), indent=1))
    return json.loads(p.read_text())


def publish(run: Path, dest: Path, evals: list[str]) -> None:
    dest.mkdir(parents=True, exist_ok=True)
    for f in ("config.yaml", "probes.json", "ladder_times.json", "loss_curve.png", "stage2/loss_curve.png", "stage1/loss_curve.png"):
        if (run / f).exists():
            shutil.copy(run / f, dest / f.replace("/", "_"))
    for name in evals:
        for f in ("eval_info.json", "contact_sheet.png"):
            if (run / name / f).exists():
                (dest / name).mkdir(exist_ok=True)
                shutil.copy(run / name / f, dest / name / f)


def trained_steps(run: Path, method: str, asked: int) -> int:
    """The steps the run really trained (its metrics' last step): the preset's epochs can end a
    stage before ``--steps``."""
    m = run / ("stage2" if method == "cal_dp" else "") / "metrics.jsonl"
    lines = m.read_text().splitlines() if m.exists() else []
    return int(json.loads(lines[-1])["step"]) if lines else asked


def row(rung: int, run: Path, method: str, info: dict, probe: dict, steps: int, name: str) -> dict:
    a = info["aggregated"]
    t = _times(run)
    return {
        "rung": rung, "run": run.name, "method": method, "eval": name, "view_space": info.get("view_space"),
        "calib_noise": info.get("calib_noise"), "success": a["pc_success"], "n_episodes": a["n_episodes"],
        "ci95": [a["ci95_low"], a["ci95_high"]], "seeds": [info["per_episode"][0]["seed"], info["per_episode"][-1]["seed"]],
        "train_steps": steps, "train_s": t.get("train_s"), "eval_s": a.get("eval_s"),
        "swap_ratio_median": probe.get("swap_ratio_median"), "true_median_mm": probe.get("true_median_mm"),
        "linear_probe_mean_mm": probe.get("linear_probe_mean_mm"), "grasp_first_median_mm": probe.get("grasp_first_median_mm"),
    }  # fmt: skip


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="pick_cube", help="task name (default: pick_cube)")
    ap.add_argument("--rung", type=int, required=True, choices=(0, 1, 2), help="0 privileged state, 1 fixed camera, 2 free view")
    ap.add_argument("--episodes", type=int, default=200, help="expert episodes in the training store (default: 200)")
    ap.add_argument("--steps", type=int, default=6400, help="training steps (stage 1 / the only stage; default: 6400); "
                    "the cpu preset's 90 epochs end a run earlier on a small store (200 fixed-camera episodes: 5,760)")
    ap.add_argument("--stage2-steps", type=int, default=1920, help="Cal. DP stage-2 steps (default: 1920)")
    ap.add_argument("--eval-episodes", type=int, default=50, help="closed-loop episodes per evaluation (default: 50)")
    ap.add_argument("--split", choices=tuple(SPLIT_SEEDS), default="dev",
                    help="dev: evaluate on the development seeds from 100000 (folders eval*), where recipes are chosen; "
                    "test: on the test seeds from 200000 (folders test_eval*), once a recipe is chosen (default: dev)")
    ap.add_argument("--image-size", type=int, default=64, help="store image size (default: 64)")
    ap.add_argument("--calib-noise", type=float, default=0.1, help="rung 2: Cal. DP's extra evaluation with this noise (default: 0.1)")
    ap.add_argument("--methods", default="dp,cal_dp",
                    help="rung 2: comma-separated methods among dp, cal_dp (trains dp first: its stage 1) and pm_dp "
                    "(the point-map policy; also evaluated with --calib-noise) (default: dp,cal_dp)")  # fmt: skip
    ap.add_argument("--tag", default="", help="suffix of the run names: a variant beside the recipe")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="training override for this variant (repeatable), e.g. policy.crop=null")
    ap.add_argument("--out", default="outputs/ladder", help="where stores, runs and evaluations go (default: outputs/ladder)")
    ap.add_argument("--publish", default="docs/results/ladder", help="copy results here ('' to skip; default: docs/results/ladder)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    (out / a.task).mkdir(parents=True, exist_ok=True)
    log = out / a.task / "ladder.log"
    sfx = f"_{a.tag}" if a.tag else ""
    jobs = []  # (run, method, evals)
    if a.rung == 0:
        data = store(out, a.task, "fixed", a.episodes, a.image_size, log)
        run = out / a.task / f"rung0_dp_privileged{sfx}"
        train(run, "dp", data, a.steps, ["policy.privileged=true", "policy.encoder=none", *a.overrides], log)
        jobs.append((run, "dp (privileged state)", [("eval", [])]))
    elif a.rung == 1:
        data = store(out, a.task, "fixed", a.episodes, a.image_size, log)
        run = out / a.task / f"rung1_dp{sfx}"
        train(run, "dp", data, a.steps, a.overrides, log)
        jobs.append((run, "dp (fixed camera)", [("eval", [])]))
    else:
        methods = [m.strip() for m in a.methods.split(",") if m.strip()]
        bad = sorted(set(methods) - {"dp", "cal_dp", "pm_dp"})
        if bad or not methods:
            ap.error(f"--methods takes dp, cal_dp, pm_dp; got {a.methods!r}")
        data = store(out, a.task, "default", a.episodes, a.image_size, log)
        noise = f"eval_noise{a.calib_noise:g}"
        with_noise = [("eval", []), (noise, ["--calib-noise", str(a.calib_noise)])]
        dp = out / a.task / f"rung2_dp{sfx}"
        if "dp" in methods or "cal_dp" in methods:  # Cal. DP's stage 1 is this DP
            train(dp, "dp", data, a.steps, a.overrides, log)
        if "dp" in methods:
            jobs.append((dp, "dp", [("eval", [])]))
        if "cal_dp" in methods:
            cal = out / a.task / f"rung2_cal_dp{sfx}"
            train(cal, "cal_dp", data, a.steps, a.overrides, log, init=dp, stage2_steps=a.stage2_steps)
            jobs.append((cal, "cal_dp", with_noise))
        if "pm_dp" in methods:  # it uses the calibration geometrically: noise must cost it success
            pm = out / a.task / f"rung2_pm_dp{sfx}"
            train(pm, "pm_dp", data, a.steps, a.overrides, log)
            jobs.append((pm, "pm_dp", with_noise))
    rows = []
    for run, method, evals in jobs:
        if a.split == "test":
            evals = [("test_" + name, extra) for name, extra in evals]
        seed = SPLIT_SEEDS[a.split]
        infos = {name: evaluate(run, a.task, name, a.eval_episodes, log, extra, seed) for name, extra in evals}
        pr = probes(run, log)
        steps = trained_steps(run, method, a.stage2_steps if method == "cal_dp" else a.steps)
        for name, info in infos.items():
            r = row(a.rung, run, method, info, pr, steps, name)
            rows.append(r)
            print(json.dumps(r), flush=True)
        if a.publish:
            publish(run, Path(a.publish) / a.task / run.name, [n for n, _ in evals])
    if a.publish:
        p = Path(a.publish) / a.task / "ladder.json"
        old = json.loads(p.read_text()) if p.exists() else []
        keep = [r for r in old if (r["run"], r["eval"]) not in {(x["run"], x["eval"]) for x in rows}]
        p.write_text(json.dumps(keep + rows, indent=1))
        print(f"wrote {p}")


if __name__ == "__main__":
    main()
