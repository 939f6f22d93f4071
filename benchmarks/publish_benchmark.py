"""Copy what a benchmark folder's report links to into the docs (or any folder), without the
stores and checkpoints: results.md/csv, plots, commands.sh, suites.json, every job marker, and per
finished evaluation its eval_info.json and contact sheet, per training its config and loss curves.

    python benchmarks/publish_benchmark.py outputs/table2_cpu docs/results/table2_cpu

The links in results.md are relative to the folder, so they hold in the copy. Rerun it as cells
finish: it overwrites the copy's files with the folder's and never deletes any.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

KEEP_TOP = ("results.md", "results.csv", "commands.sh", "suites.json")
KEEP_EVAL = ("eval_info.json", "contact_sheet.png")
KEEP_RUN = ("config.yaml", "loss_curve.png", "stage2/loss_curve.png", "stage1/loss_curve.png", "stage2/config.yaml")


def publish(src: Path, dest: Path) -> list[Path]:
    if not (src / "results.md").exists():
        raise SystemExit(f"error: {src} has no results.md: not a benchmark folder (anyview benchmark --out)")
    files = [src / f for f in KEEP_TOP if (src / f).exists()]
    files += sorted((src / "plots").glob("*.png")) + sorted((src / "jobs").glob("*.json"))
    for ev in sorted((src / "evals").glob("*")):
        if (ev / "eval_info.json").exists():  # finished evaluations only
            files += [ev / f for f in KEEP_EVAL if (ev / f).exists()]
    for run in sorted((src / "runs").glob("*")):
        files += [run / f for f in KEEP_RUN if (run / f).exists()]
    out = []
    for f in files:
        to = dest / f.relative_to(src)
        to.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(f, to)
        out.append(to)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("src", type=Path, help="the benchmark folder (anyview benchmark --out)")
    ap.add_argument("dest", type=Path, help="where the copy goes, e.g. docs/results/table2_cpu")
    a = ap.parse_args(argv)
    n = publish(a.src, a.dest)
    print(f"copied {len(n)} files to {a.dest}", file=sys.stderr)


if __name__ == "__main__":
    main()
