"""What a methods x tasks table says beyond its cells: each method's mean over tasks, the paired
margins between methods (the same evaluation seeds, so episode by episode), and what each task
cost (the expert's success on the store's seeds, training time and samples/s, evaluation time).

The margin's interval is a bootstrap over episodes, stratified by task: each task's paired
differences are resampled with replacement and the mean over tasks recomputed, 10,000 times
with a fixed seed (the same numbers on every run of the report).
"""

from __future__ import annotations

import json
from itertools import combinations
from pathlib import Path

import numpy as np

from anyview.benchmark.jobs import Job, closure
from anyview.benchmark.suites import LABEL, Table

N_BOOT = 10_000


def eval_info(job: Job, root: Path) -> dict | None:
    """A finished evaluation's eval_info.json, or None while it is not done."""
    if not job.done(root):
        return None
    return json.loads((job.path(root) / "eval_info.json").read_text())


def _successes(job: Job, root: Path) -> dict[int, bool] | None:
    """seed -> success of a finished evaluation."""
    info = eval_info(job, root)
    return None if info is None else {int(r["seed"]): bool(r["success"]) for r in info["per_episode"]}


def paired_margin(a: dict[str, dict[int, bool]], b: dict[str, dict[int, bool]], seed: int = 0) -> dict:
    """Mean over tasks of (a's success - b's success) in points, on the seeds both evaluated, and
    its stratified-bootstrap 95% interval. ``a`` / ``b``: task -> seed -> success."""
    tasks = sorted(set(a) & set(b))
    diffs = []
    for t in tasks:
        seeds = sorted(set(a[t]) & set(b[t]))
        diffs.append(np.array([float(a[t][s]) - float(b[t][s]) for s in seeds]))
    diffs = [d for d in diffs if len(d)]
    if not diffs:
        return {"tasks": [], "margin": None, "ci95_low": None, "ci95_high": None, "n_pairs": 0}
    rng = np.random.default_rng(seed)
    boot = np.zeros(N_BOOT)
    for d in diffs:
        boot += d[rng.integers(0, len(d), size=(N_BOOT, len(d)))].mean(axis=1)
    boot /= len(diffs)
    return {"tasks": tasks, "margin": 100 * float(np.mean([d.mean() for d in diffs])),
            "ci95_low": 100 * float(np.percentile(boot, 2.5)), "ci95_high": 100 * float(np.percentile(boot, 97.5)),
            "n_pairs": int(sum(len(d) for d in diffs))}  # fmt: skip


def expert_success(store: Path) -> dict | None:
    """Episodes kept / seeds tried: the generator tries consecutive seeds and keeps the expert's
    successes, so the seeds tried run from the first seed to the last one kept."""
    from anyview.data.store import StoreError, open_store

    try:
        seeds = np.asarray(open_store(store, check_values=False)["meta/seed"][:])
    except (StoreError, KeyError, FileNotFoundError):
        return None
    if len(seeds) == 0:
        return None
    tried = int(seeds.max() - seeds.min() + 1)
    return {"episodes": int(len(seeds)), "tried": tried, "pc": 100.0 * len(seeds) / tried}


def training_cost(run: Job, root: Path) -> dict | None:
    """The last training stage's wall time, steps and samples/s (wall clock, data loading
    included; batch size from the run's config)."""
    import yaml

    s = run.status(root) or {}
    out = run.path(root)
    stage = out / "stage2" if (out / "stage2" / "metrics.jsonl").exists() else out
    if "wall_s" not in s or not (out / "config.yaml").exists():
        return None
    cfg = yaml.safe_load((out / "config.yaml").read_text()) or {}
    if (stage / "metrics.jsonl").exists():
        lines = [ln for ln in (stage / "metrics.jsonl").read_text().splitlines() if ln.strip()]
        steps = max(int(json.loads(ln)["step"]) for ln in lines) if lines else 0
    elif cfg.get("max_steps"):
        # A run published before its metrics were kept: at these scales the step cap, not the
        # epoch count, ends every stage.
        steps = int(cfg["max_steps"])
    else:
        return None
    batch = int(cfg.get("batch_size", 0))
    return {"train_s": float(s["wall_s"]), "steps": steps, "samples_per_s": steps * batch / max(float(s["wall_s"]), 1e-9)}


def summary_markdown(t: Table, root: Path) -> str:
    """Means, paired margins and per-task costs of a table whose cells vary task and method."""
    if not t.cells or not all({"task", "method"} <= set(c.fields) for c in t.cells):
        return ""
    methods = list(dict.fromkeys(c.fields["method"] for c in t.cells))
    tasks = list(dict.fromkeys(c.fields["task"] for c in t.cells))
    by = {(c.fields["method"], c.fields["task"]): c for c in t.cells}
    if len(by) != len(t.cells):  # cells that vary more than task and method (e.g. a view-space grid)
        return ""
    succ = {m: {t_: r for t_ in tasks if (c := by.get((m, t_))) and (r := _successes(c.job, root)) is not None}
            for m in methods}  # fmt: skip
    lines = ["#### Means over tasks and paired margins", ""]
    lines += ["| method | tasks done | mean success | paper mean (same tasks) |", "|---|---|---|---|"]
    for m in methods:
        done = succ[m]
        if not done:
            lines.append(f"| {LABEL[m]} | 0 of {len(tasks)} | — | |")
            continue
        mean = 100 * np.mean([np.mean(list(v.values())) for v in done.values()])
        paper = [t.paper.get((LABEL[m], t_)) for t_ in done]
        pm = f"{np.mean(paper):.1f}%" if paper and all(p is not None for p in paper) else "—"
        lines.append(f"| {LABEL[m]} | {len(done)} of {len(tasks)} | {mean:.1f}% | {pm} |")
    margins = []
    for a, b in combinations(methods, 2):  # the later row minus the earlier: Cal. DP - DP, PM-DP - DP, ...
        r = paired_margin(succ[b], succ[a])
        if r["margin"] is not None:
            margins.append(f"| {LABEL[b]} − {LABEL[a]} | {', '.join(r['tasks'])} | {r['n_pairs']} | {r['margin']:+.1f} | "
                           f"{r['ci95_low']:+.1f} to {r['ci95_high']:+.1f} |")  # fmt: skip
    if margins:
        lines += ["", "| margin | tasks (both done) | episode pairs | margin, points | 95% CI (paired bootstrap) |",
                  "|---|---|---|---|---|", *margins]  # fmt: skip
    lines += ["", "#### Cost per task", "",
              "| task | expert success (store seeds) | " + " | ".join(f"{LABEL[m]}: train min, samples/s, eval min" for m in methods) + " |",
              "|---" * (len(methods) + 2) + "|"]  # fmt: skip
    for t_ in tasks:
        some = next((c for m in methods if (c := by.get((m, t_)))), None)
        store = next((j for j in closure([some.job]) if j.kind == "generate"), None) if some else None
        ex = expert_success(store.path(root)) if store is not None and store.done(root) else None
        row = [t_, f"{ex['pc']:.1f}% ({ex['episodes']} of {ex['tried']})" if ex else "—"]
        for m in methods:
            c = by.get((m, t_))
            run = c.job.deps[0] if c else None
            cost = training_cost(run, root) if run is not None else None
            ev = (c.job.status(root) or {}).get("wall_s") if c is not None and c.job.done(root) else None
            if cost is None and ev is None:
                row.append("—")
                continue
            tr = f"{cost['train_s'] / 60:.1f}, {cost['samples_per_s']:.0f}" if cost else "—, —"
            row.append(f"{tr}, {ev / 60:.1f}" if ev is not None else f"{tr}, —")
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", "Training time: the method's own last stage (Cal. DP: stage 2; its stage 1 is DP's run). "
              "samples/s: steps x batch / wall time, loading included."]  # fmt: skip
    return "\n".join(lines)

