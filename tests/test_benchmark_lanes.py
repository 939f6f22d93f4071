"""Several processes on one benchmark folder: each job runs once, dependencies first, a dead
process's claim is taken over, and a job finished elsewhere is not run again."""

import json
import socket
import subprocess
import threading
import time

import pytest

from anyview.benchmark.jobs import JobFailedError, make_job
from anyview.benchmark.lanes import claim, holder, release, run_jobs


def _jobs():
    # gen -> a -> c and gen -> b -> d: two branches two lanes can share
    gen = make_job("eval", "gen", {"n": 0})
    a, b = make_job("eval", "a", {"n": 1}, (gen,)), make_job("eval", "b", {"n": 2}, (gen,))
    return [gen, a, b, make_job("eval", "c", {"n": 3}, (a,)), make_job("eval", "d", {"n": 4}, (b,))]


def _finish(job, root):
    """What a real job leaves: its output (eval_info.json) and a done marker."""
    job.path(root).mkdir(parents=True)
    (job.path(root) / "eval_info.json").write_text("{}")
    job.marker(root).parent.mkdir(parents=True, exist_ok=True)
    job.marker(root).write_text(json.dumps({"status": "done"}))
    return {"name": job.name}


def test_two_lanes_share_one_folder_each_job_once_dependencies_first(tmp_path):
    jobs, log, lock = _jobs(), [], threading.Lock()
    waited, b_started = threading.Event(), threading.Event()

    def run(job):
        with lock:
            log.append((threading.current_thread().name, job.name, "start", time.monotonic()))
        if job.name == "gen":
            assert waited.wait(10), "the other lane never waited for the store it needs"
        if job.name == "b":
            b_started.set()
        if job.name == "a":  # a lane inside `a` cannot start `b`: the other lane must take it
            assert b_started.wait(10), "the other lane never took the free branch"
        time.sleep(0.02)
        with lock:
            log.append((threading.current_thread().name, job.name, "end", time.monotonic()))
        return _finish(job, tmp_path)

    def event(what, job, info):
        if what == "waiting":
            assert info["pid"] is not None and info["name"] in {"gen", "a", "b", "c", "d"}
            if info["name"] == "gen":
                waited.set()

    errors = []

    def lane():
        try:
            run_jobs(jobs, tmp_path, run=run, on_event=event, poll_s=0.01)
        except BaseException as e:  # noqa: BLE001 - surfaced below
            errors.append(e)

    lanes = [threading.Thread(target=lane, name=f"lane{i}") for i in range(2)]
    for t in lanes:
        t.start()
        time.sleep(0.05)  # lane0 claims the store first
    for t in lanes:
        t.join(30)
    assert not errors, errors
    starts = [name for _, name, what, _ in log if what == "start"]
    assert sorted(starts) == ["a", "b", "c", "d", "gen"]  # each once
    assert {lane for lane, *_ in log} == {"lane0", "lane1"}
    t = {(name, what): at for _, name, what, at in log}
    for j in jobs:
        for d in j.deps:
            assert t[(d.name, "end")] <= t[(j.name, "start")], (d.name, j.name)
    assert not list((tmp_path / "jobs").glob("*.lock"))  # every claim let go


def test_a_job_finished_elsewhere_is_skipped_not_rerun(tmp_path):
    jobs, ran, seen = _jobs(), [], []
    _finish(jobs[0], tmp_path)
    _finish(jobs[1], tmp_path)
    out = run_jobs(jobs, tmp_path, run=lambda j: ran.append(j.name) or _finish(j, tmp_path),
                   on_event=lambda what, j, info: seen.append((what, j.name)))  # fmt: skip
    assert ran == ["b", "c", "d"] and [x["name"] for x in out] == ["b", "c", "d"]
    assert ("skipped", "gen") in seen and ("skipped", "a") in seen


def test_a_dead_processs_claim_is_taken_over_and_a_live_one_is_not(tmp_path):
    job = _jobs()[0]
    p = subprocess.Popen(["true"])
    p.wait()  # its pid is now free: the lock it "held" is stale
    job.lock(tmp_path).parent.mkdir(parents=True)
    job.lock(tmp_path).write_text(json.dumps({"pid": p.pid, "host": socket.gethostname(), "name": job.name}))
    assert holder(job, tmp_path) is None and claim(job, tmp_path)
    assert holder(job, tmp_path)["pid"] != p.pid  # ours now
    assert not claim(job, tmp_path)  # a live holder (this process) keeps it
    release(job, tmp_path)
    assert not job.lock(tmp_path).exists()
    # Another host's process cannot be checked from here: its claim stands until deleted by hand.
    job.lock(tmp_path).write_text(json.dumps({"pid": 1, "host": "elsewhere", "name": job.name}))
    assert not claim(job, tmp_path) and holder(job, tmp_path)["host"] == "elsewhere"
    release(job, tmp_path)  # not ours: left in place
    assert job.lock(tmp_path).exists()


def test_a_failing_job_lets_go_of_its_claim_and_another_lane_runs_it(tmp_path):
    jobs = _jobs()[:1]

    def fail(job):
        raise JobFailedError("train gen failed (exit 1)")

    with pytest.raises(JobFailedError, match="failed"):
        run_jobs(jobs, tmp_path, run=fail)
    assert not jobs[0].lock(tmp_path).exists()
    assert [x["name"] for x in run_jobs(jobs, tmp_path, run=lambda j: _finish(j, tmp_path))] == ["gen"]


def test_a_dependency_nobody_runs_is_one_clear_error_not_a_hang(tmp_path):
    _gen, a = _jobs()[:2]  # `a` needs `gen`, which is neither done nor in the list nor claimed
    with pytest.raises(JobFailedError, match="a wait on a dependency that is neither done nor running anywhere"):
        run_jobs([a], tmp_path, run=lambda j: _finish(j, tmp_path), sleep=lambda s: None)


def test_beside_another_runner_trainings_go_before_evaluations(tmp_path, monkeypatch):
    from anyview.benchmark.jobs import Job

    gen = make_job("generate", "gen", {"n": 0})
    a, b = make_job("train", "train_a", {"n": 1}, (gen,)), make_job("train", "train_b", {"n": 2}, (gen,))
    todo = [a, make_job("eval", "eval_a", {"n": 3}, (a,)), b, make_job("eval", "eval_b", {"n": 4}, (b,))]
    done = {"gen"}
    monkeypatch.setattr(Job, "done", lambda self, root: self.name in done)  # no real outputs needed

    def run(job):
        done.add(job.name)
        return {"name": job.name}

    alone = [x["name"] for x in run_jobs(todo, tmp_path, run=run)]
    done.intersection_update({"gen"})
    # a live runner (pid 1 of this host) holds a job of the same folder
    gen.lock(tmp_path).write_text(json.dumps({"pid": 1, "host": socket.gethostname(), "name": "elsewhere"}))
    beside = [x["name"] for x in run_jobs(todo, tmp_path, run=run)]
    assert alone == ["train_a", "eval_a", "train_b", "eval_b"]  # alone: each training's results early
    assert beside == ["train_a", "train_b", "eval_a", "eval_b"]  # beside: no lane waits on a training
