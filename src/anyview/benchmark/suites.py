"""The paper's experiments as suites of jobs: which stores, which runs, which evaluations, and the
table each evaluation fills.

A suite is a function of the scale and of the tasks / methods asked for; it returns tables whose
cells each name one evaluation job. Jobs that two cells (or two suites) need are the same object
up to their hash, so DP's run in ``table2`` is Cal. DP's stage 1 there and the training-noise-free
Cal. DP of ``calib_noise`` is ``table2``'s Cal. DP.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

from anyview.benchmark.jobs import Job, make_job
from anyview.errors import BadConfigError, UnknownNameError

PAPER_TASKS = (
    "pick_cube",
    "pull_drawer",
    "classify_fruits",
    "push_stick",
    "arrange_bottle",
    "plan_path",
    "strike_ball",
    "insert_stick",
)
ABBREV = dict(zip(PAPER_TASKS, ("P.C.", "P.D.", "C.F.", "P.S.", "A.B.", "P.P.", "S.B.", "I.S."), strict=True))
LABEL = {"bct": "BC-T", "act": "ACT", "dp": "DP", "fp": "FP", "dp3": "DP3", "cal_dp": "Cal. DP", "cal_fp": "Cal. FP",
         "stn_dp": "STN + DP", "stn_bct": "STN + BC-T", "pm_dp": "PM-DP (ours)",
         "pm_dp_plane": "PM-DP, no depth (ours)", "cal_dp_lifted": "Cal. DP, lifted twin (ours)",
         "cal_dp_lifted_copy": "Cal. DP, lifted twin, own encoder (ours)",
         "cal_dp_lifted_scratch": "Cal. DP, lifted twin, one stage (ours)",
         "cal_dp_lifted_scratch_long": "Cal. DP, lifted twin, one stage, 9,600 steps (ours)",
         "calib_est": "calibration estimator"}  # fmt: skip
METHODS = tuple(LABEL)
# Methods that are a policy with settings of its own: (policy, its overrides). pm_dp_plane reads
# no depth image; its pixels go where their rays meet the table (policy.extra.pm_depth=plane).
# cal_dp_lifted is Cal. DP whose twin is told the calibration applied to the frozen DP's
# keypoints (policy.cal_input=lifted), on table2's DP as its stage 1; cal_dp_lifted_copy lifts
# the keypoints of a trainable copy of DP's encoder instead (policy.cal_lift_encoder=copy).
# cal_dp_lifted_scratch is that policy trained in one stage, DP and twin together
# (policy.cal_mode=from_scratch): on the DP's own store its stage 2 has nothing left to correct,
# since the frozen DP already fits those windows (docs/results/table2_cpu/probes).
# cal_dp_lifted_scratch_long is the same trained 1.5x as long: the cross-fitted twin gained with
# every doubling of its steps (18 -> 30 -> 38% on pick_cube), so length is the first lever to try.
LIFTED = "policy.cal_input=lifted"
VARIANTS = {"pm_dp_plane": ("pm_dp", ("policy.extra.pm_depth=plane",)),
            "cal_dp_lifted": ("cal_dp", (LIFTED,)),
            "cal_dp_lifted_copy": ("cal_dp", (LIFTED, "policy.cal_lift_encoder=copy")),
            "cal_dp_lifted_scratch": ("cal_dp", (LIFTED, "policy.cal_lift_encoder=copy", "policy.cal_mode=from_scratch")),
            "cal_dp_lifted_scratch_long": ("cal_dp", (LIFTED, "policy.cal_lift_encoder=copy", "policy.cal_mode=from_scratch"))}  # fmt: skip
CAL_BASE = {"cal_dp": "dp", "cal_fp": "fp", "cal_dp_lifted": "dp", "cal_dp_lifted_copy": "dp"}


@dataclass(frozen=True)
class TaskBudget:
    """A task's own training budget at one scale, where the scale's one recipe cannot serve it.

    ``preset`` replaces the scale's for that task's trainings and ``overrides`` follow the scale's
    own (so a cap here wins over the scale's cap); a method's own overrides come after both (a
    calibration policy's stage-2 steps stay its own). ``epochs`` is what the budget is meant to
    give, checked against the resolved configuration by the tests (None: the scale's training
    length, the budget changing something else, e.g. ``policy.n_action_steps``); ``why`` is the
    measurement that asked for it."""

    epochs: int | None = None
    preset: str | None = None
    overrides: tuple[str, ...] = ()
    why: str = ""


@dataclass(frozen=True)
class Scale:
    name: str
    preset: str  # configs/<preset>.yaml
    image_size: int
    train_episodes: int
    eval_episodes: int
    data_sizes: tuple[int, ...]  # the data_size suite's store sizes
    train_overrides: tuple[str, ...] = ()  # added to every training
    # Per method, added to its training (the cpu scale shortens the slow baselines).
    method_overrides: dict[str, tuple[str, ...]] = field(default_factory=dict)
    data_seed: int = 0
    eval_seed: int = 100_000
    videos: int = 2  # per evaluation; not part of any hash
    # calib_free: the calibration estimator's own store (no actions needed, only viewpoints: many
    # cheap episodes), from seeds disjoint from the policy store's and the evaluation's.
    estimator_episodes: int = 300
    estimator_seed: int = 1000
    task_budgets: dict[str, TaskBudget] = field(default_factory=dict)


BASE_AUX = "policy.aux_demo_frame=base"

SCALES = {
    # 300 episodes (the paper's Table 2 count; from free views 300 is what pm_dp needed on pick_cube,
    # docs/results/point_maps), 64 px, the small CNN. Every training stops at 6,400 steps (the
    # ladder's budget: the preset's 90 epochs would be ~10k steps on pick_cube and ~3x that on the
    # long-horizon tasks), Cal. DP's stage 2 at 2,000; about 30 + 12 minutes on one core each.
    # ACT and DP3 train 4-6x slower per sample (docs/benchmarks.md), so they stop at 1,600 steps.
    # DP / FP and their calibration twins predict their auxiliary target (the demonstrations' one
    # since issue 33) in the robot's base frame (the preset's `auto` is the camera frame): with the
    # sim-only object head that took DP from 6% to 24% on pick_cube and 10% to 36% on
    # arrange_bottle from free views (docs/results/table2_cpu/probes). An explicit override, not a
    # preset change, so that the jobs' hashes (and cached runs) change.
    "cpu": Scale(
        "cpu",
        "cpu",
        64,
        300,
        50,
        (50, 100, 300),
        train_overrides=("max_steps=6400",),
        method_overrides={
            "dp": (BASE_AUX,),
            "fp": (BASE_AUX,),
            "cal_dp": ("max_steps=2000", BASE_AUX),
            "cal_dp_lifted": ("max_steps=2000", BASE_AUX),
            "cal_dp_lifted_copy": ("max_steps=2000", BASE_AUX),
            "cal_dp_lifted_scratch": (BASE_AUX,),  # one stage: the 6,400 steps of every training
            "cal_dp_lifted_scratch_long": ("epochs=100", "max_steps=9600", BASE_AUX),  # 90 epochs would cap pick_cube at 8,640
            "cal_fp": ("max_steps=2000", BASE_AUX),
            "act": ("max_steps=1600",),
            "dp3": ("max_steps=1600",),
            "calib_est": ("epochs=30", "max_steps=3000", "policy.n_obs=1", "policy.n_obs_images=1"),
        },
        # The 6,400-step cap is 60 of pick_cube's epochs but 27 of arrange_bottle's 15,148 frames.
        # There pm_dp with the demonstrations' head went from 72% to 88% on the test seeds with
        # the presets' own 90 epochs (cpu_fast: batch 128, 9,540 steps, 41.5 min on 2 cores; chosen
        # on the development seeds, docs/results/labels). plan_path's 90 epochs gave 34% against
        # 26%, inside both intervals, so it keeps the scale's budget.
        # plan_path's policies execute 1 action of each chunk, not 8: pm_dp (its `next_turn` run) sinks
        # 54% of the development episodes at 1 against 36% at 8, and 66% against 42% of the test
        # episodes. Evaluation only, so the training is the scale's; arrange_bottle and insert_stick
        # gained nothing from it (docs/results/action_steps).
        task_budgets={
            "arrange_bottle": TaskBudget(
                90, "cpu_fast", ("max_steps=9600",), "docs/results/labels#arrange_bottle-the-training-length-closes-the-gap"
            ),
            "plan_path": TaskBudget(None, None, ("policy.n_action_steps=1",), "docs/results/action_steps"),
        },
    ),
    # The paper: 300 episodes per task (Table 2), 256 px, ResNet-18, 1,200 + 200 epochs.
    "paper": Scale(
        "paper",
        "paper",
        256,
        300,
        50,
        (50, 100, 200, 300),
        method_overrides={
            "calib_est": ("epochs=100", "policy.n_obs=1", "policy.n_obs_images=1", "policy.encoder=small_cnn")
        },
        estimator_episodes=1000,
    ),
}


@dataclass
class Cell:
    row: str
    col: str
    job: Job  # the evaluation
    fields: dict  # what the cell varies, for results.csv (task, method, ...)


@dataclass
class Table:
    title: str
    rows: list[str]
    cols: list[str]
    cells: list[Cell]
    paper: dict[tuple[str, str], float] = field(default_factory=dict)  # the paper's numbers, where it has them
    note: str = ""


# ----------------------------------------------------------------------------- the paper's numbers
def _grid(rows, cols, values) -> dict[tuple[str, str], float]:
    return {
        (r, c): v
        for r, vals in zip(rows, values, strict=True)
        for c, v in zip(cols, vals, strict=True)
        if v is not None
    }


_T2_ROWS = ("BC-T", "ACT", "DP", "FP", "DP3", "Cal. DP")
PAPER_TABLE2 = _grid(_T2_ROWS, PAPER_TASKS, [
    (0, 0, 18, 26, 6, 0, 6, 2), (14, 4, 8, 10, 0, 4, 2, 0), (46, 54, 32, 60, 52, 14, 20, 16),
    (36, 44, 40, 54, 54, 12, 24, 8), (54, 22, 56, 66, 42, 2, 40, 0), (64, 58, 52, 80, 74, 42, 28, 22),
])  # fmt: skip
PAPER_TABLE12 = _grid(("BC-T", "DP", "DP3", "Cal. DP"), PAPER_TASKS, [
    (0, 8, 28, 44, 16, 0, 6, 0), (52, 80, 46, 76, 62, 22, 32, 16), (62, 36, 68, 74, 48, 4, 48, 0),
    (68, 74, 66, 92, 80, 34, 36, 16),
])  # fmt: skip
_T3_ROWS = ("from scratch", "without freezing", "random input", "Cal. DP")
PAPER_TABLE3 = _grid(
    _T3_ROWS, ("pull_drawer", "push_stick", "arrange_bottle"), [(30, 58, 52), (44, 70, 60), (48, 74, 68), (58, 80, 74)]
)
PAPER_TABLE8 = _grid(
    ("1e-4", "5e-4", "8e-4"), ("pick_cube", "classify_fruits", "push_stick"), [(12, 20, 60), (46, 32, 40), (52, 30, 24)]
)
_NOISE_TASKS = ("push_stick", "classify_fruits", "arrange_bottle")
PAPER_TABLES_9_11 = {
    0.0: _grid(
        ("0", "0.05", "0.1", "0.2", "0.5"),
        _NOISE_TASKS,
        [(80, 52, 74), (66, 24, 48), (52, 2, 32), (16, 0, 0), (0, 0, 0)],
    ),
    0.01: _grid(
        ("0", "0.05", "0.1", "0.2", "0.5"),
        _NOISE_TASKS,
        [(78, 54, 66), (78, 48, 66), (66, 40, 64), (60, 28, 58), (16, 0, 30)],
    ),
    0.1: _grid(
        ("0", "0.05", "0.1", "0.2", "0.5"),
        _NOISE_TASKS,
        [(72, 44, 64), (None, None, None), (75, 44, 62), (72, 40, 60), (52, 18, 32)],
    ),
}
_SPACES = ("y0.5", "y1", "y2")
PAPER_TABLE4 = _grid(
    ("pick_cube DP", "pick_cube Cal. DP", "classify_fruits DP"), _SPACES, [(70, 46, 24), (86, 64, 32), (48, 32, 20)]
)
PAPER_TABLES_6_7 = {  # pick_cube, rows: training space, columns: test space
    "dp": _grid(_SPACES, _SPACES, [(70, 54, 42), (48, 46, 34), (28, 30, 24)]),
    "cal_dp": _grid(_SPACES, _SPACES, [(86, 70, 50), (68, 64, 44), (30, 26, 32)]),
}


# ----------------------------------------------------------------------------- job builder
class Builder:
    """Makes the jobs of one scale; equal configurations give equal jobs (by hash)."""

    def __init__(self, scale: Scale, workers: int = 2, threads: int | None = None) -> None:
        self.scale = scale
        self.workers = workers
        self.threads = threads  # torch threads per training: how it runs, so not in the hash

    def dataset(self, task: str, episodes: int | None = None, view_space: str = "default", canonical: bool = False,
                seed: int | None = None) -> Job:  # fmt: skip
        s = self.scale
        seed = s.data_seed if seed is None else seed
        cfg = {"task": task, "episodes": episodes or s.train_episodes, "seed": seed, "image_size": s.image_size,
               "view_space": view_space, "canonical": canonical}  # fmt: skip
        return make_job("generate", task, cfg, run_args=("--workers", str(self.workers)))

    def train(self, method: str, data: Job, overrides: tuple[str, ...] = (), stage2: tuple[str, ...] = (),
              stage1_data: Job | None = None) -> Job:  # fmt: skip
        """``overrides`` apply to every stage; ``stage2`` only to a calibration policy's stage 2
        (its stage 1 is then the plain DP / FP run with ``overrides``, shared with that method),
        trained on ``stage1_data`` if given, else on ``data``."""
        s = self.scale
        budget = s.task_budgets.get(data.config["task"])
        common = (*s.train_overrides, *(budget.overrides if budget else ()), *overrides)
        init: tuple[Job, ...] = ()
        policy, own = VARIANTS.get(method, (method, ()))
        if method in CAL_BASE and "policy.cal_mode=from_scratch" not in (*own, *stage2):
            init = (self.train(CAL_BASE[method], stage1_data or data, overrides),)
        ov = (*common, *own, *s.method_overrides.get(method, ()), *stage2)
        cfg = {"policy": policy, "preset": self.preset_for(data.config["task"]), "overrides": list(ov)}
        # How a training runs, not what it learns, so not in the hash: the thread count, and no
        # periodic step_N.pt (12 x ~93 MB per cpu-scale run): a suite evaluates the final policy,
        # and a resume reads last.pt.
        run_args = ((f"threads={self.threads}",) if self.threads else ()) + ("checkpoint_every=0",)
        return make_job("train", f"{method}-{data.config['task']}", cfg, (data, *init), run_args=run_args)

    def preset_for(self, task: str) -> str:
        """The preset a training on ``task`` starts from: its budget's, else the scale's."""
        budget = self.scale.task_budgets.get(task)
        return budget.preset if budget and budget.preset else self.scale.preset

    def eval(self, run: Job, protocol: str = "free-view", calib_noise: float = 0.0, view_space: str | None = None,
             sampler: str | None = None, inference_steps: int | None = None, n_views: int = 5,
             estimator: Job | None = None) -> Job:  # fmt: skip
        s = self.scale
        task = run.deps[0].config["task"]
        cfg = {"task": task, "episodes": s.eval_episodes, "seed": s.eval_seed, "protocol": protocol,
               "n_views": n_views if protocol == "multi-view" else None, "calib_noise": float(calib_noise),
               "view_space": view_space, "sampler": sampler, "inference_steps": inference_steps}  # fmt: skip
        if estimator is not None:  # only then: the other evaluations keep their hashes
            cfg["calib"] = "estimated"
        deps = (run,) if estimator is None else (run, estimator)
        return make_job("eval", f"{run.config['policy']}-{task}", cfg, deps,
                        run_args=("--workers", str(self.workers), "--videos", str(s.videos)))  # fmt: skip

    def method_run(self, method: str, task: str, **data_kw) -> Job:
        data = self.dataset(task, canonical=method.startswith("stn_"), **data_kw)
        return self.train(method, data)


# ----------------------------------------------------------------------------- suites
def _methods_table(b: Builder, tasks, methods, protocol: str, paper: dict, title: str) -> Table:
    cells = [Cell(LABEL[m], t, b.eval(b.method_run(m, t), protocol=protocol), {"task": t, "method": m})
             for m in methods for t in tasks]  # fmt: skip
    return Table(title, [LABEL[m] for m in methods], list(tasks), cells, paper)


def table2(b: Builder, tasks, methods) -> list[Table]:
    return [_methods_table(b, tasks, methods, "free-view", PAPER_TABLE2,
                           f"Table 2: free-view free-object, {b.scale.train_episodes} training episodes, {b.scale.eval_episodes} test episodes")]  # fmt: skip


def multi_view(b: Builder, tasks, methods) -> list[Table]:
    return [_methods_table(b, tasks, methods, "multi-view", PAPER_TABLE12,
                           f"Table 12: multi-view stable-object (5 fixed viewpoints), {b.scale.train_episodes} training episodes")]  # fmt: skip


STRUCTURE_VARIANTS = {  # --methods name (policy.cal_mode) -> row label
    "from_scratch": "from scratch", "no_freeze": "without freezing", "random_input": "random input", "standard": "Cal. DP",
}  # fmt: skip


def structure(b: Builder, tasks, methods) -> list[Table]:
    modes = [m for m in STRUCTURE_VARIANTS if methods is None or m in methods]
    cells = []
    for mode in modes:
        stage2 = () if mode == "standard" else (f"policy.cal_mode={mode}",)
        for t in tasks:
            run = b.train("cal_dp", b.dataset(t), stage2=stage2)
            cells.append(
                Cell(STRUCTURE_VARIANTS[mode], t, b.eval(run), {"task": t, "method": "cal_dp", "cal_mode": mode})
            )
    rows = [STRUCTURE_VARIANTS[m] for m in modes]
    return [Table("Table 3: calibration-network structure ablation", rows, list(tasks), cells, PAPER_TABLE3)]


def view_space(b: Builder, tasks, methods) -> list[Table]:
    diag, tables = [], []
    for t in tasks:
        for m in methods:
            runs = {sp: b.train(m, b.dataset(t, view_space=sp)) for sp in _SPACES}
            cells = []
            for tr in _SPACES:
                for te in _SPACES:
                    job = b.eval(runs[tr], view_space=te)
                    cells.append(Cell(tr, te, job, {"task": t, "method": m, "train_space": tr, "test_space": te}))
                    if tr == te:
                        diag.append(
                            Cell(
                                f"{t} {LABEL[m]}",
                                te,
                                job,
                                {"task": t, "method": m, "train_space": tr, "test_space": te},
                            )
                        )
            paper = PAPER_TABLES_6_7.get(m, {}) if t == "pick_cube" else {}
            tables.append(Table(f"Tables 6-7: {t}, {LABEL[m]}: rows train space, columns test space", list(_SPACES),
                                list(_SPACES), cells, paper))  # fmt: skip
    rows = [f"{t} {LABEL[m]}" for t in tasks for m in methods]
    head = Table("Table 4: observation space (trained and tested in the same space)", rows, list(_SPACES), diag, PAPER_TABLE4,
                 note="Spaces: the paper camera box with x and z kept and |y| <= 0.5, 1, 2 m.")  # fmt: skip
    return [head, *tables]


ANY_VIEW_TRAIN = ("default", "wide")  # where the policy's cameras came from
ANY_VIEW_TEST = ("default", "wide", "paper", "y2")  # where it is tested (issue 35)


def any_view(b: Builder, tasks, methods) -> list[Table]:
    """Train once per training space and evaluate every test space: rows are method and
    training space, columns the test space (`anyview plot-views` on its evaluations gives
    success against camera distance and azimuth)."""
    tables = []
    for t in tasks:
        cells, rows = [], []
        for m in methods:
            for tr in ANY_VIEW_TRAIN:
                run = b.train(m, b.dataset(t, view_space=tr))
                row = f"{LABEL[m]}, trained on {tr}"
                rows.append(row)
                cells += [Cell(row, te, b.eval(run, view_space=te), {"task": t, "method": m, "train_space": tr, "test_space": te})
                          for te in ANY_VIEW_TEST]  # fmt: skip
        tables.append(Table(f"Any view: {t}, rows method and training space, columns test space", rows, list(ANY_VIEW_TEST), cells))
    return tables


def data_size(b: Builder, tasks, methods) -> list[Table]:
    sizes = [str(n) for n in b.scale.data_sizes]
    tables = []
    for t in tasks:
        cells = [Cell(LABEL[m], n, b.eval(b.train(m, b.dataset(t, episodes=int(n)))), {"task": t, "method": m, "episodes": int(n)})
                 for m in methods for n in sizes]  # fmt: skip
        tables.append(
            Table(f"Figure 6: {t}, success against training episodes", [LABEL[m] for m in methods], sizes, cells)
        )
    return tables


LRS = ("1e-4", "5e-4", "8e-4")


def _preset_lr(preset: str) -> float:
    from anyview.train.config import load_preset  # the preset file, read as a training would

    return float(load_preset(preset)["lr"])


def lr(b: Builder, tasks, methods) -> list[Table]:
    """Table 8 per method: rows the learning rate, columns the tasks. The rate a task's preset
    already has is that preset's own run (no override, so the cell is the method's run in every
    other suite, not a second training of the same recipe)."""
    own_lr = {t: _preset_lr(b.preset_for(t)) for t in tasks}  # each preset file read once
    tables = []
    for m in methods:
        cells = []
        for x in LRS:
            for t in tasks:
                own = abs(own_lr[t] - float(x)) < 1e-12
                run = b.method_run(m, t) if own else b.train(m, b.dataset(t), overrides=(f"lr={x}",))
                cells.append(Cell(x, t, b.eval(run), {"task": t, "method": m, "lr": float(x)}))
        tables.append(Table(f"Table 8: learning rate, {LABEL[m]}", list(LRS), list(tasks), cells,
                            PAPER_TABLE8 if m == "dp" else {}))  # fmt: skip
    return tables


TRAIN_NOISE = (0.0, 0.01, 0.1)
TEST_NOISE = ("0", "0.05", "0.1", "0.2", "0.5")


NOISE_METHODS = ("cal_dp", "cal_dp_lifted_scratch", "pm_dp")  # the calibration's users (issue 34)


def calib_noise(b: Builder, tasks, methods) -> list[Table]:
    """Tables 9-11 per method: rows the test noise, one table per training noise. The paper's
    twin (``cal_dp``) is trained with the noise in its stage 2 only, on the noise-free DP, as in
    the paper; a one-stage method (the lifted twin, pm_dp) with the same ``policy.calib_noise``
    over its whole training: both add Gaussian noise of that std to the 7 numbers the training
    sample is told, as ``--calib-noise`` does at test."""
    tables = []
    for m in methods:
        two_stage = m in CAL_BASE  # the noise goes to Builder.train's stage2, else to every stage
        when = "stage-2 training noise" if two_stage else "training noise"
        for i, tr in enumerate(TRAIN_NOISE):
            noise = (f"policy.calib_noise={tr}",) if tr else ()
            cells = []
            for t in tasks:
                run = b.train(m, b.dataset(t), **{"stage2" if two_stage else "overrides": noise})
                for te in TEST_NOISE:
                    cells.append(Cell(te, t, b.eval(run, calib_noise=float(te)),
                                      {"task": t, "method": m, "train_noise": tr, "test_noise": float(te)}))  # fmt: skip
            title = f"Table {9 + i}: {LABEL[m]}, {when} sigma = {tr}; rows: test noise sigma"
            tables.append(Table(title, list(TEST_NOISE), list(tasks), cells, PAPER_TABLES_9_11[tr] if m == "cal_dp" else {}))
    return tables


SAMPLER_ROWS = {  # row label -> (method, sampler, inference steps)
    "DP, DDPM-100": ("dp", "ddpm", None), "DP, DDIM-10": ("dp", "ddim", 10),
    "Cal. DP, DDPM-100": ("cal_dp", "ddpm", None), "Cal. DP, DDIM-10": ("cal_dp", "ddim", 10),
    "lifted Cal. DP (ours), DDPM-100": ("cal_dp_lifted_scratch", "ddpm", None),
    "lifted Cal. DP (ours), DDIM-10": ("cal_dp_lifted_scratch", "ddim", 10),
    "PM-DP (ours), DDPM-100": ("pm_dp", "ddpm", None), "PM-DP (ours), DDIM-10": ("pm_dp", "ddim", 10),
    "FP, Euler-10": ("fp", "euler", 10), "Cal. FP, Euler-10": ("cal_fp", "euler", 10),
}  # fmt: skip


def sampler(b: Builder, tasks, methods) -> list[Table]:
    rows = [r for r, (m, _, _) in SAMPLER_ROWS.items() if methods is None or m in methods]
    cells = []
    for r in rows:
        m, smp, steps = SAMPLER_ROWS[r]
        for t in tasks:
            job = b.eval(b.method_run(m, t), sampler=smp, inference_steps=steps)
            cells.append(Cell(r, t, job, {"task": t, "method": m, "sampler": smp, "inference_steps": steps}))
    return [
        Table("Samplers: DDPM / DDIM for the diffusion policies, Euler for the flow policies", rows, list(tasks), cells)
    ]


BG_REMOVAL = "policy.background_removal=workspace"
BG_COLS = ("with background", "background removed")
# The paper's Table 13 is from its real robot (R.P.C., "real pick cup": a paper cup onto a plate); ours is the simulated
# pick_cube_clutter (random floor and wall textures, 8 distractors outside the workspace), so the
# two are beside each other for their direction, not their values.
PAPER_TABLE13 = _grid(("DP", "Cal. DP"), BG_COLS, [(10, 38), (18, 46)])


def background(b: Builder, tasks, methods) -> list[Table]:
    """Table 13: each method trained and evaluated with the background as it is, and with
    everything outside the task's workspace box blanked (``--background-removal workspace``, in
    training and, from the checkpoint, in evaluation); the same store for both."""
    tables = []
    for t in tasks:
        cells = [Cell(LABEL[m], c, b.eval(b.train(m, b.dataset(t), overrides=ov)),
                      {"task": t, "method": m, "background_removal": "workspace" if ov else "none"})
                 for m in methods for c, ov in zip(BG_COLS, ((), (BG_REMOVAL,)), strict=True)]  # fmt: skip
        tables.append(Table(f"Table 13 (in simulation): {t}, background removal", [LABEL[m] for m in methods],
                            list(BG_COLS), cells, PAPER_TABLE13,
                            "paper: its real robot's R.P.C. (a paper cup picked and placed on a plate), DP and Cal. DP"))  # fmt: skip
    return tables


CURRICULUM = ("policy.calib_noise=0.1", "policy.calib_noise_schedule=curriculum")


def calib_free(b: Builder, tasks, methods) -> list[Table]:
    """Issue 10: Cal. DP told the exact calibration, a noisy one, or the estimator's estimate (no
    calibration given), with and without the stage-2 noise curriculum; DP as the floor."""
    s = b.scale
    rows = ["DP", "Cal. DP, exact", "Cal. DP, noise 0.05", "Cal. DP, noise 0.1", "Cal. DP, estimated",
            "Cal. DP + curriculum, exact", "Cal. DP + curriculum, noise 0.05", "Cal. DP + curriculum, noise 0.1",
            "Cal. DP + curriculum, estimated"]  # fmt: skip
    cells = []
    for t in tasks:
        data = b.dataset(t)
        est = b.train("calib_est", b.dataset(t, episodes=s.estimator_episodes, seed=s.estimator_seed))
        runs = {"Cal. DP": b.train("cal_dp", data), "Cal. DP + curriculum": b.train("cal_dp", data, stage2=CURRICULUM)}
        cells.append(Cell("DP", t, b.eval(b.train("dp", data)), {"task": t, "method": "dp", "calib": "none"}))
        for name, run in runs.items():
            for label, kw in ((", exact", {}), (", noise 0.05", {"calib_noise": 0.05}), (", noise 0.1", {"calib_noise": 0.1}),
                              (", estimated", {"estimator": est})):  # fmt: skip
                calib = "estimated" if "estimator" in kw else f"noise {kw.get('calib_noise', 0.0)}"
                cells.append(
                    Cell(
                        name + label,
                        t,
                        b.eval(run, **kw),
                        {"task": t, "method": "cal_dp", "curriculum": "curriculum" in name, "calib": calib},
                    )
                )
    note = (f"Estimated: the policy is told the running mean of the estimator's per-frame estimates (RGB-D + robot state; "
            f"trained on {s.estimator_episodes} other episodes, seeds from {s.estimator_seed}); no calibration is given. "
            "Curriculum: half the stage-2 samples exact, the rest noise of std uniform in [0, s], s ramped to 0.1 over the first half.")  # fmt: skip
    return [
        Table(
            "Calibration-free Cal. DP (issue 10): exact, noisy and estimated calibrations",
            rows,
            list(tasks),
            cells,
            note=note,
        )
    ]


# Cross-fitting: on its own store the frozen stage-1 DP already fits the training windows (its
# stage-2 loss moved 1.5% on pick_cube), so the twin has nothing to correct and learns nothing of
# the calibration. Trained on the other half of the seeds, stage 2 sees DP's errors on viewpoints
# DP never saw. Stage 2 gets twice the 1,920 steps it gets in table2: at 3,840 the lifted twin beat
# its 1,920-step self by +12 points on pick_cube (docs/results/table2_cpu/probes).
CROSSFIT_METHODS = ("dp", "cal_dp", "cal_dp_lifted_copy")
CROSSFIT_STAGE2 = ("max_steps=4000", "stage2_epochs=80")


def crossfit(b: Builder, tasks, methods) -> list[Table]:
    """DP trained on the first half of the store's seeds, and calibration twins on that DP trained
    on the second half. The halves are disjoint when the expert fails on none of the first half's
    seeds; each stage-2 run records how many scene seeds its stage 1 shared (``init_shared_seeds``)."""
    s = b.scale
    bad = [m for m in methods if m not in CROSSFIT_METHODS]
    if bad:
        raise BadConfigError(f"suite crossfit has rows {', '.join(CROSSFIT_METHODS)}; --methods {', '.join(bad)} is none of them")
    half = s.train_episodes // 2
    cells = []
    for t in tasks:
        first = b.dataset(t, episodes=half)
        second = b.dataset(t, episodes=half, seed=s.data_seed + half)
        for m in methods:
            run = b.train(m, first) if m not in CAL_BASE else b.train(m, second, stage2=CROSSFIT_STAGE2, stage1_data=first)
            cells.append(Cell(LABEL[m], t, b.eval(run), {"task": t, "method": m, "crossfit": m in CAL_BASE}))
    title = (f"Cross-fitted Cal. DP: stage 1 on seeds {s.data_seed}-{s.data_seed + half - 1}, stage 2 on the next {half}; "
             f"DP is that stage 1")  # fmt: skip
    return [Table(title, [LABEL[m] for m in methods], list(tasks), cells)]


@dataclass(frozen=True)
class Suite:
    build: Callable[..., list[Table]]
    tasks: tuple[str, ...]
    methods: tuple[str, ...] | None  # None: the suite has fixed rows (filtered by --methods on row names)
    doc: str


# The methods that work from free views (issue 36): the paper's two and our two, the rows its
# ablation tables are rerun with.
WORKING = ("dp", "cal_dp", "cal_dp_lifted_scratch", "pm_dp")

SUITES = {
    "table2": Suite(table2, PAPER_TASKS, ("bct", "act", "dp", "fp", "dp3", "cal_dp", "pm_dp", "pm_dp_plane"), "methods x tasks, free-view free-object (Table 2)"),
    "structure": Suite(structure, ("pull_drawer", "push_stick", "arrange_bottle"), None, "Cal. DP structure ablation (Table 3)"),
    "view_space": Suite(view_space, ("pick_cube", "classify_fruits"), ("dp", "cal_dp"), "observation-space ablation and train/test mismatch (Tables 4, 6, 7)"),
    "any_view": Suite(any_view, ("pick_cube", "push_stick"), ("pm_dp", "dp", "cal_dp_lifted_scratch"), "train on default and on wide, test on default, wide, paper and y2 (issue 35)"),
    "data_size": Suite(data_size, ("pick_cube",), WORKING, "success and training time against the number of episodes (Figure 6)"),
    "lr": Suite(lr, ("pick_cube", "classify_fruits", "push_stick"), ("dp",), "learning rate (Table 8; the paper's DP, any method with --methods)"),
    "calib_noise": Suite(calib_noise, _NOISE_TASKS, NOISE_METHODS, "calibration noise in training and at test (Tables 9-11), per calibration user"),
    "sampler": Suite(sampler, ("pick_cube",), None, "DDPM, DDIM and Euler sampling for DP / Cal. DP / FP / Cal. FP"),
    "background": Suite(background, ("pick_cube_clutter",), ("dp", "pm_dp"), "background removal on the cluttered pick_cube (Table 13, in simulation)"),
    "multi_view": Suite(multi_view, PAPER_TASKS, ("bct", "dp", "dp3", "cal_dp", "cal_dp_lifted_scratch", "pm_dp"), "multi-view stable-object (Table 12)"),
    "crossfit": Suite(crossfit, ("pick_cube",), CROSSFIT_METHODS, "Cal. DP's stage 2 on the other half of the seeds than its stage-1 DP"),
    "calib_free": Suite(calib_free, ("pick_cube",), None, "Cal. DP with an estimated calibration, noise and a noise curriculum (issue 10)"),
}  # fmt: skip


def build_suite(name: str, scale: str | Scale, tasks: list[str] | None = None, methods: list[str] | None = None,
                workers: int = 2, threads: int | None = None, eval_seed: int | None = None) -> list[Table]:  # fmt: skip
    """The tables of suite ``name``; ``tasks`` / ``methods`` restrict (or, for tasks, extend) its
    defaults. ``eval_seed``: the first seed of every evaluation instead of the scale's (the
    development seeds); other evaluation jobs, the same stores and trainings."""
    from anyview.sim.tasks import TASKS

    if name not in SUITES:
        raise UnknownNameError("suite", name, SUITES)
    if isinstance(scale, str):
        if scale not in SCALES:
            raise UnknownNameError("scale", scale, SCALES)
        scale = SCALES[scale]
    if eval_seed is not None:
        if eval_seed < 0:
            raise BadConfigError(f"--eval-seed must be >= 0, got {eval_seed}")
        scale = replace(scale, eval_seed=int(eval_seed))
    suite = SUITES[name]
    for t in tasks or ():
        if t not in TASKS:
            raise UnknownNameError("task", t, TASKS)
    if methods is not None and suite.methods is not None:
        for m in methods:
            if m not in METHODS:
                raise UnknownNameError("method", m, METHODS)
    elif methods is not None:
        rows = _fixed_rows(name)
        if not rows:
            raise BadConfigError(f"suite {name} has fixed rows; it takes no --methods")
        bad = [m for m in methods if m not in rows]
        if bad:
            raise BadConfigError(f"suite {name} has rows {', '.join(rows)}; --methods {', '.join(bad)} is none of them")
    chosen_methods = list(methods) if methods is not None else (list(suite.methods) if suite.methods else None)
    if chosen_methods is not None and suite.methods is not None:  # rows in the suite's order (the margins subtract down it)
        rank = [*suite.methods, *(m for m in METHODS if m not in suite.methods)]
        chosen_methods = sorted(dict.fromkeys(chosen_methods), key=rank.index)
    # Columns in the paper's order whatever order they were asked in (runs of a few tasks at a time add up).
    order = [*suite.tasks, *(t for t in PAPER_TASKS if t not in suite.tasks)]
    chosen_tasks = sorted(dict.fromkeys(tasks or suite.tasks), key=lambda t: order.index(t) if t in order else len(order))
    return suite.build(Builder(scale, workers, threads), chosen_tasks, chosen_methods)


def _fixed_rows(name: str) -> list[str]:
    if name == "structure":
        return list(STRUCTURE_VARIANTS)  # cal_mode names
    if name == "sampler":
        return sorted({m for m, _, _ in SAMPLER_ROWS.values()})
    return []
