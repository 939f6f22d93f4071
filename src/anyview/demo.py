"""`anyview demo`: the problem and anyview's answer, side by side, at laptop scale.

Two policies are trained on the same task and evaluated on the same unseen cameras:

- **the problem**: Diffusion Policy trained on expert episodes seen from the task's one
  ``fixed`` camera (the cpu preset's recipe). It is evaluated from that camera, where it works,
  and from new free viewpoints, where a fixed-camera policy is expected to fail;
- **the answer**: the point-map policy pm_dp trained on free-view episodes (every episode from a
  new random camera, with its calibration), evaluated from the same new viewpoints and object
  placements as the fixed-camera DP (the same evaluation seeds).

Every stage writes into ``--out`` and reuses what a previous run finished (stores resume,
trainings resume from their last checkpoint, a finished evaluation is read back), so an
interrupted demo picks up where it stopped. A line before every stage says where the demo is
and how long the rest should take. The report says what was measured, with its episode count,
seeds and interval, and nothing else; ``story.png`` shows the same unseen camera under both
policies.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

EVAL_SEED = 200_000  # report seeds: no recipe was chosen on them (the development seeds are 100000+); the stores use 0+


@dataclass
class DemoConfig:
    """What the demo runs; the defaults fit the whole demo in ~18 minutes on 2 cores (17.6 measured)."""

    task: str = "pick_cube"
    free_episodes: int = 300  # free-view expert episodes for pm_dp (the pm_dp recipe's store)
    fixed_episodes: int = 200  # fixed-camera expert episodes for DP (the ladder's rung 1 store)
    preset: str = "cpu_fast"  # both trainings: the cpu recipe at batch 128 in bf16
    # pm_dp: the cpu recipe's 6,400 x 64 samples at batch 128 (88% on the development seeds, 8 min).
    pm_steps: int = 3200
    # DP: the preset's 90 epochs of the 200 episodes at batch 128 (5.5 min; 38% from its own camera
    # on the development seeds, where the ladder's 6,400 steps at batch 64 get 76%).
    dp_steps: int = 2880
    eval_episodes: int = 20
    videos: int = 4
    workers: int = 2
    # key=value overrides for both trainings, after the preset (tests use tiny networks).
    train_overrides: list[str] = field(default_factory=list)


# Rough rates on 2 quiet cores, measured for these recipes (benchmarks/train_throughput.py,
# docs/benchmarks.md): generation ~4 episodes/s, pm_dp ~6.5 steps/s and DP ~8 steps/s at batch
# 128 (the host's speed varies by a third and more), ~1.5 s per evaluation episode on 2 workers.
RATES = {"generate_ep_s": 0.25, "pm_step_s": 0.15, "dp_step_s": 0.125, "eval_ep_s": 1.5}


def plan_seconds(cfg: DemoConfig) -> dict[str, float]:
    """Each stage's expected seconds, for the announcement and the ETA lines."""
    ev = cfg.eval_episodes * RATES["eval_ep_s"] + 15
    return {
        "generate free-view episodes": cfg.free_episodes * RATES["generate_ep_s"] + 10,
        "generate fixed-camera episodes": cfg.fixed_episodes * RATES["generate_ep_s"] + 10,
        "train pm_dp (free views)": cfg.pm_steps * RATES["pm_step_s"] + 20,
        "train DP (fixed camera)": cfg.dp_steps * RATES["dp_step_s"] + 20,
        "evaluate pm_dp from new views": ev,
        "evaluate DP from its camera": ev,
        "evaluate DP from new views": ev,
    }


def _minutes(s: float) -> str:
    return f"{s / 60:.1f} min"


class _Stages:
    """Prints ``[k/N] stage ... (ETA)`` before each stage, the ETA from the plan scaled by how
    far the finished stages ran over or under theirs."""

    def __init__(self, plan: dict[str, float]) -> None:
        self.plan, self.names = plan, list(plan)
        self.t0 = time.time()
        self.done_planned = 0.0
        self.times: dict[str, float] = {}

    def run(self, name: str, fn):
        k = self.names.index(name) + 1
        elapsed = time.time() - self.t0
        speed = elapsed / self.done_planned if self.done_planned > 30 else 1.0
        left = sum(self.plan[n] for n in self.names[k - 1 :]) * speed
        print(f"[{k}/{len(self.names)}] {name} (elapsed {_minutes(elapsed)}, about {_minutes(left)} left)", flush=True)
        t = time.time()
        result = fn()
        self.times[name] = time.time() - t
        self.done_planned += self.plan[name]
        return result


def run_demo(out: str | Path = "outputs/demo", cfg: DemoConfig | None = None, progress: bool = True) -> Path:
    from anyview.data.generate import generate
    from anyview.data.store import committed_episodes, open_store
    from anyview.evaluation import EvalConfig, evaluate
    from anyview.evaluation.runner import describe_checkpoint
    from anyview.train import TrainConfig, apply_overrides, load_preset, train

    cfg = cfg or DemoConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plan = plan_seconds(cfg)
    print(
        f"anyview demo on {cfg.task}: the problem and the answer, on the same unseen cameras.\n"
        f"  the problem: DP trained on {cfg.fixed_episodes} episodes from one fixed camera, evaluated there and from new viewpoints;\n"
        f"  the answer: pm_dp trained on {cfg.free_episodes} episodes from random cameras, evaluated from the same new viewpoints.\n"
        f"About {_minutes(sum(plan.values()))} on 2 CPU cores.",
        flush=True,
    )
    stages = _Stages(plan)
    stores = {"default": out / f"{cfg.task}_free_view.zarr", "fixed": out / f"{cfg.task}_fixed.zarr"}
    counts = {"default": cfg.free_episodes, "fixed": cfg.fixed_episodes}

    def gen(space: str):
        store = stores[space]
        resume = store.exists() and committed_episodes(open_store(store, check_values=False)) < counts[space]
        if not store.exists() or resume:
            generate(cfg.task, counts[space], store, image_size=64, workers=cfg.workers, seed=0, view_space=space,
                     resume=resume, progress=progress)  # fmt: skip

    stages.run("generate free-view episodes", lambda: gen("default"))
    stages.run("generate fixed-camera episodes", lambda: gen("fixed"))

    runs = {"pm_dp": out / "pm_dp", "dp": out / "dp"}

    def fit(policy: str, steps: int, space: str):
        d = apply_overrides(load_preset(cfg.preset, policy), [*cfg.train_overrides, f"max_steps={steps}"])
        train(policy, stores[space], runs[policy], TrainConfig.from_dict(d), progress=progress)

    stages.run("train pm_dp (free views)", lambda: fit("pm_dp", cfg.pm_steps, "default"))
    stages.run("train DP (fixed camera)", lambda: fit("dp", cfg.dp_steps, "fixed"))

    def ev(policy: str, space: str, folder: str):
        path = out / folder
        done = path / "eval_info.json"
        if done.exists():  # a finished evaluation of this checkpoint, view space and these episodes is kept
            info = json.loads(done.read_text())
            same = (info.get("train_step") == describe_checkpoint(str(runs[policy]))["step"] and info.get("view_space") == space
                    and info.get("seeds") == list(range(EVAL_SEED, EVAL_SEED + cfg.eval_episodes)))  # fmt: skip
            if same:
                return info
        ec = EvalConfig(str(runs[policy]), cfg.task, episodes=cfg.eval_episodes, seed=EVAL_SEED, workers=cfg.workers,
                        videos=cfg.videos, view_space=space)  # fmt: skip
        return evaluate(ec, path, progress=progress)

    infos = {
        "pm_dp_free_view": stages.run(
            "evaluate pm_dp from new views", lambda: ev("pm_dp", "default", "eval_pm_dp_free_view")
        ),
        "dp_fixed": stages.run("evaluate DP from its camera", lambda: ev("dp", "fixed", "eval_dp_fixed")),
        "dp_free_view": stages.run("evaluate DP from new views", lambda: ev("dp", "default", "eval_dp_free_view")),
    }
    story = story_picture(out, infos) if cfg.videos > 0 else None
    report = write_report(out, cfg, infos, stages.times, story, time.time() - stages.t0)
    a, b, c = (infos[k]["aggregated"] for k in ("pm_dp_free_view", "dp_fixed", "dp_free_view"))
    print(
        f"{cfg.task} from {a['n_episodes']} unseen cameras: pm_dp {a['pc_success']:.0f}% ({a['n_success']}/{a['n_episodes']}), "
        f"fixed-camera DP {c['pc_success']:.0f}% ({c['n_success']}/{c['n_episodes']}; {b['pc_success']:.0f}% from its own camera). "
        f"Report: {report}",
        flush=True,
    )
    return report


def _sheet_row(sheet: Path, rows: int, i: int):
    """Strip ``i`` of a contact sheet (one strip per recorded episode, equal heights)."""
    import matplotlib.image as mpimg

    img = mpimg.imread(str(sheet))
    h = img.shape[0] // rows
    return img[i * h : (i + 1) * h]


def story_episode(infos: dict) -> int:
    """Which recorded episode the story shows: the first that pm_dp solved and DP did not, else
    the first pm_dp solved, else the first (a picture of the answer, chosen as such: its caption
    names the seed, and the rates beside it are over all episodes)."""
    n = min(len(infos["pm_dp_free_view"]["videos"]), len(infos["dp_free_view"]["videos"]))
    pm, dp = infos["pm_dp_free_view"]["per_episode"], infos["dp_free_view"]["per_episode"]
    for want_dp_failure in (True, False):
        for i in range(n):
            if pm[i]["success"] and (not want_dp_failure or not dp[i]["success"]):
                return i
    return 0


def story_picture(out: Path, infos: dict) -> Path:
    """story.png: one evaluation episode (one unseen camera and object placement, the same seed)
    under the fixed-camera DP and under pm_dp, five frames each with the predicted path drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    i = story_episode(infos)
    rows = [
        ("dp_free_view", "DP trained from one fixed camera"),
        ("pm_dp_free_view", "pm_dp trained from random cameras (ours)"),
    ]
    fig, axes = plt.subplots(len(rows), 1, figsize=(10, 4.6))
    for ax, (key, label) in zip(axes, rows):
        info = infos[key]
        ep = info["per_episode"][i]
        verdict = "success" if ep["success"] else "failure"
        ax.imshow(_sheet_row(out / f"eval_{key}" / "contact_sheet.png", len(info["videos"]), i))  # where ev() wrote it
        ax.set_title(f"{label}: {verdict} (seed {ep['seed']}); {info['aggregated']['pc_success']:.0f}% over "
                     f"{info['aggregated']['n_episodes']} unseen cameras", fontsize=9)  # fmt: skip
        ax.axis("off")
    fig.suptitle("The same camera, never seen in training: the problem and the answer", fontsize=11)
    fig.tight_layout()
    path = out / "story.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _final_loss(run: Path) -> float | None:
    path = run / "metrics.jsonl"
    if not path.exists():
        return None
    lines = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
    return lines[-1]["loss"] if lines else None


def _row(policy: str, trained: str, evaluated: str, info: dict) -> str:
    a = info["aggregated"]
    s = info["seeds"]
    return (f"| {policy} | {trained} | {evaluated} | **{a['pc_success']:.1f}%** ({a['n_success']}/{a['n_episodes']}) | "
            f"{a['ci95_low']:.1f}% – {a['ci95_high']:.1f}% | {s[0]}–{s[-1]} |")  # fmt: skip


def write_report(out: Path, cfg: DemoConfig, infos: dict, times: dict, story: Path | None, total_s: float) -> Path:
    pm, fixed, free = infos["pm_dp_free_view"], infos["dp_fixed"], infos["dp_free_view"]
    rel = lambda p: str(Path(p).relative_to(out)) if p else "-"
    videos = (
        "\n".join(f"- {k}: [{Path(v).name}]({rel(v)})" for k, i in infos.items() for v in i["videos"]) or "- (none)"
    )
    sheets = ", ".join(f"[{k}]({rel(i['contact_sheet'])})" for k, i in infos.items() if i.get("contact_sheet"))
    t = cfg.task
    times_md = "; ".join(f"{k} {_minutes(v)}" for k, v in times.items())
    over = " ".join(cfg.train_overrides)
    text = f"""# anyview demo report

Task **{t}**: the same {pm["aggregated"]["n_episodes"]} evaluation episodes (seeds {pm["seeds"][0]}–{pm["seeds"][-1]}, each a
camera and an object placement never seen in training) for both policies.

| policy | trained on | evaluated from | success | 95% Wilson interval | seeds |
|---|---|---|---|---|---|
{_row("pm_dp (point maps, ours)", f"{cfg.free_episodes} episodes, a new random camera each", "new viewpoints (`default` space)", pm)}
{_row("DP", f"{cfg.fixed_episodes} episodes from one `fixed` camera", "new viewpoints (`default` space)", free)}
{_row("DP", f"{cfg.fixed_episodes} episodes from one `fixed` camera", "its training camera (`fixed`)", fixed)}

The second row is the problem anyview is for: a policy trained from one camera fails when the camera
moves. The first is the answer: pm_dp lifts every pixel into the robot's frame through the camera's
calibration, so a new camera shows it the same scene. Both train with the `{cfg.preset}` preset (2 observation
steps, 56 px random crops; pm_dp {cfg.pm_steps} steps, DP {cfg.dp_steps}) including
its auxiliary loss on where the demonstration closes the gripper next (`policy.aux_demo_weight`),
a label every real dataset has too: no simulator-only label is read (`train_labels` in each
eval_info.json). Final training losses: pm_dp {_fmt(_final_loss(out / "pm_dp"))}, DP {_fmt(_final_loss(out / "dp"))}.

{f"![the same unseen camera under both policies]({rel(story)})" if story else ""}
{f"*Episode {story_episode(infos)} of the recorded ones, chosen as the first that pm_dp solved (and DP did not, where there is one).*" if story else ""}

Time: {_minutes(total_s)} in all ({times_md}).

Pictures: contact sheets ({sheets}; the predicted 8-step end-effector path drawn through the
calibration, green frame = success), loss curves [pm_dp](pm_dp/loss_curve.png) and
[DP](dp/loss_curve.png), and videos:

{videos}

Per-episode results: {", ".join(f"[eval_{k}/eval_info.json](eval_{k}/eval_info.json)" for k in infos)}.

Reproduce (rerunning `anyview demo` resumes what is done):

```
anyview generate --task {t} --episodes {cfg.free_episodes} --view-space default --out {out}/{t}_free_view.zarr
anyview generate --task {t} --episodes {cfg.fixed_episodes} --view-space fixed --out {out}/{t}_fixed.zarr
anyview train --policy pm_dp --dataset {out}/{t}_free_view.zarr --out {out}/pm_dp --preset {cfg.preset} --max-steps {cfg.pm_steps} {over}
anyview train --policy dp --dataset {out}/{t}_fixed.zarr --out {out}/dp --preset {cfg.preset} --max-steps {cfg.dp_steps} {over}
anyview eval --checkpoint {out}/pm_dp --task {t} --episodes {cfg.eval_episodes} --seed {EVAL_SEED} --out {out}/eval_pm_dp_free_view
anyview eval --checkpoint {out}/dp --task {t} --episodes {cfg.eval_episodes} --seed {EVAL_SEED} --view-space fixed --out {out}/eval_dp_fixed
anyview eval --checkpoint {out}/dp --task {t} --episodes {cfg.eval_episodes} --seed {EVAL_SEED} --view-space default --out {out}/eval_dp_free_view
```
"""
    path = out / "report.md"
    tmp = out / ".report.md.tmp"
    tmp.write_text(text)
    tmp.replace(path)
    return path


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.4f}"
