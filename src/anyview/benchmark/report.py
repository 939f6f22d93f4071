"""results.md, results.csv and plots from what the benchmark folder holds.

Only finished evaluations are read; a cell not run yet shows "—". Every number links to its
eval_info.json, and results.csv gives each cell's chain of commands (generate, train, eval) with
the training time measured around the training commands.
"""

from __future__ import annotations

import csv
import os
import platform
import time
from pathlib import Path

import numpy as np

from anyview.benchmark.jobs import Job
from anyview.benchmark.suites import ABBREV, Table
from anyview.benchmark.summary import eval_info, summary_markdown


def _chain(job: Job) -> list[Job]:
    """The jobs behind ``job``, dependencies first."""
    out: list[Job] = []
    for d in job.deps:
        for j in _chain(d):
            if j not in out:
                out.append(j)
    return [*out, job]


def _train_seconds(job: Job, root: Path) -> float | None:
    """Wall time of every training behind an evaluation (a Cal. DP's stage 1 included)."""
    total = 0.0
    for j in _chain(job):
        if j.kind == "train":
            s = j.status(root) or {}
            if "wall_s" not in s:
                return None
            total += float(s["wall_s"])
    return total


def cell_result(job: Job, root: Path) -> dict | None:
    info = eval_info(job, root)
    if info is None:
        return None
    a = info["aggregated"]
    est = [r["calib_estimate_error"]["last"] for r in info["per_episode"] if "calib_estimate_error" in r]
    extra = {}
    if est:  # how far the estimate the policy was told was from the truth, at each episode's end
        extra = {"estimate_centre_mm_median": float(np.median([e["centre_mm"] for e in est])),
                 "estimate_rot_deg_median": float(np.median([e["rot_deg"] for e in est]))}  # fmt: skip
    return {**extra, "pc_success": a["pc_success"], "n_success": a["n_success"], "n_episodes": a["n_episodes"],
            "ci95_low": a["ci95_low"], "ci95_high": a["ci95_high"], "eval_s": a.get("eval_s"),
            "seed_first": info["seeds"][0], "seed_last": info["seeds"][-1], "train_labels": info.get("train_labels"),
            "train_s": _train_seconds(job, root), "eval_info": str(job.path(root) / "eval_info.json")}  # fmt: skip


def _fmt_cell(r: dict | None, paper: float | None, rel: str) -> str:
    p = f" · paper {paper:g}%" if paper is not None else ""
    if r is None:
        return f"—{p}"
    sim = " †" if r.get("train_labels") not in (None, "demonstrations") else ""  # a simulator-only label
    return f"[{r['pc_success']:.0f}% ({r['ci95_low']:.1f}–{r['ci95_high']:.1f})]({rel}){sim}{p}"


def _col_label(c: str) -> str:
    return f"{ABBREV[c]} ({c})" if c in ABBREV else c


def table_markdown(t: Table, root: Path) -> str:
    lines = [f"### {t.title}", ""]
    if t.note:
        lines += [t.note, ""]
    lines.append("| | " + " | ".join(_col_label(c) for c in t.cols) + " |")
    lines.append("|---" * (len(t.cols) + 1) + "|")
    by = {(c.row, c.col): c for c in t.cells}
    for r in t.rows:
        row = []
        for c in t.cols:
            cell = by.get((r, c))
            if cell is None:
                row.append("")
                continue
            rel = os.path.relpath(cell.job.path(root) / "eval_info.json", root)
            row.append(_fmt_cell(cell_result(cell.job, root), t.paper.get((r, c)), rel))
        lines.append(f"| {r} | " + " | ".join(row) + " |")
    return "\n".join(lines)


def csv_rows(suite: str, tables: list[Table], root: Path) -> list[dict]:
    rows = []
    for i, t in enumerate(tables):
        for c in t.cells:
            r = cell_result(c.job, root) or {}
            chain = _chain(c.job)
            rows.append({
                "suite": suite, "table": i, "row": c.row, "col": c.col, **{f"cfg_{k}": v for k, v in c.fields.items()},
                "pc_success": r.get("pc_success"), "n_success": r.get("n_success"), "n_episodes": r.get("n_episodes"),
                "ci95_low": r.get("ci95_low"), "ci95_high": r.get("ci95_high"), "paper_pc_success": t.paper.get((c.row, c.col)),
                "seeds": f"{r['seed_first']}-{r['seed_last']}" if r else None, "train_labels": r.get("train_labels"),
                "train_s": r.get("train_s"), "eval_s": r.get("eval_s"),
                "estimate_centre_mm_median": r.get("estimate_centre_mm_median"), "estimate_rot_deg_median": r.get("estimate_rot_deg_median"),
                "eval_info": os.path.relpath(r["eval_info"], root) if r else None, "commands": " && ".join(j.command(root) for j in chain),
            })  # fmt: skip
    return rows


def plot_table(t: Table, root: Path, path: Path) -> Path | None:
    """Grouped success bars with 95% intervals (paper values as open diamonds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    by = {(c.row, c.col): cell_result(c.job, root) for c in t.cells}
    if not any(by.values()):
        return None
    n_rows, n_cols = len(t.rows), len(t.cols)
    width = 0.8 / max(1, n_rows)
    fig, ax = plt.subplots(figsize=(max(5.0, 1.2 * n_cols * max(1, n_rows) * 0.5 + 2), 3.6))
    x = np.arange(n_cols)
    for i, r in enumerate(t.rows):
        pos = x - 0.4 + width * (i + 0.5)
        vals = [by.get((r, c)) for c in t.cols]
        h = [v["pc_success"] if v else np.nan for v in vals]
        # Clipped: intervals written before wilson_interval bracketed p can sit 1e-16 past it.
        err = np.clip(np.array(
            [[v["pc_success"] - v["ci95_low"], v["ci95_high"] - v["pc_success"]] if v else [0, 0] for v in vals]
        ).T, 0, None)
        # yerr as lists: matplotlib reads a (2, 1) array (a one-column table) as an array where it
        # wants a number, which NumPy deprecates (and will refuse).
        bars = ax.bar(pos, h, width, yerr=err.tolist(), capsize=2, label=r)
        paper = [t.paper.get((r, c), np.nan) for c in t.cols]
        if not all(np.isnan(paper)):
            ax.plot(pos, paper, "D", mfc="none", color=bars.patches[0].get_facecolor(), ms=5)
    ax.set_xticks(x, [ABBREV.get(c, c) for c in t.cols])
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 100)
    ax.set_title(t.title if len(t.title) < 80 else t.title[:77] + "...", fontsize=9)
    ax.legend(fontsize=7, ncol=min(3, n_rows))
    if t.paper:
        ax.text(0.99, 0.97, "bars: ours, 95% CI; ◇: paper", transform=ax.transAxes, ha="right", va="top", fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_data_size(t: Table, root: Path, path: Path) -> Path | None:
    """Success (with 95% intervals) and training time against the number of training episodes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by = {(c.row, c.col): (cell_result(c.job, root), c) for c in t.cells}
    if not any(v[0] for v in by.values()):
        return None
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(8, 3.2))
    for r in t.rows:
        pts = [(int(c), v) for c in t.cols if (v := by[(r, c)][0])]
        if not pts:
            continue
        n = [p[0] for p in pts]
        s = [p[1]["pc_success"] for p in pts]
        lo = [max(0.0, p[1]["pc_success"] - p[1]["ci95_low"]) for p in pts]
        hi = [max(0.0, p[1]["ci95_high"] - p[1]["pc_success"]) for p in pts]
        a1.errorbar(n, s, yerr=[lo, hi], marker="o", capsize=3, label=r)
        tm = [(p[0], p[1]["train_s"] / 60) for p in pts if p[1]["train_s"] is not None]
        if tm:
            a2.plot([q[0] for q in tm], [q[1] for q in tm], marker="o", label=r)
    a1.set(xlabel="training episodes", ylabel="success (%)", ylim=(0, 100))
    a2.set(xlabel="training episodes", ylabel="training time (min)")
    a1.legend(fontsize=8)
    a2.legend(fontsize=8)
    fig.suptitle(t.title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _machine() -> str:
    import torch

    dev = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    return f"{platform.platform()}, {os.cpu_count()} CPU cores, {dev}, torch {torch.__version__}"


def write_report(root: Path, suites: dict[str, tuple[dict, list[Table]]]) -> tuple[Path, Path]:
    """``suites``: key -> (the arguments a suite was run with, its tables). Rewrites results.md/csv."""
    from anyview import __version__

    md = [
        "# anyview benchmark results",
        "",
        f"Written {time.strftime('%Y-%m-%d %H:%M')} by anyview {__version__} on {_machine()}.",
        "Each cell: success rate over closed-loop evaluation episodes, with its 95% Wilson interval, linked to",
        "its `eval_info.json`; `paper` is the paper's number for the same cell (our tasks are re-implementations:",
        "compare ratios, not values). `results.csv` lists each cell's commands and training time;",
        "`commands.sh` every command in the order it ran. † marks a cell whose policy was trained with a",
        "simulator-only label (its eval_info.json's `train_labels`, e.g. `sim_object_pose`); every other cell",
        "read only the demonstrations (an eval_info.json older than the field says neither).",
        "",
    ]
    rows: list[dict] = []
    for args, tables in suites.values():
        name = args["suite"]
        cmd = f"anyview benchmark --suite {name} --scale {args['scale']} --out {root}"
        if args.get("tasks"):
            cmd += f" --tasks {','.join(args['tasks'])}"
        if args.get("methods"):
            cmd += f" --methods {','.join(args['methods'])}"
        seed = args.get("eval_seed")
        if seed is not None:
            cmd += f" --eval-seed {seed}"
        done = sum(cell_result(c.job, root) is not None for t in tables for c in t.cells)
        total = sum(len(t.cells) for t in tables)
        where = "" if seed is None else f", evaluation seeds from {seed}"
        md += [f"## Suite `{name}` ({args['scale']} scale{where})", "", f"`{cmd}` — {done} of {total} cells done.", ""]
        for i, t in enumerate(tables):
            md += [table_markdown(t, root), ""]
            plot = root / "plots" / (f"{name}_{args['scale']}" + ("" if seed is None else f"_seed{seed}") + f"_{i}.png")
            made = plot_data_size(t, root, plot) if name == "data_size" else plot_table(t, root, plot)
            if made:
                md += [f"![{t.title}]({os.path.relpath(made, root)})", ""]
            extra = summary_markdown(t, root)
            if extra:
                md += [extra, ""]
            done_cells = [r for c in t.cells if (r := cell_result(c.job, root))]
            times = [r["train_s"] for r in done_cells if r["train_s"] is not None]
            if done_cells:
                seeds = sorted({(r["seed_first"], r["seed_last"], r["n_episodes"]) for r in done_cells})
                md += ["Evaluation: " + "; ".join(f"{n} episodes, seeds {a}–{b}" for a, b, n in seeds) + "."]
            if times:
                md += [f"Training time per cell (all stages, wall clock): {min(times) / 60:.1f}–{max(times) / 60:.1f} min."]
            md.append("")
        rows += csv_rows(name, tables, root)
    md_path, csv_path = root / "results.md", root / "results.csv"
    # Written aside and moved in: another process on the same folder may be writing them too.
    tmp_md, tmp_csv = (p.with_name(f"{p.name}.{os.getpid()}.tmp") for p in (md_path, csv_path))
    tmp_md.write_text("\n".join(md))
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(tmp_csv, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    tmp_md.replace(md_path)
    tmp_csv.replace(csv_path)
    return md_path, csv_path
