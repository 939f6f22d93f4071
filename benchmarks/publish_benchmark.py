"""Copy what a benchmark folder's report links to into the docs (or any folder), without the
stores and checkpoints: results.md/csv, plots, commands.sh, suites.json, every job marker, and per
finished evaluation its eval_info.json and contact sheet, per training its config and loss curves.

    python benchmarks/publish_benchmark.py outputs/table2_cpu docs/results/table2_cpu

The links in results.md are relative to the folder, so they hold in the copy. Rerun it as cells
finish: it overwrites the copy's files with the folder's and never deletes any. commands.sh,
a log, is merged instead: the copy keeps the commands it has and gains the folder's new ones.

    python benchmarks/publish_benchmark.py --restore docs/results/table2_cpu outputs/table2_cpu

goes the other way, for a new machine (or a wiped outputs/): the finished evaluations, their job
markers and the runs' configs and metrics come back, so ``anyview benchmark`` reports them and
runs only the cells still missing (a done evaluation needs neither its checkpoint nor its store).
It never overwrites a file the benchmark folder already has; its commands.sh gets the published
commands in front of its own.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

KEEP_TOP = ("results.md", "results.csv", "suites.json")
LOG = "commands.sh"  # append-only: merged, never overwritten
KEEP_EVAL = ("eval_info.json", "contact_sheet.png")
KEEP_RUN = ("config.yaml", "loss_curve.png", "metrics.jsonl", "stage2/loss_curve.png", "stage1/loss_curve.png",
            "stage2/config.yaml", "stage2/metrics.jsonl")


def merge_logs(old: list[str], new: list[str]) -> list[str]:
    """``old`` then the lines of ``new`` it does not already end with: a log that ran on after
    it was copied (``new`` starts with a tail of ``old``) joins without repeating the overlap."""
    for k in range(min(len(old), len(new)), 0, -1):
        if old[-k:] == new[:k]:
            return old + new[k:]
    return old + new


def _merge_log_file(first: Path, then: Path, to: Path) -> Path | None:
    """Write ``to`` = merge of ``first`` and ``then`` (either may be missing) if that changes it."""
    if not first.exists() and not then.exists():
        return None

    def read(f: Path) -> list[str]:
        return f.read_text().splitlines() if f.exists() else []

    merged = merge_logs(read(first), read(then))
    if to.exists() and read(to) == merged:
        return None
    to.parent.mkdir(parents=True, exist_ok=True)
    tmp = to.with_suffix(".tmp")
    tmp.write_text("".join(line + "\n" for line in merged))
    tmp.replace(to)  # atomic: a cut-short merge leaves the old log whole
    return to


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
    log = _merge_log_file(first=dest / LOG, then=src / LOG, to=dest / LOG)
    return out + ([log] if log else [])


def restore(pub: Path, root: Path) -> list[Path]:
    """Put a published copy's finished results back into the benchmark folder ``root``."""
    if not (pub / "results.md").exists() or not (pub / "jobs").is_dir():
        raise SystemExit(f"error: {pub} is not a published benchmark (no results.md and jobs/)")
    files, done = [], set()
    for m in sorted((pub / "jobs").glob("*.json")):
        try:
            rec = json.loads(m.read_text())
        except json.JSONDecodeError:
            raise SystemExit(f"error: {m} is not valid JSON") from None
        if rec.get("status") == "done":  # a job cut short stays to be run, from nothing
            files.append(m)
            done.add(m.stem)
    for kind in ("evals", "runs"):  # folders are <name>-<hash>
        for folder in sorted((pub / kind).glob("*")):
            if folder.name.rsplit("-", 1)[-1] in done:
                files += sorted(f for f in folder.rglob("*") if f.is_file())
    out = []
    for f in files:
        to = root / f.relative_to(pub)
        if to.exists():
            continue  # the live folder's own results win
        to.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(f, to)
        out.append(to)
    log = _merge_log_file(first=pub / LOG, then=root / LOG, to=root / LOG)
    out += [log] if log else []
    # What was asked of each suite, so the report shows the restored cells beside the new ones.
    if (pub / "suites.json").exists():
        from anyview.benchmark import register

        root.mkdir(parents=True, exist_ok=True)
        register(root, json.loads((pub / "suites.json").read_text()))
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("src", type=Path, help="the benchmark folder (anyview benchmark --out); with --restore, the published copy")
    ap.add_argument("dest", type=Path, help="where the copy goes, e.g. docs/results/table2_cpu; with --restore, the benchmark folder")
    ap.add_argument("--restore", action="store_true", help="copy a published copy's finished results back into a benchmark folder")
    a = ap.parse_args(argv)
    n = restore(a.src, a.dest) if a.restore else publish(a.src, a.dest)
    print(f"copied {len(n)} files to {a.dest}", file=sys.stderr)


if __name__ == "__main__":
    main()
