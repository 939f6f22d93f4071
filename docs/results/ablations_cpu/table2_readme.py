"""Print the eight-task table of README.md ("Results so far") from results.csv, so the table
the README shows is the published CSV and nothing typed by hand:

    .venv/bin/python docs/results/ablations_cpu/table2_readme.py [docs/results/ablations_cpu/results.csv]

Each cell: the success rate linked to its eval_info.json, its 95% Wilson interval and its
training's wall time (all stages); "not run" where the cell has no result yet. The last rows are
each row's mean over the tasks it has, and the paper's figures for the rows it has (DP, Cal. DP).
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

from anyview.benchmark.suites import ABBREV


def main(path: str) -> None:
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["suite"] == "table2"]
    methods = list(dict.fromkeys(r["row"] for r in rows))
    tasks = list(dict.fromkeys(r["col"] for r in rows))
    cell = {(r["row"], r["col"]): r for r in rows}
    print("| | " + " | ".join(ABBREV.get(t, t) for t in tasks) + " | mean (tasks) |")
    print("|---" * (len(tasks) + 2) + "|")
    for m in methods:
        out, have = [], []
        for t in tasks:
            r = cell[(m, t)]
            if not r["pc_success"]:
                out.append("not run")
                continue
            have.append(float(r["pc_success"]))
            ci = f"{float(r['ci95_low']):.0f}–{float(r['ci95_high']):.0f}"
            mins = f" · {float(r['train_s']) / 60:.0f} min" if r["train_s"] else ""
            out.append(f"[{float(r['pc_success']):.0f}%]({r['eval_info']}) ({ci}){mins}")
        mean = f"**{sum(have) / len(have):.1f}** ({len(have)})" if have else "—"
        print(f"| {m} | " + " | ".join(out) + f" | {mean} |")
    cited = [m for m in methods if any(cell[(m, t)]["paper_pc_success"] for t in tasks)]  # the paper's rows
    paper = ["*" + " / ".join(cell[(m, t)]["paper_pc_success"] or "—" for m in cited) + "*" for t in tasks]
    print("| *the paper: " + " / ".join(cited) + "* | " + " | ".join(paper) + " | |")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else str(Path(__file__).with_name("results.csv")))
