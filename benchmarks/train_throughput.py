"""Training throughput of `anyview train` itself: a baseline commit's code against this tree's,
on a real store, in the same run, alternating round by round.

    python benchmarks/train_throughput.py --dataset STORE [--baseline 31f0bd4] [--policies dp,pm_dp]
        [--steps 200] [--rounds 2] [--baseline-set "preset=cpu k=v"] [--new "preset=cpu"] [--new "preset=cpu_fast"] [--out F]

Each variant runs the whole training loop as a user's `anyview train` does (the store's reader,
the policy, AdamW, the EMA, logging and checkpoints) in a fresh process and a fresh run folder,
for ``--steps`` steps of its preset's recipe. Every optimiser step is timed through
``train_stage``'s ``on_step`` hook, so process start-up and loading the store are left out and
the first ``--warm`` steps (one-off allocations) are dropped; checkpoint writes inside the timed
window are counted, since a real run pays them. ``baseline`` is the commit's ``src`` (extracted
with ``git archive``) and its own ``cpu`` preset (``--baseline-set``: another preset, overrides); each ``--new`` is this tree with a preset and
``key=value`` overrides. The rounds alternate baseline / new / baseline / new ..., so a host whose
speed drifts (this one's does, by a third within an hour) slows all of them alike; the report is
each variant's median over rounds, its ratio to the baseline of the same policy, and that ratio
round by round (paired, the steadier figure on a drifting host).

A variant that changes the batch size changes samples per step: samples/s is the figure to
compare (steps/s is reported beside it).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _worker(args) -> None:
    """One timed training, in this process, with the code under ``--src``; JSON on stdout's last line."""
    sys.path.insert(0, args.src)
    import resource

    import anyview.train as T

    assert Path(T.__file__).resolve().is_relative_to(Path(args.src).resolve()), T.__file__
    stamps: list[float] = []
    orig = T.train_stage

    def timed(*a, **k):
        k["on_step"] = lambda step: stamps.append(time.perf_counter())
        return orig(*a, **k)

    T.train_stage = timed
    d = T.apply_overrides(T.load_preset(args.preset, args.policy), [f"max_steps={args.steps}", *args.set])
    cfg = T.TrainConfig.from_dict(d)
    T.train(args.policy, args.dataset, args.run, cfg, progress=False)
    warm = min(args.warm, len(stamps) - 2)
    seconds = stamps[-1] - stamps[warm]
    steps = len(stamps) - 1 - warm
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"steps_timed": steps, "seconds": seconds, "steps_per_s": steps / seconds,
                      "samples_per_s": steps * cfg.batch_size / seconds, "batch_size": cfg.batch_size,
                      "peak_rss_mb": rss}))  # fmt: skip


def _extract(commit: str, into: Path) -> Path:
    """The commit's source tree (src/ and configs/) under ``into``, read-only from git."""
    into.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", commit, "src", "configs"], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into / "src"


def _parse_variant(text: str) -> tuple[str, list[str]]:
    """``preset=NAME k=v ...`` -> (preset, overrides)."""
    preset, overrides = "cpu", []
    for item in text.split():
        if item.startswith("preset="):
            preset = item.split("=", 1)[1]
        else:
            overrides.append(item)
    return preset, overrides


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", required=True, help="a store to train on (e.g. 300 pick_cube episodes)")
    ap.add_argument(
        "--baseline",
        default="31f0bd4",
        help="the commit whose code is the baseline (default: 31f0bd4, before this work)",
    )
    ap.add_argument("--baseline-set", default="preset=cpu", metavar="'preset=NAME k=v ...'",
                    help="the baseline's preset and overrides, as --new's (default: preset=cpu)")
    ap.add_argument("--policies", default="dp,pm_dp", help="comma-separated policies (default: dp,pm_dp)")
    ap.add_argument("--steps", type=int, default=200, help="training steps per variant and round (default: 200)")
    ap.add_argument("--warm", type=int, default=10, help="first steps left out of the timing (default: 10)")
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds (default: 2)")
    ap.add_argument("--new", action="append", default=None, metavar="'preset=NAME k=v ...'",
                    help="a variant of this tree: a preset and overrides, quoted; repeatable (default: 'preset=cpu')")  # fmt: skip
    ap.add_argument("--threads", type=int, default=2, help="torch threads for every variant (default: 2)")
    ap.add_argument("--out", default="outputs/bench/train_throughput.json", help="where the JSON goes")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--src", help=argparse.SUPPRESS)
    ap.add_argument("--policy", help=argparse.SUPPRESS)
    ap.add_argument("--preset", help=argparse.SUPPRESS)
    ap.add_argument("--run", help=argparse.SUPPRESS)
    ap.add_argument("--set", action="append", default=[], help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return _worker(args)

    new = args.new or ["preset=cpu"]
    tmp = Path(tempfile.mkdtemp(prefix="anyview-throughput-"))
    base_src = _extract(args.baseline, tmp / "baseline")
    variants = [("baseline", str(base_src), *_parse_variant(args.baseline_set))]
    variants += [(f"new: {v}", str(ROOT / "src"), *_parse_variant(v)) for v in new]
    env = {**os.environ, "PYTHONPATH": ""}
    # OpenMP settings apply to every variant but not alike: OMP_WAIT_POLICY=PASSIVE (what two
    # side-by-side trainings want) halved the 2-thread batch-64 baseline on the 2-core host and
    # inflated the ratios, so the report records them and a set one is named up front.
    omp_env = {k: v for k, v in os.environ.items() if k.startswith(("OMP_", "KMP_", "MKL_"))}
    if omp_env:
        print(f"note: {omp_env} is set for every variant; the ratios hold for that setting only", flush=True)
    results: dict = {}
    n_runs = 0
    for r in range(args.rounds):
        for policy in args.policies.split(","):
            for label, src, preset, overrides in variants:
                n_runs += 1
                run = tmp / f"run-{n_runs}"  # a fresh folder each: nothing resumes
                cmd = [sys.executable, __file__, "--worker", "--src", src, "--policy", policy, "--preset", preset,
                       "--dataset", str(Path(args.dataset).resolve()), "--run", str(run), "--steps", str(args.steps),
                       "--warm", str(args.warm), "--set", f"threads={args.threads}"]  # fmt: skip
                for o in overrides:
                    cmd += ["--set", o]
                p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=str(tmp), check=False)
                if p.returncode != 0:
                    raise SystemExit(f"{label} / {policy} failed:\n{p.stderr[-3000:]}")
                rec = json.loads(p.stdout.strip().splitlines()[-1])
                rec["run"] = str(run)
                results.setdefault(policy, {}).setdefault(label, []).append(rec)
                print(f"round {r + 1}/{args.rounds} {policy:6s} {label:40s} {rec['samples_per_s']:7.0f} samples/s "
                      f"({rec['steps_per_s']:.2f} steps/s, batch {rec['batch_size']})", flush=True)  # fmt: skip

    import statistics

    report = {"benchmark": "train_throughput", "dataset": str(args.dataset), "baseline_commit": args.baseline,
              "baseline_set": args.baseline_set, "steps": args.steps, "warm": args.warm, "rounds": args.rounds, "threads": args.threads,
              "cpus": os.cpu_count(), "omp_env": omp_env, "policies": {}}  # fmt: skip
    for policy, by_label in results.items():
        base = statistics.median(x["samples_per_s"] for x in by_label["baseline"])
        report["policies"][policy] = {
            label: {
                "samples_per_s": statistics.median(x["samples_per_s"] for x in recs),
                "steps_per_s": statistics.median(x["steps_per_s"] for x in recs),
                "batch_size": recs[0]["batch_size"],
                "peak_rss_mb": max(x["peak_rss_mb"] for x in recs),
                "ratio_to_baseline": statistics.median(x["samples_per_s"] for x in recs) / base,
                # Paired by round (a round's runs follow each other within minutes): robust to a host
                # whose speed drifts between rounds.
                "ratio_per_round": [x["samples_per_s"] / b["samples_per_s"] for x, b in zip(recs, by_label["baseline"])],
                "rounds": recs,
            }
            for label, recs in by_label.items()
        }
    # Same recipe, same bits? Each variant's first-round final weights against the baseline's (only
    # where the batch size is the same: another batch is another training).
    import torch

    for by_label in report["policies"].values():
        base_run = by_label["baseline"]["rounds"][0]
        ref = torch.load(Path(base_run["run"]) / "checkpoints/last.pt", weights_only=False)["model"]
        for v in by_label.values():
            first = v["rounds"][0]
            if first["batch_size"] == base_run["batch_size"] and v is not by_label["baseline"]:
                w = torch.load(Path(first["run"]) / "checkpoints/last.pt", weights_only=False)["model"]
                if set(w) != set(ref) or any(w[k].shape != ref[k].shape for k in ref):
                    # another network (the baseline's preset had another auxiliary head): no bits to compare
                    v["weights_differ_in"] = sorted(set(w) ^ set(ref)) or ["shapes"]
                    continue
                v["max_weight_diff_vs_baseline"] = max(float((w[k].float() - ref[k].float()).abs().max()) for k in ref)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1))
    for policy, by_label in report["policies"].items():
        for label, v in by_label.items():
            same = f"  (weights vs baseline: max |diff| {v['max_weight_diff_vs_baseline']:.3g})" if "max_weight_diff_vs_baseline" in v else ""
            print(f"{policy:6s} {label:40s} {v['samples_per_s']:7.0f} samples/s  x{v['ratio_to_baseline']:.2f}{same}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
