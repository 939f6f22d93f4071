"""`anyview benchmark`: suites as hashed jobs shared between suites, a tiny end-to-end run whose
report links every number to its eval_info.json, reuse on rerun, resume after a lost job, and
refusals."""

from __future__ import annotations

import csv
import json
import re
import subprocess
import sys
import types
from pathlib import Path

import pytest
from cli_inprocess import anyview

from anyview.benchmark import run_benchmark
from anyview.benchmark.jobs import JobFailedError, closure, run_job
from anyview.benchmark.suites import SCALES, Builder, Scale, build_suite
from anyview.errors import AnyviewError

TINY_TRAIN = (
    "max_steps=2", "batch_size=8", "epochs=1", "stage2_epochs=1", "warmup_steps=1", "log_every=1", "val_fraction=0.0",
    "threads=1", "policy.image_size=32", "policy.crop=28", "policy.encoder_dim=16", "policy.state_embed_dim=16", "policy.down_dims=[16,32,64]",
    "policy.diffusion_step_embed_dim=16", "policy.n_groups=4", "policy.num_inference_steps=2", "policy.n_obs=2",
)  # fmt: skip
TINY = Scale("tiny", "cpu", 32, 2, 1, (1, 2), train_overrides=TINY_TRAIN, videos=0)  # one evaluation episode: every job still runs


@pytest.fixture()
def tiny(monkeypatch):
    monkeypatch.setitem(SCALES, "tiny", TINY)
    return "tiny"


@pytest.fixture()
def jobs_in_process(monkeypatch):
    """Each job's ``python -m anyview ...`` through anyview.cli.main in this process, its output
    into the job's log as before: the same commands, logs, markers and resumes without a fresh
    interpreter per job. The subprocess itself (exit status, log) is what
    test_a_failing_job_stops_with_its_log runs for real."""
    from anyview.benchmark import jobs as J

    def run(argv, stdout, stderr=None, check=False, env=None):
        assert argv[:3] == [sys.executable, "-m", "anyview"], argv
        r = anyview(*argv[3:], env=env)
        stdout.write(r.stdout + r.stderr)
        stdout.flush()
        return subprocess.CompletedProcess(argv, r.returncode)

    monkeypatch.setattr(J, "subprocess", types.SimpleNamespace(run=run, STDOUT=subprocess.STDOUT))


def test_hashes_ignore_how_jobs_run_and_suites_share_jobs():
    a, b = Builder(SCALES["cpu"], workers=1), Builder(SCALES["cpu"], workers=4, threads=1)
    assert a.dataset("pick_cube").hash == b.dataset("pick_cube").hash
    # threads is how a training runs: the same job, told to the command only
    ja, jb = a.method_run("pm_dp", "pick_cube"), b.method_run("pm_dp", "pick_cube")
    assert ja.hash == jb.hash and "threads=1" in jb.argv(Path("B")) and "threads=1" not in ja.argv(Path("B"))
    assert ja.argv(Path("B"))[-1] == "checkpoint_every=0"  # no step_N.pt: a suite evaluates the final policy
    assert a.dataset("pick_cube").hash != a.dataset("pick_cube", episodes=50).hash
    t2 = closure([c.job for t in build_suite("table2", "cpu", ["pick_cube"], ["dp", "cal_dp"]) for c in t.cells])
    noise = closure([c.job for t in build_suite("calib_noise", "cpu", ["pick_cube"], ["cal_dp"]) for c in t.cells])
    shared = {j.hash for j in t2} & {j.hash for j in noise}
    # the store, DP (= Cal. DP's stage 1), Cal. DP without training noise, and its noise-free evaluation
    assert len(shared) == 4
    cal = next(j for j in t2 if j.kind == "train" and j.config["policy"] == "cal_dp")
    assert [d.kind for d in cal.deps] == ["generate", "train"] and cal.deps[1].config["policy"] == "dp"
    # the paper's Table 2 grid, all of it, with every baseline at the cpu scale, and our PM-DP row
    full = build_suite("table2", "cpu")
    assert len(full[0].cells) == 8 * 8 and full[0].paper[("Cal. DP", "push_stick")] == 80
    assert "PM-DP (ours)" in full[0].rows and not any(r == "PM-DP (ours)" for r, _ in full[0].paper)
    # A method that is a policy with its own settings: pm_dp without depth, a job of its own.
    plane = a.method_run("pm_dp_plane", "pick_cube")
    assert plane.config["policy"] == "pm_dp" and "policy.extra.pm_depth=plane" in plane.config["overrides"]
    assert plane.hash != ja.hash and plane.argv(Path("B"))[:3] == ["train", "--policy", "pm_dp"]
    assert plane.name.startswith("pm_dp_plane-")


def test_lr_suite_takes_any_method_and_reuses_the_presets_own_rate():
    (t,) = build_suite("lr", "cpu", ["pick_cube"], ["pm_dp"])
    runs = {c.fields["lr"]: c.job.deps[0] for c in t.cells}
    # the cpu preset's own 5e-4 is pm_dp's run of every other suite; the other two override it
    assert runs[5e-4].hash == Builder(SCALES["cpu"]).method_run("pm_dp", "pick_cube").hash
    assert [o for o in runs[1e-4].config["overrides"] if o.startswith("lr=")] == ["lr=1e-4"]
    assert len({r.hash for r in runs.values()}) == 3 and t.title == "Table 8: learning rate, PM-DP (ours)" and not t.paper
    (dp,) = build_suite("lr", "cpu")  # the paper's table: DP, three tasks, its numbers beside
    assert len(dp.cells) == 9 and dp.paper[("1e-4", "push_stick")] == 60


def test_background_suite_trains_each_method_with_and_without_removal_on_one_store():
    (t,) = build_suite("background", "cpu")
    runs = {(c.fields["method"], c.col): c.job.deps[0] for c in t.cells}
    assert sorted(runs) == [(m, c) for m in ("dp", "pm_dp") for c in ("background removed", "with background")]
    assert len({r.deps[0].hash for r in runs.values()}) == 1  # one store, pick_cube_clutter's
    assert runs["dp", "with background"].deps[0].config["task"] == "pick_cube_clutter"
    for m in ("dp", "pm_dp"):
        kept, removed = runs[m, "with background"].config["overrides"], runs[m, "background removed"].config["overrides"]
        assert "policy.background_removal=workspace" in removed and set(removed) - set(kept) == {"policy.background_removal=workspace"}
    assert t.paper[("DP", "background removed")] == 38 and "real robot" in t.note


def test_crossfit_trains_stage_2_on_the_other_half_of_the_seeds():
    cells = build_suite("crossfit", "cpu")[0].cells
    runs = {c.fields["method"]: c.job.deps[0] for c in cells}
    dp, paper, lifted = runs["dp"], runs["cal_dp"], runs["cal_dp_lifted_copy"]
    first, second = dp.deps[0].config, paper.deps[0].config
    assert (first["episodes"], first["seed"]) == (150, 0) and (second["episodes"], second["seed"]) == (150, 150)
    # both twins start from the evaluated DP (the same job), and train longer than table2's stage 2
    assert paper.deps[1].hash == lifted.deps[1].hash == dp.hash
    assert paper.config["overrides"][-2:] == ("max_steps=4000", "stage2_epochs=80")
    assert "policy.cal_lift_encoder=copy" in lifted.config["overrides"]
    with pytest.raises(AnyviewError, match="suite crossfit has rows"):
        build_suite("crossfit", "cpu", methods=["pm_dp"])
    # the one-stage lifted twin has no stage-1 job: it trains DP and twin together on one store
    scratch = Builder(SCALES["cpu"]).method_run("cal_dp_lifted_scratch", "pick_cube")
    assert [d.kind for d in scratch.deps] == ["generate"] and "policy.cal_mode=from_scratch" in scratch.config["overrides"]
    # its long variant is the same training with the later max_steps winning (1.5x the steps)
    long = Builder(SCALES["cpu"]).method_run("cal_dp_lifted_scratch_long", "pick_cube")
    steps = [o for o in long.config["overrides"] if o.startswith("max_steps=")]
    assert steps[-1] == "max_steps=9600" and long.deps[0].hash == scratch.deps[0].hash
    assert set(scratch.config["overrides"]) - {"max_steps=6400"} < set(long.config["overrides"])


def test_refusals(tiny, tmp_path):
    for kw, msg in (
        ({"suite": "nope"}, "unknown suite"), ({"scale": "huge"}, "unknown scale"),
        ({"tasks": ["nope"]}, "unknown task"), ({"methods": ["nope"]}, "unknown method"),
    ):  # fmt: skip
        args = {"suite": "table2", "scale": "cpu", **kw}
        with pytest.raises(AnyviewError, match=msg):
            run_benchmark(args.pop("suite"), args.pop("scale"), tmp_path / "b", **args, progress=False)
    with pytest.raises(AnyviewError, match="takes no --methods"):
        run_benchmark("calib_free", "cpu", tmp_path / "b", methods=["dp"], progress=False)
    assert not (tmp_path / "b").exists()
    r = subprocess.run([sys.executable, "-m", "anyview", "benchmark", "--suite", "nope", "--out", str(tmp_path / "c")],
                       capture_output=True, text=True, check=False)  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "valid suites" in r.stderr


@pytest.mark.slow  # a tiny Table 2 generated, trained, evaluated, reused and resumed (~25 s): make test-slow, and CI, run it
def test_tiny_table2_end_to_end_reuse_and_resume(tiny, jobs_in_process, tmp_path):
    root = tmp_path / "bench"
    r = run_benchmark("table2", tiny, root, tasks=["lift_cube"], methods=["dp", "cal_dp"], workers=1, progress=False)
    assert r["todo"] == 5 and [x["kind"] for x in r["ran"]] == ["generate", "train", "eval", "train", "eval"]
    md = (root / "results.md").read_text()
    links = re.findall(r"\]\((evals/[^)]+/eval_info\.json)\)", md)
    assert len(links) == 2
    for link in links:
        info = json.loads((root / link).read_text())
        assert info["aggregated"]["n_episodes"] == 1 and info["seeds"] == [100000]
        shown = f"{info['aggregated']['pc_success']:.0f}%"
        assert f"[{shown} (" in md
    with open(root / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert {x["row"] for x in rows} == {"DP", "Cal. DP"}
    assert {x["train_labels"] for x in rows} == {"demonstrations"} and ") †" not in md  # the preset reads no sim label
    cal = next(x for x in rows if x["row"] == "Cal. DP")
    assert "--init" in cal["commands"] and cal["commands"].count("anyview train") == 2
    assert float(cal["train_s"]) > float(next(x for x in rows if x["row"] == "DP")["train_s"]) > 0
    assert (root / "commands.sh").read_text().count("\n") == 5
    assert not list((root / "runs").rglob("step_*.pt")) and len(list((root / "runs").rglob("last.pt"))) == 2
    assert list((root / "plots").glob("table2_tiny_0.png"))
    # Means, the paired margin on the same seeds, and what the task cost.
    pc = {x["row"]: float(x["pc_success"]) for x in rows}
    assert f"| Cal. DP − DP | lift_cube | 1 | {pc['Cal. DP'] - pc['DP']:+.1f} |" in md
    assert re.search(r"\| lift_cube \| 100\.0% \(2 of 2\) \| [0-9.]+, [0-9]+, [0-9.]+ \|", md)

    # The published copy (benchmarks/publish_benchmark.py) keeps every link of results.md, not the stores.
    from publish_benchmark import publish

    pub = tmp_path / "pub"
    publish(root, pub)
    for link in re.findall(r"\]\(([^)]+)\)", (pub / "results.md").read_text()):
        assert (pub / link).exists(), link
    assert not list(pub.rglob("*.zarr")) and not list(pub.rglob("*.pt"))

    # Restored into an empty folder (a new machine), the copy reports the same cells and needs no
    # job: a done evaluation needs neither its checkpoint nor its store. Lose one evaluation and
    # only what it needs is recomputed, its training from the store up, since no weights were kept.
    from publish_benchmark import restore

    fresh = tmp_path / "fresh"
    restore(pub, fresh)
    kw = {"tasks": ["lift_cube"], "methods": ["dp", "cal_dp"], "workers": 1, "progress": False}
    assert run_benchmark("table2", tiny, fresh, dry_run=True, **kw)["todo"] == 0
    run_benchmark("table2", tiny, fresh, report_only=True, **kw)
    cells = lambda text: [ln for ln in text.splitlines() if ln.startswith(("| DP |", "| Cal. DP |", "| Cal. DP − DP"))]
    assert cells((fresh / "results.md").read_text()) == cells(md) and len(cells(md)) == 5  # the two cells, two means, the margin
    assert re.search(r"\| lift_cube \| — \| [0-9.]+, [0-9]+, [0-9.]+ \|", (fresh / "results.md").read_text())  # the store is not kept
    assert not restore(pub, fresh)  # never overwrites what is there
    lost = next(p for p in fresh.glob("jobs/*.json") if json.loads(p.read_text())["name"].startswith("cal_dp") and json.loads(p.read_text())["kind"] == "eval")
    lost.unlink()
    assert run_benchmark("table2", tiny, fresh, dry_run=True, **kw)["todo"] == 4  # store, DP, Cal. DP, its eval

    again = run_benchmark("table2", tiny, root, tasks=["lift_cube"], methods=["dp", "cal_dp"], workers=1, progress=False)
    assert again["todo"] == 0  # everything reused

    # A lost evaluation (its marker gone, as after a crash) is redone, and only it.
    markers = {p: json.loads(p.read_text()) for p in root.glob("jobs/*.json")}
    ev = next(p for p, m in markers.items() if m["kind"] == "eval" and m["name"].startswith("cal_dp"))
    ev.unlink()
    resumed = run_benchmark("table2", tiny, root, tasks=["lift_cube"], methods=["dp", "cal_dp"], workers=1, progress=False)
    assert [x["kind"] for x in resumed["ran"]] == ["eval"]

    # Another suite in the same folder reuses the store, DP, Cal. DP and its noise-free evaluation.
    dry = run_benchmark("calib_noise", tiny, root, tasks=["lift_cube"], methods=["cal_dp"], workers=1, dry_run=True, progress=False)
    assert dry["jobs"] == 20 and dry["todo"] == 16


@pytest.mark.slow  # a real generate and train subprocess, the train failing (~12 s): make test-slow, and CI, run it
def test_a_failing_job_stops_with_its_log(monkeypatch, tmp_path):
    monkeypatch.setitem(SCALES, "broken", Scale("broken", "cpu", 32, 2, 2, (1,), train_overrides=("policy.no_such_key=1",), videos=0))
    with pytest.raises(JobFailedError, match=r"train dp-lift_cube failed \(exit 2\).*log: "):
        run_benchmark("table2", "broken", tmp_path / "b", tasks=["lift_cube"], methods=["dp"], workers=1, progress=False)
    status = {json.loads(p.read_text())["kind"]: json.loads(p.read_text())["status"] for p in (tmp_path / "b" / "jobs").glob("*.json")}
    assert status == {"generate": "done", "train": "failed"}


def test_a_killed_attempt_keeps_its_time(tmp_path, monkeypatch, jobs_in_process):
    """A job killed mid-run (marker left "running") is charged until its log last changed (its
    rerun in this process: the charge is the runner's bookkeeping, whatever runs the command)."""
    import os
    import time

    from anyview.benchmark import jobs as J

    monkeypatch.setitem(SCALES, "tiny", TINY)
    job = Builder(TINY, workers=1).dataset("lift_cube")
    root = tmp_path / "b"
    log = job.log(root)
    log.parent.mkdir(parents=True)
    log.write_text("half a run\n")
    started = time.time() - 100
    J._write_json(job.marker(root), {"status": "running", "started": time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(started))})
    os.utime(log, (started + 60, started + 60))  # it died 60 s after it started
    rec = run_job(job, root)
    assert rec["status"] == "done" and 59 <= rec["wall_s_earlier_attempts"] <= 61
    assert rec["wall_s"] > rec["wall_s_earlier_attempts"]


def test_paired_margin_is_episode_by_episode_and_its_interval_is_stable():
    from anyview.benchmark.summary import paired_margin

    a = {"t1": {s: s % 2 == 0 for s in range(10)}, "t2": {s: True for s in range(10)}}
    b = {"t1": {s: False for s in range(10)}, "t2": {s: s < 5 for s in range(10)}, "t3": {0: True}}
    r = paired_margin(a, b)
    assert r["tasks"] == ["t1", "t2"] and r["n_pairs"] == 20  # t3: only one side has it
    assert r["margin"] == pytest.approx(50.0)  # (50 + 50) / 2 points
    assert r["ci95_low"] < 50.0 < r["ci95_high"] and r == paired_margin(a, b)  # fixed bootstrap seed
    same = paired_margin(a, a)
    assert same["margin"] == 0.0 and same["ci95_low"] == same["ci95_high"] == 0.0
    assert paired_margin(a, {})["margin"] is None


def test_restore_brings_back_finished_jobs_only_and_overwrites_nothing(tmp_path):
    from publish_benchmark import restore

    pub, root = tmp_path / "pub", tmp_path / "root"
    for rel, text in {
        "results.md": "# r", "jobs/aaaaaaaaaa.json": '{"status": "done"}', "jobs/bbbbbbbbbb.json": '{"status": "running"}',
        "evals/dp-t-aaaaaaaaaa/eval_info.json": "{}", "runs/dp-t-bbbbbbbbbb/config.yaml": "a: 1",
        "suites.json": '{"table2:cpu": {"suite": "table2", "scale": "cpu", "tasks": ["t"], "methods": ["pm_dp"]}}',
    }.items():  # fmt: skip
        (pub / rel).parent.mkdir(parents=True, exist_ok=True)
        (pub / rel).write_text(text)
    (root / "evals/dp-t-aaaaaaaaaa").mkdir(parents=True)
    (root / "evals/dp-t-aaaaaaaaaa/eval_info.json").write_text('{"mine": 1}')
    (root / "suites.json").write_text('{"table2:cpu": {"suite": "table2", "scale": "cpu", "tasks": ["u"], "methods": ["dp"]}}')
    got = {p.relative_to(root).as_posix() for p in restore(pub, root)}
    assert got == {"jobs/aaaaaaaaaa.json"}  # the running job's run folder stays out; the live eval is kept
    assert json.loads((root / "evals/dp-t-aaaaaaaaaa/eval_info.json").read_text()) == {"mine": 1}
    reg = json.loads((root / "suites.json").read_text())["table2:cpu"]
    assert reg["tasks"] == ["u", "t"] and reg["methods"] == ["dp", "pm_dp"]
    with pytest.raises(SystemExit, match="not a published benchmark"):
        restore(tmp_path / "nothing", root)


def test_commands_log_is_merged_both_ways_without_repeats(tmp_path):
    from publish_benchmark import merge_logs, publish, restore

    assert merge_logs(["a", "b", "c"], ["b", "c", "d"]) == ["a", "b", "c", "d"]  # ran on after a copy
    assert merge_logs(["a", "b"], ["a", "b"]) == ["a", "b"]
    assert merge_logs(["a"], ["x"]) == ["a", "x"]  # a fresh folder's log: nothing shared
    pub, root = tmp_path / "pub", tmp_path / "root"
    (pub / "jobs").mkdir(parents=True)
    (pub / "results.md").write_text("# r")
    (pub / "commands.sh").write_text("old 1\nold 2\n")
    root.mkdir()
    (root / "commands.sh").write_text("new 1\n")  # a wiped folder that already ran a job
    restore(pub, root)
    assert (root / "commands.sh").read_text() == "old 1\nold 2\nnew 1\n"
    restore(pub, root)  # twice: nothing repeats
    assert (root / "commands.sh").read_text() == "old 1\nold 2\nnew 1\n"
    (root / "results.md").write_text("# r2")
    with open(root / "commands.sh", "a") as f:
        f.write("new 2\n")
    publish(root, pub)
    assert (pub / "commands.sh").read_text() == "old 1\nold 2\nnew 1\nnew 2\n"
    assert (pub / "results.md").read_text() == "# r2"  # the rest is overwritten, as before


def test_run_checkpoint_prefers_stage2_then_stage1_then_one_stage(tmp_path):
    from anyview.run_layout import run_checkpoint

    assert run_checkpoint(tmp_path) is None  # a published run folder: config, no weights
    for rel in ("checkpoints/last.pt", "stage1/checkpoints/last.pt", "stage2/checkpoints/last.pt"):
        (tmp_path / rel).parent.mkdir(parents=True)
        (tmp_path / rel).write_bytes(b"")
        assert run_checkpoint(tmp_path) == tmp_path / rel  # each newer stage wins over the last


def test_a_run_trained_with_another_preset_is_flagged(tmp_path, monkeypatch):
    """A train job's hash names its preset, not the preset's contents: a finished run records a
    digest of the file, and a changed preset is reported (older records carry none)."""
    from anyview.benchmark import jobs as J

    monkeypatch.setitem(SCALES, "tiny", TINY)
    b = Builder(TINY, workers=1)
    run = b.train("dp", b.dataset("lift_cube"))
    root = tmp_path / "b"
    assert run.config["preset"] == TINY.preset and J.preset_digest(TINY.preset)
    J._write_json(run.marker(root), {"status": "done", "preset_sha": J.preset_digest(TINY.preset)})
    assert J.stale_presets([run], root) == []
    J._write_json(run.marker(root), {"status": "done", "preset_sha": "0123456789"})
    assert J.stale_presets([run], root) == [run]
    J._write_json(run.marker(root), {"status": "done"})  # recorded before the digest existed
    assert J.stale_presets([run], root) == []
    assert J.preset_digest("no_such_preset") is None


def test_calib_noise_tables_cover_every_calibration_user():
    """Tables 9-11 for the paper's twin, the lifted twin and pm_dp (issue 34): the twin's noise in
    its stage 2 on the noise-free DP, a one-stage method's over its whole training; the
    noise-free runs are table2's, and only the paper's twin carries the paper's numbers."""
    tables = build_suite("calib_noise", "cpu", ["push_stick"])
    assert len(tables) == 9 and all(t.rows == ["0", "0.05", "0.1", "0.2", "0.5"] for t in tables)
    runs = {t.title: {c.job.deps[0] for c in t.cells} for t in tables}
    assert all(len(r) == 1 for r in runs.values())  # one training per table, five test noises
    run = {t.title: next(iter(runs[t.title])) for t in tables}
    by = lambda m: [run[t.title] for t in tables if t.cells[0].fields["method"] == m]
    twin, lifted, pm = by("cal_dp"), by("cal_dp_lifted_scratch"), by("pm_dp")
    assert [r.config["overrides"][-1] for r in twin[1:]] == ["policy.calib_noise=0.01", "policy.calib_noise=0.1"]
    assert len({r.deps[1].hash for r in twin}) == 1 and all("calib_noise" not in str(r.deps[1].config) for r in twin)
    for r in (lifted, pm):
        assert [sum("policy.calib_noise" in o for o in x.config["overrides"]) for x in r] == [0, 1, 1]
        assert "policy.calib_noise=0.1" in r[2].config["overrides"] and len(r[2].deps) == 1  # one stage
    t2 = {c.job.deps[0].hash for t in build_suite("table2", "cpu", ["push_stick"], ["pm_dp", "cal_dp_lifted_scratch", "cal_dp"]) for c in t.cells}
    assert {r.hash for r in (twin[0], lifted[0], pm[0])} == t2 & {r.hash for r in run.values()}
    cells = {t.title: {(c.row, c.col): c.job.config["calib_noise"] for c in t.cells} for t in tables}
    assert all(v[("0.2", "push_stick")] == 0.2 for v in cells.values())
    assert [bool(t.paper) for t in tables] == [True, True, True, False, False, False, False, False, False]
    assert tables[1].paper[("0.05", "push_stick")] == 78


def test_eval_seed_makes_other_evaluations_of_the_same_trainings(tmp_path):
    """--eval-seed 200000 (the test seeds): the same stores and trainings as the development
    seeds' suite, evaluations of their own that start at that seed; a negative seed is refused."""
    dev = {c.job for t in build_suite("table2", "cpu", ["pick_cube"], ["pm_dp"]) for c in t.cells}
    test = {c.job for t in build_suite("table2", "cpu", ["pick_cube"], ["pm_dp"], eval_seed=200_000) for c in t.cells}
    (d,), (e,) = dev, test
    assert d.config["seed"] == 100_000 and e.config["seed"] == 200_000 and d.hash != e.hash
    assert e.deps[0].hash == d.deps[0].hash and "--seed 200000" in e.command(tmp_path)
    with pytest.raises(AnyviewError, match="--eval-seed must be >= 0"):
        build_suite("table2", "cpu", ["pick_cube"], ["pm_dp"], eval_seed=-1)
    r = run_benchmark("table2", "cpu", tmp_path / "b", ["pick_cube"], ["pm_dp"], dry_run=True, progress=False, eval_seed=200_000)
    assert r["todo"] == 3 and not (tmp_path / "b").exists()  # store, training, evaluation; nothing written
    for seed in (None, 200_000):  # the report: the two seed sets as two suites, each with its command
        run_benchmark("table2", "cpu", tmp_path / "b", ["pick_cube"], ["pm_dp"], report_only=True, progress=False, eval_seed=seed)
    assert sorted(json.loads((tmp_path / "b" / "suites.json").read_text())) == ["table2:cpu", "table2:cpu:seed200000"]
    md = (tmp_path / "b" / "results.md").read_text()
    assert md.count("## Suite `table2`") == 2 and "(cpu scale, evaluation seeds from 200000)" in md
    assert "--methods pm_dp --eval-seed 200000` — 0 of 1 cells done" in md


def test_ablation_suites_have_the_methods_that_work_now():
    """Issue 36: Figure 6 / Tables 7 and 12 with the lifted twin and pm_dp beside the paper's
    rows; pm_dp's sampler rows evaluate the one table2 training with DDPM-100 and DDIM-10."""
    (size,) = build_suite("data_size", "cpu")
    assert size.rows == ["DP", "Cal. DP", "Cal. DP, lifted twin, one stage (ours)", "PM-DP (ours)"]
    (mv,) = build_suite("multi_view", "cpu", ["pick_cube"])
    assert mv.rows[-2:] == ["Cal. DP, lifted twin, one stage (ours)", "PM-DP (ours)"]
    (smp,) = build_suite("sampler", "cpu", methods=["pm_dp", "cal_dp_lifted_scratch"])
    assert smp.rows == ["lifted Cal. DP (ours), DDPM-100", "lifted Cal. DP (ours), DDIM-10", "PM-DP (ours), DDPM-100", "PM-DP (ours), DDIM-10"]
    pm = [c.job for c in smp.cells if c.row.startswith("PM-DP")]
    assert [(j.config["sampler"], j.config["inference_steps"]) for j in pm] == [("ddpm", None), ("ddim", 10)]
    (t2,) = build_suite("table2", "cpu", ["pick_cube"], ["pm_dp"])
    assert {j.deps[0].hash for j in pm} == {t2.cells[0].job.deps[0].hash}


def test_any_view_trains_once_per_training_space_and_tests_every_space():
    tables = build_suite("any_view", "cpu", ["pick_cube"], ["pm_dp"])
    (t,) = tables
    assert t.rows == ["PM-DP (ours), trained on default", "PM-DP (ours), trained on wide"]
    assert t.cols == ["default", "wide", "paper", "y2"] and len(t.cells) == 8
    runs = {c.job.deps[0].hash for c in t.cells}  # each evaluation's training run
    assert len(runs) == 2  # one per training space, shared by its four test spaces
    stores = {c.job.deps[0].deps[0].config["view_space"] for c in t.cells}
    assert stores == {"default", "wide"}
    assert sorted({c.job.config["view_space"] for c in t.cells}) == ["default", "paper", "wide", "y2"]


def test_a_task_budget_resolves_to_the_epochs_and_steps_it_states(tmp_path, capsys):
    """arrange_bottle's cpu budget (issue 36): the cpu_fast preset for its 90 epochs, the scale's
    6,400-step cap lifted to 9,600 so the epochs bind; the other tasks keep the scale's recipe, a
    calibration policy's stage 2 keeps its own steps, and the dry run lists every cell's command."""
    from anyview.train import apply_overrides, load_preset
    from anyview.train.loop import planned_steps

    scale = SCALES["cpu"]
    budget = scale.task_budgets["arrange_bottle"]
    b = Builder(scale)
    bottle, cube = b.method_run("pm_dp", "arrange_bottle"), b.method_run("pm_dp", "pick_cube")
    assert bottle.config["preset"] == "cpu_fast" and cube.config["preset"] == "cpu"
    resolved = apply_overrides(load_preset("cpu_fast"), bottle.config["overrides"])
    assert resolved["epochs"] == budget.epochs == 90 and resolved["max_steps"] == 9600 and resolved["batch_size"] == 128
    # 300 episodes of arrange_bottle, 10% held out: about 13,600 windows, 106 batches of 128 an epoch
    assert planned_steps(13_600, resolved["batch_size"], resolved["epochs"], resolved["max_steps"]) == (106, 9_540)
    assert planned_steps(13_600, 64, 90, 6400) == (212, 6400)  # the scale's recipe: 30 epochs
    on_cube = apply_overrides(load_preset("cpu"), cube.config["overrides"])
    assert on_cube["max_steps"] == 6400 and on_cube["batch_size"] == 64
    # Cal. DP: its stage 1 (DP) has the budget, its stage 2 the method's own 2,000 steps.
    cal = b.method_run("cal_dp", "arrange_bottle")
    stage1 = cal.deps[1]
    assert stage1.config["preset"] == "cpu_fast" and list(stage1.config["overrides"])[-2:] == ["max_steps=9600", "policy.aux_demo_frame=base"]
    assert apply_overrides(load_preset("cpu_fast"), cal.config["overrides"])["max_steps"] == 2000
    # the dry run prints the commands of every cell's jobs, the budget's among them
    run_benchmark("table2", "cpu", tmp_path / "b", ["arrange_bottle", "pick_cube"], ["pm_dp"], dry_run=True)
    lines = [ln for ln in capsys.readouterr().out.splitlines() if " train " in ln]
    assert len(lines) == 2
    (long,) = [ln for ln in lines if "arrange_bottle" in ln]
    assert "--preset cpu_fast" in long and "max_steps=9600" in long
    assert all("--preset cpu " in ln and "max_steps=9600" not in ln for ln in lines if ln is not long)
    with pytest.raises(Exception, match="batch size 128 is larger"):
        planned_steps(100, 128, 90, None)
    # plan_path's budget changes no length (epochs None): the scale's preset and 6,400 steps, and
    # its policies execute 1 action of each chunk, which `anyview eval` then takes from the run.
    path = b.method_run("pm_dp", "plan_path")
    assert scale.task_budgets["plan_path"].epochs is None and path.config["preset"] == "cpu"
    on_path = apply_overrides(load_preset("cpu"), path.config["overrides"])
    assert on_path["max_steps"] == 6400 and on_path["policy"]["n_action_steps"] == 1
    assert apply_overrides(load_preset("cpu"), b.method_run("dp", "plan_path").config["overrides"])["policy"]["n_action_steps"] == 1
    assert "--n-action-steps" not in b.eval(path).command(tmp_path)
