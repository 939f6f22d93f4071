"""Several runners on one benchmark folder: two `anyview benchmark` lanes on one machine, or one
per node on a shared file system. Each job is claimed by creating ``jobs/<hash>.lock``
exclusively; a runner runs only the jobs it claimed, skips those another one finished, and
waits for a dependency another one holds, so every job runs once whatever the number of
runners. A lock left by a dead runner of this host is taken over."""

from __future__ import annotations

import json
import os
import socket
import time
from collections.abc import Callable
from pathlib import Path

from anyview.benchmark.jobs import Job, JobFailedError, run_job

# A lock whose file is still empty this long after it was made belongs to a process that died
# between creating and writing it.
_EMPTY_LOCK_S = 60.0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    return True


def holder(job: Job, root: Path) -> dict | None:
    """Who holds ``job``'s lock (its record: pid, host, started), or None when nobody does. A
    lock left by a process of this host that is gone (killed, crashed) is removed, so its job can
    be claimed again; one from another host is trusted until deleted by hand."""
    return _holder(job.lock(root), job.name)


def _holder(lock: Path, name: str) -> dict | None:
    try:
        text = lock.read_text()
        age = time.time() - lock.stat().st_mtime
    except FileNotFoundError:
        return None
    try:
        rec = json.loads(text)
    except json.JSONDecodeError:
        rec = None
    if rec is None:
        if age < _EMPTY_LOCK_S:
            return {"pid": None, "host": None, "name": name}
    elif rec.get("host") != socket.gethostname() or _alive(int(rec.get("pid", -1))):
        return rec
    lock.unlink(missing_ok=True)
    return None


def claim(job: Job, root: Path) -> bool:
    """Take ``job``'s lock for this process; False when another live process holds it."""
    lock = job.lock(root)
    lock.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(2):  # the second try follows the removal of a dead process's lock
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            if holder(job, root) is not None:
                return False
            continue
        with os.fdopen(fd, "w") as f:
            json.dump({"pid": os.getpid(), "host": socket.gethostname(), "name": job.name,
                       "started": time.strftime("%Y-%m-%dT%H:%M:%S")}, f)  # fmt: skip
        return True
    return False


def release(job: Job, root: Path) -> None:
    lock = job.lock(root)
    try:
        rec = json.loads(lock.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return
    if rec.get("pid") == os.getpid() and rec.get("host") == socket.gethostname():
        lock.unlink(missing_ok=True)


def _others_running(root: Path) -> bool:
    """Whether another live runner holds a job of this folder now."""
    me = (os.getpid(), socket.gethostname())
    for lock in (root / "jobs").glob("*.lock"):
        rec = _holder(lock, lock.stem)
        if rec is not None and (rec.get("pid"), rec.get("host")) != me:
            return True
    return False


def run_jobs(todo: list[Job], root: Path, run: Callable[[Job], dict] | None = None,
             on_event: Callable[[str, Job, dict | None], None] = lambda what, job, info: None,
             poll_s: float = 15.0, sleep: Callable[[float], None] = time.sleep) -> list[dict]:  # fmt: skip
    """Run ``todo`` (dependencies first, as `pending` gives it) beside any other process working
    on the same folder; returns the records of the jobs this process ran.

    Each turn takes the first job whose dependencies are done and whose lock this process gets.
    Alone, that is ``todo``'s order (each training's evaluations follow it, so results come
    early); beside another runner, stores and trainings go before evaluations, since an idle lane
    can take an evaluation at any time but waits for a training. A job another process finished
    meanwhile is skipped; when every job left waits on one that
    another process holds, this one sleeps ``poll_s`` and looks again. A job whose holder failed
    is simply run here. ``on_event(what, job, info)`` reports "start", "done", "skipped" (finished
    elsewhere) and "waiting" (info: the holder's lock record)."""
    run = run or (lambda j: run_job(j, root))
    left, ran, stuck = list(todo), [], 0
    while left:
        job, held = None, None
        order = sorted(left, key=lambda j: j.kind == "eval") if _others_running(root) else list(left)
        for j in order:
            if j.done(root):  # finished by another process
                left.remove(j)
                on_event("skipped", j, None)
                continue
            if not all(d.done(root) for d in j.deps):
                continue
            if not claim(j, root):
                held = held or holder(j, root)
                continue
            if j.done(root):  # finished between the look above and the claim
                release(j, root)
                left.remove(j)
                on_event("skipped", j, None)
                continue
            job = j
            break
        if job is None:
            if not left:
                break
            if held is None:
                # Nothing runnable and nothing held: a dependency is neither done nor to be run
                # here. Look once more (another process may have just finished and let go).
                stuck += 1
                if stuck > 1:
                    names = ", ".join(j.name for j in left)
                    raise JobFailedError(f"jobs {names} wait on a dependency that is neither done nor running anywhere")
                sleep(min(poll_s, 1.0))
                continue
            on_event("waiting", left[0], held)
            sleep(poll_s)
            continue
        stuck = 0
        on_event("start", job, None)
        try:
            ran.append(run(job))
        finally:
            release(job, root)
        left.remove(job)
        on_event("done", job, ran[-1])
    return ran
