"""The three kinds of benchmark job (generate, train, eval), keyed by a hash of what defines them.

A job's hash covers its own configuration and its dependencies' hashes, never how it is run
(worker counts, videos): two suites that need the same store or run share one folder, and a
changed setting gives a new folder instead of silently reusing a stale result. Every job is an
``anyview`` command run in a subprocess, so the command recorded beside each result is exactly
what produced it, and a job can equally be run by hand or by a cluster scheduler.

Layout under the benchmark folder ``ROOT``::

    datasets/<task>-<hash>.zarr      runs/<policy>-<task>-<hash>/      evals/<policy>-<task>-<hash>/
    jobs/<hash>.json   (status, command, wall time)        logs/<hash>.log   (the command's output)
    jobs/<hash>.lock   (while a process runs the job)      commands.sh       (every command run, in order)

Several processes may run one folder's jobs at once: `anyview.benchmark.lanes`.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from anyview.errors import AnyviewError
from anyview.run_layout import preset_path, run_checkpoint


class JobFailedError(AnyviewError):
    """A benchmark job's command exited non-zero."""


def _digest(obj) -> str:
    return hashlib.sha1(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:10]


@dataclass(frozen=True)
class Job:
    kind: str  # generate | train | eval
    name: str  # human part of the folder name, e.g. "cal_dp-pick_cube"
    key: tuple  # sorted (field, value) pairs: the configuration that defines the result
    deps: tuple[Job, ...] = ()
    # How to run it; not part of the hash (the result does not depend on it).
    run_args: tuple[str, ...] = field(default=(), compare=False)

    @property
    def hash(self) -> str:
        return _digest({"kind": self.kind, "key": [list(kv) for kv in self.key], "deps": [d.hash for d in self.deps]})

    @property
    def config(self) -> dict:
        return dict(self.key)

    def path(self, root: Path) -> Path:
        folder = {"generate": "datasets", "train": "runs", "eval": "evals"}[self.kind]
        suffix = ".zarr" if self.kind == "generate" else ""
        return root / folder / f"{self.name}-{self.hash}{suffix}"

    def marker(self, root: Path) -> Path:
        return root / "jobs" / f"{self.hash}.json"

    def lock(self, root: Path) -> Path:
        return root / "jobs" / f"{self.hash}.lock"

    def log(self, root: Path) -> Path:
        return root / "logs" / f"{self.name}-{self.hash}.log"

    def argv(self, root: Path, resume: bool = False) -> list[str]:
        """The anyview command (without the interpreter) that produces this job's output;
        ``resume``: continue a store that an earlier attempt left unfinished."""
        c = self.config
        out = str(self.path(root))
        if self.kind == "generate":
            a = ["generate", "--task", c["task"], "--episodes", str(c["episodes"]), "--seed", str(c["seed"]),
                 "--image-size", str(c["image_size"]), "--view-space", c["view_space"], "--out", out]  # fmt: skip
            if c.get("canonical"):
                a.append("--canonical-view")
            if resume:
                a.append("--resume")
        elif self.kind == "train":
            (data, *init) = self.deps
            a = [
                "train",
                "--policy",
                c["policy"],
                "--dataset",
                str(data.path(root)),
                "--out",
                out,
                "--preset",
                c["preset"],
            ]
            if init:
                a += ["--init", str(init[0].path(root))]
            a += list(c["overrides"])
        else:
            (run, *estimator) = self.deps
            a = ["eval", "--checkpoint", str(run.path(root)), "--task", c["task"], "--episodes", str(c["episodes"]),
                 "--seed", str(c["seed"]), "--protocol", c["protocol"], "--calib-noise", str(c["calib_noise"]), "--out", out]  # fmt: skip
            if c["protocol"] == "multi-view":
                a += ["--n-views", str(c["n_views"])]
            if c.get("view_space"):
                a += ["--view-space", c["view_space"]]
            if c.get("sampler"):
                a += ["--sampler", c["sampler"]]
            if c.get("inference_steps"):
                a += ["--inference-steps", str(c["inference_steps"])]
            if estimator:
                a += ["--calib", "estimated", "--estimator", str(estimator[0].path(root))]
        return a + list(self.run_args)

    def command(self, root: Path) -> str:
        return shlex.join(["anyview", *self.argv(root)])

    def status(self, root: Path) -> dict | None:
        m = self.marker(root)
        if not m.exists():
            return None
        try:
            return json.loads(m.read_text())
        except json.JSONDecodeError:
            return None  # a marker cut short by a crash: the job is simply not done

    def done(self, root: Path) -> bool:
        s = self.status(root)
        if not s or s.get("status") != "done":
            return False
        out = self.path(root)
        if self.kind == "eval":
            return (out / "eval_info.json").exists()
        if self.kind == "train":  # a published (restored) run folder holds its config, not its weights
            return run_checkpoint(out) is not None
        return out.exists()


def make_job(kind: str, name: str, config: dict, deps: tuple[Job, ...] = (), run_args: tuple[str, ...] = ()) -> Job:
    key = tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in config.items()))
    return Job(kind, name, key, tuple(deps), tuple(run_args))


def _walk(jobs: list[Job], stop=lambda j: False) -> list[Job]:
    """``jobs`` and what they need, dependencies first, each once; below a job for which
    ``stop`` holds the walk neither goes nor lists it."""
    seen: dict[str, Job | None] = {}

    def visit(j: Job) -> None:
        if j.hash in seen:
            return
        if stop(j):
            seen[j.hash] = None
            return
        for d in j.deps:
            visit(d)
        seen[j.hash] = j

    for j in jobs:
        visit(j)
    return [j for j in seen.values() if j is not None]


def closure(jobs: list[Job]) -> list[Job]:
    """Every job needed by ``jobs``, dependencies first, each once."""
    return _walk(jobs)


def preset_digest(name: str) -> str | None:
    """A digest of the preset file's contents. A train job's hash names its preset, not what the
    preset says, so a finished run records this digest to tell when the preset changed since."""
    path = preset_path(name)
    if not path.exists():
        return None
    text = path.read_text()
    base = re.search(r"^base:\s*(\S+)", text, re.MULTILINE)  # a variant preset changes when its base does
    return _digest(text + (preset_digest(base.group(1)) or "") if base and base.group(1) != name else text)


def stale_presets(jobs: list[Job], root: Path) -> list[Job]:
    """Finished train jobs among ``jobs`` (and their dependencies) whose preset file changed
    after they ran. Runs recorded before the digest existed are not flagged."""
    out, digests = [], {}  # one read of each preset file, however many runs name it
    for j in closure(jobs):
        rec = j.status(root) or {}
        preset = j.config.get("preset")
        done = j.kind == "train" and rec.get("status") == "done"
        if done and preset and rec.get("preset_sha"):
            if preset not in digests:
                digests[preset] = preset_digest(preset)
            if rec["preset_sha"] != digests[preset]:
                out.append(j)
    return out


def pending(jobs: list[Job], root: Path) -> list[Job]:
    """The jobs still to run for ``jobs``, dependencies first: a done job needs nothing below it
    (a finished evaluation does not need its checkpoint or store again), so results restored
    from a published copy are not recomputed."""
    return _walk(jobs, lambda j: j.done(root))


def _write_json(path: Path, obj: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")  # two processes may write the same file
    tmp.write_text(json.dumps(obj, indent=2))
    tmp.replace(path)


def run_job(job: Job, root: Path, env: dict[str, str] | None = None) -> dict:
    """Run one job's command (its dependencies must be done), logging to ``logs/``; resumable:
    a store is continued with ``--resume``, a run folder resumes from its last checkpoint, an
    evaluation (minutes) is simply redone."""
    out = job.path(root)
    if job.kind == "generate" and out.exists() and not any((out / m).exists() for m in (".zgroup", "zarr.json")):
        shutil.rmtree(out)  # cut short before the store existed: nothing to resume
    if job.kind == "eval" and out.exists():
        shutil.rmtree(out)
    resume = job.kind == "generate" and out.exists()
    cmd = shlex.join(["anyview", *job.argv(root, resume)])
    log = job.log(root)
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(root / "commands.sh", "a") as f:
        f.write(cmd + "\n")
    record = {"kind": job.kind, "name": job.name, "hash": job.hash, "config": job.config,
              "deps": [d.hash for d in job.deps], "output": str(out), "command": cmd, "log": str(log),
              "status": "running", "started": time.strftime("%Y-%m-%dT%H:%M:%S")}  # fmt: skip
    if job.kind == "train" and job.config.get("preset"):
        record["preset_sha"] = preset_digest(job.config["preset"])
    prev = job.status(root) or {}
    # Attempts that failed add to the time; a done job rerun because its output is gone starts anew.
    spent = 0.0 if prev.get("status") == "done" else float(prev.get("wall_s", 0.0))
    if prev.get("status") == "running" and prev.get("started") and log.exists():
        # Killed mid-run (no wall time recorded): it ran until its log last changed.
        started = time.mktime(time.strptime(prev["started"], "%Y-%m-%dT%H:%M:%S"))
        spent += max(0.0, log.stat().st_mtime - started)
    record["wall_s_earlier_attempts"] = spent
    _write_json(job.marker(root), record)
    t0 = time.perf_counter()
    with open(log, "a") as f:
        f.write(f"$ {cmd}\n")
        f.flush()
        rc = subprocess.run([sys.executable, "-m", "anyview", *job.argv(root, resume)], stdout=f, stderr=subprocess.STDOUT, check=False,
                            env={**os.environ, **(env or {})}).returncode  # fmt: skip
    wall = time.perf_counter() - t0
    # A resumed job's time adds to what its interrupted attempts already spent.
    record.update(wall_s=wall + spent, finished=time.strftime("%Y-%m-%dT%H:%M:%S"), returncode=rc)
    if rc != 0:
        record["status"] = "failed"
        _write_json(job.marker(root), record)
        raise JobFailedError(f"{job.kind} {job.name} failed (exit {rc}): {_last_line(log)} (log: {log})")
    record["status"] = "done"
    _write_json(job.marker(root), record)
    return record


def _last_line(log: Path) -> str:
    lines = [ln.strip() for ln in log.read_text(errors="replace").replace("\r", "\n").splitlines() if ln.strip()]
    return lines[-1] if lines else "no output"
