"""``anyview benchmark``: a suite of the paper's experiments, generate -> train -> evaluate -> report.

The suites and scales are in :mod:`anyview.benchmark.suites`, the jobs in
:mod:`anyview.benchmark.jobs`, the report in :mod:`anyview.benchmark.report`. A benchmark folder
may hold several suites (and scales); ``suites.json`` remembers what was asked of each, so that
results.md always shows all of them, and jobs they share run once.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from anyview.benchmark.jobs import Job, closure, pending, stale_presets
from anyview.benchmark.lanes import run_jobs
from anyview.benchmark.report import write_report
from anyview.benchmark.suites import SCALES, SUITES, Table, build_suite
from anyview.errors import BadConfigError

__all__ = ["SCALES", "SUITES", "build_suite", "register", "run_benchmark", "run_cli"]


def _union(a: list[str] | None, b: list[str] | None) -> list[str] | None:
    if a is None or b is None:
        return None  # one of the runs asked for the suite's defaults: show all of them
    return a + [x for x in b if x not in a]


def _registry(root: Path) -> dict:
    p = root / "suites.json"
    if not p.exists():
        return {}
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError:
        raise BadConfigError(f"{p} is not valid JSON; delete it to start the report afresh") from None


def register(root: Path, asked: dict) -> dict:
    """Add what was asked of each suite (``suites.json``'s entries: suite:scale -> its suite, scale,
    tasks and methods) to the folder's registry, the union with what it already holds; returns
    the registry written."""
    reg = _registry(root)
    for key, args in asked.items():
        prev = reg.get(key)
        reg[key] = {**args, "tasks": _union(prev["tasks"], args["tasks"]) if prev else args["tasks"],
                    "methods": _union(prev["methods"], args["methods"]) if prev else args["methods"]}  # fmt: skip
    tmp = root / f"suites.json.{os.getpid()}.tmp"  # another process may write it too
    tmp.write_text(json.dumps(reg, indent=2))
    tmp.replace(root / "suites.json")
    return reg


def _tables_of_registry(reg: dict, workers: int) -> dict[str, tuple[dict, list[Table]]]:
    out = {}
    for key, args in reg.items():
        if args["scale"] in SCALES and args["suite"] in SUITES:
            out[key] = (
                args,
                build_suite(args["suite"], args["scale"], args.get("tasks"), args.get("methods"), workers,
                            eval_seed=args.get("eval_seed")),
            )
    return out


def run_benchmark(suite: str, scale: str, out: str | Path, tasks: list[str] | None = None, methods: list[str] | None = None,
                  workers: int = 2, dry_run: bool = False, report_only: bool = False, progress: bool = True,
                  threads: int | None = None, eval_seed: int | None = None) -> dict:  # fmt: skip
    """Run what suite ``suite`` still needs and rewrite the report; returns what ran.
    ``eval_seed``: evaluate from that seed on (the test seeds, 200000) instead of the scale's
    development seeds; the report shows it as a suite of its own beside the other."""
    if workers < 1:
        raise BadConfigError(f"--workers must be >= 1, got {workers}")
    if threads is not None and threads < 1:
        raise BadConfigError(f"--threads must be >= 1, got {threads}")
    root = Path(out)
    tables = build_suite(suite, scale, tasks, methods, workers, threads, eval_seed)  # refuses unknown names before anything is written
    cells = [c.job for t in tables for c in t.cells]
    jobs = closure(cells)
    if dry_run:
        todo = pending(cells, root)
        for j in todo:
            print(j.command(root))
        return {"todo": len(todo), "jobs": len(jobs), "ran": []}
    root.mkdir(parents=True, exist_ok=True)
    key = f"{suite}:{scale}" + ("" if eval_seed is None else f":seed{eval_seed}")
    asked = {"suite": suite, "scale": scale, "tasks": tasks, "methods": methods}
    if eval_seed is not None:  # only then: older registries' entries stay as they were
        asked["eval_seed"] = int(eval_seed)
    reg = register(root, {key: asked})

    def report() -> None:
        write_report(root, _tables_of_registry(reg, workers))

    for j in stale_presets(cells, root):
        print(f"note: {j.path(root)} was trained with an older `{j.config['preset']}` preset (configs/{j.config['preset']}.yaml "
              "changed since); its results are reused as they are: delete the folder and its jobs/ marker to retrain it")  # fmt: skip
    ran: list[dict] = []
    todo: list[Job] = [] if report_only else pending(cells, root)
    if todo:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc=f"benchmark {suite}", unit="job", disable=not progress)
        started = 0

        def event(what: str, j: Job, info: dict | None) -> None:
            nonlocal started
            if what == "start":
                started += 1
                bar.set_postfix_str(f"{j.kind} {j.name}")
                bar.write(f"[{started}/{len(todo)}] {j.kind} {j.name}: {j.command(root)}\n    log: {j.log(root)}")
            elif what == "waiting":
                who = f"pid {info.get('pid')} on {info.get('host')}" if info and info.get("pid") else "another process"
                bar.set_postfix_str(f"waiting: {info.get('name', j.name) if info else j.name} runs in {who}")
            else:  # done here, or skipped: finished by another process
                bar.update()
                if what == "skipped":
                    bar.write(f"{j.kind} {j.name}: finished by another process")
                try:
                    report()  # partial results are readable while the rest runs
                except Exception as e:  # noqa: BLE001 - a report bug must not stop the jobs still to run
                    bar.write(f"warning: the report could not be written ({type(e).__name__}: {e}); the jobs go on")

        try:
            ran = run_jobs(todo, root, on_event=event)
        finally:
            bar.close()
    report()
    return {"todo": len(todo), "jobs": len(jobs), "ran": ran, "results": str(root / "results.md")}


def run_cli(args) -> int:
    def split(s: str | None) -> list[str] | None:
        return [x.strip() for x in s.split(",") if x.strip()] if s else None

    r = run_benchmark(args.suite, args.scale, args.out, split(args.tasks), split(args.methods), args.workers,
                      dry_run=args.dry_run, report_only=args.report_only, threads=args.threads,
                      eval_seed=args.eval_seed)  # fmt: skip
    if args.dry_run:
        print(f"# {r['todo']} of {r['jobs']} jobs to run", flush=True)
        return 0
    print(
        f"benchmark {args.suite}: ran {len(r['ran'])} of {r['jobs']} jobs ({r['jobs'] - r['todo']} reused); wrote {r['results']}"
    )
    return 0
