"""`anyview demo`: the main job at laptop scale — generate, train, evaluate, report.

The demo trains what works at this scale: DP with the cpu preset's recipe (2 observation steps,
random crops, the sim-only auxiliary object loss) from the task's one ``fixed`` camera, the
first image rung of the diagnostic ladder (docs/results/ladder). It evaluates that policy
closed-loop from the same camera on unseen object placements, and then — the problem anyview
exists for — from new free viewpoints, where a fixed-camera policy is expected to fail.

Every step writes into ``--out`` and reuses what a previous run finished (the store is resumed,
training resumes from its last checkpoint), so an interrupted demo picks up where it stopped.
The report says what was measured, with its episode count, seeds and interval, and nothing else.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from anyview.data.store import committed_episodes, open_store


def _minutes(s: float) -> str:
    return f"{s / 60:.1f} min"


def plan_minutes(episodes: int, steps: int, eval_episodes: int, steps_per_s: float = 6.0) -> dict:
    """A time estimate for the announcement: generation runs at ~2 episodes/s with 2 workers,
    training at 5-7.5 steps/s on 2 quiet cores (measured for this recipe; 3 when the machine is
    shared), an evaluation episode ~1.5 s."""
    return {
        "generate": episodes * 0.5 + 10,
        "train": steps / steps_per_s + 20,
        "evaluate": 2 * (eval_episodes * 1.5 + 10),
    }


def run_demo(
    out: str | Path = "outputs/demo",
    task: str = "pick_cube",
    episodes: int = 200,
    steps: int = 5000,
    eval_episodes: int = 20,
    videos: int = 4,
    workers: int = 2,
    progress: bool = True,
) -> Path:
    from anyview.data.generate import generate
    from anyview.evaluation import EvalConfig, evaluate
    from anyview.train import TrainConfig, load_preset, train

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    est = plan_minutes(episodes, steps, eval_episodes)
    total = sum(est.values())
    print(
        f"anyview demo: {task}, {episodes} expert episodes from one fixed camera -> DP (cpu preset, {steps} steps) "
        f"-> {eval_episodes} closed-loop episodes from that camera, then {eval_episodes} from new viewpoints.\n"
        f"This takes about {total / 60:.0f} minutes on a 2-core CPU "
        f"(generate ~{_minutes(est['generate'])}, train ~{_minutes(est['train'])}, evaluate ~{_minutes(est['evaluate'])}).",
        flush=True,
    )
    times = {}
    store = out / f"{task}_fixed.zarr"
    t0 = time.time()
    resume = store.exists() and committed_episodes(open_store(store, check_values=False)) < episodes
    if not store.exists() or resume:
        generate(task, episodes, store, image_size=64, workers=workers, seed=0, view_space="fixed", resume=resume, progress=progress)
    times["generate_s"] = time.time() - t0

    t0 = time.time()
    cfg = TrainConfig.from_dict({**load_preset("cpu"), "max_steps": steps})
    run = out / "dp"
    train("dp", store, run, cfg, progress=progress)
    times["train_s"] = time.time() - t0

    infos = {}
    for name, space in (("eval_fixed", "fixed"), ("eval_free_view", "default")):
        t0 = time.time()
        ec = EvalConfig(str(run), task, episodes=eval_episodes, workers=workers, videos=videos, view_space=space)
        infos[name] = evaluate(ec, out / name, progress=progress)
        times[f"{name}_s"] = time.time() - t0
    report = write_report(out, task, episodes, steps, run, infos, times)
    a, f = infos["eval_fixed"]["aggregated"], infos["eval_free_view"]["aggregated"]
    print(
        f"DP on {task}: {a['pc_success']:.0f}% from its fixed camera ({a['n_success']}/{a['n_episodes']}, 95% CI "
        f"{a['ci95_low']:.0f}-{a['ci95_high']:.0f}%), {f['pc_success']:.0f}% from new viewpoints "
        f"({f['n_success']}/{f['n_episodes']}). Report: {report}",
        flush=True,
    )
    return report


def _final_loss(run: Path) -> float | None:
    path = run / "metrics.jsonl"
    if not path.exists():
        return None
    lines = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
    return lines[-1]["loss"] if lines else None


def _row(label: str, info: dict) -> str:
    a = info["aggregated"]
    s = info["seeds"]
    return (f"| {label} | **{a['pc_success']:.1f}%** ({a['n_success']}/{a['n_episodes']}) | "
            f"{a['ci95_low']:.1f}% – {a['ci95_high']:.1f}% | {s[0]}–{s[-1]} |")  # fmt: skip


def write_report(out: Path, task: str, episodes: int, steps: int, run: Path, infos: dict, times: dict) -> Path:
    fixed, free = infos["eval_fixed"], infos["eval_free_view"]
    rel = lambda p: str(Path(p).relative_to(out)) if p else "-"
    videos = "\n".join(f"- [{Path(v).name}]({rel(v)})" for v in fixed["videos"] + free["videos"]) or "- (none)"
    loss = _final_loss(run)
    text = f"""# anyview demo report

Task **{task}**; Diffusion Policy trained on {episodes} expert episodes (store `{task}_fixed.zarr`, scene
seeds from 0) seen from the task's one `fixed` camera, with the `cpu` preset (2 observation steps,
56 px random crops, the simulation-only auxiliary object loss) for {steps} steps, then evaluated
closed-loop on unseen object placements (seeds disjoint from the training seeds).

| evaluation | success | 95% Wilson interval | seeds |
|---|---|---|---|
{_row("the training camera (`fixed` view space)", fixed)}
{_row("new free viewpoints (`default` view space)", free)}

Final training loss {loss if loss is None else f'{loss:.4f}'}. Time: generate {_minutes(times['generate_s'])},
train {_minutes(times['train_s'])}, evaluate {_minutes(times['eval_fixed_s'] + times['eval_free_view_s'])}.

The second row is the problem anyview is for: a policy trained from one camera is not expected to
work when the camera moves. The Calibration Diffusion Policy (`anyview train --policy cal_dp`) and
the point-map policy (`--policy pm_dp`) are trained on free-view stores for that; their measured
results, and the ladder this recipe was chosen on, are in docs/results/ladder/README.md. Nothing
here has been run at the `paper` preset.

Pictures: contact sheets [fixed camera]({rel(fixed['contact_sheet'])}) and
[free view]({rel(free['contact_sheet'])}) (predicted 8-step end-effector path drawn through the
calibration; green frame = success), the [loss curve](dp/loss_curve.png), and videos:

{videos}

Per-episode results: [eval_fixed/eval_info.json](eval_fixed/eval_info.json),
[eval_free_view/eval_info.json](eval_free_view/eval_info.json).

Reproduce:

```
anyview generate --task {task} --episodes {episodes} --view-space fixed --image-size 64 --out {out}/{task}_fixed.zarr
anyview train --policy dp --dataset {out}/{task}_fixed.zarr --out {out}/dp --max-steps {steps}
anyview eval --checkpoint {out}/dp --task {task} --episodes {fixed['aggregated']['n_episodes']} --view-space fixed --out {out}/eval_fixed
anyview eval --checkpoint {out}/dp --task {task} --episodes {free['aggregated']['n_episodes']} --view-space default --out {out}/eval_free_view
```
"""
    path = out / "report.md"
    tmp = out / ".report.md.tmp"
    tmp.write_text(text)
    tmp.replace(path)
    return path
