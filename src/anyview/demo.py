"""`anyview demo`: the main job at laptop scale — generate, train Cal. DP, evaluate, report.

Every step writes into ``--out`` and reuses what a previous run finished (the store is resumed,
training resumes from its last checkpoint), so an interrupted demo picks up where it stopped.
The report says what was measured, with its episode count, seeds and interval; at this scale
the policy is far from the paper's, and the report says so rather than dress it up.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from anyview.data.store import committed_episodes, open_store


def _minutes(s: float) -> str:
    return f"{s / 60:.1f} min"


def plan_minutes(episodes: int, epochs: int, stage2_epochs: int, eval_episodes: int, samples_per_s: float = 250.0) -> dict:
    """A time estimate for the announcement: pick_cube episodes are ~23 frames, training runs
    at ~250-330 samples/s on 2 cores and an evaluation episode takes ~2-3 s with 2 workers."""
    frames = 23 * episodes
    return {
        "generate": episodes * 0.7,
        "train": frames * (epochs + stage2_epochs) / samples_per_s + 20,
        "evaluate": eval_episodes * 2.5 + 10,
    }


def run_demo(
    out: str | Path = "outputs/demo",
    task: str = "pick_cube",
    episodes: int = 60,
    epochs: int = 60,
    stage2_epochs: int = 20,
    eval_episodes: int = 20,
    videos: int = 4,
    workers: int = 2,
    progress: bool = True,
) -> Path:
    from anyview.data.generate import generate
    from anyview.evaluation import EvalConfig, evaluate
    from anyview.train import TrainConfig, apply_overrides, load_preset, train

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    est = plan_minutes(episodes, epochs, stage2_epochs, eval_episodes)
    total = sum(est.values())
    print(
        f"anyview demo: {task}, {episodes} expert episodes -> Cal. DP (cpu preset, {epochs} + {stage2_epochs} epochs) "
        f"-> {eval_episodes} closed-loop episodes from unseen viewpoints.\n"
        f"This takes about {total / 60:.0f} minutes on a 2-core CPU "
        f"(generate ~{_minutes(est['generate'])}, train ~{_minutes(est['train'])}, evaluate ~{_minutes(est['evaluate'])}).",
        flush=True,
    )
    times = {}
    store = out / f"{task}.zarr"
    t0 = time.time()
    resume = store.exists() and committed_episodes(open_store(store, check_values=False)) < episodes
    if not store.exists() or resume:
        generate(task, episodes, store, image_size=64, workers=workers, seed=0, resume=resume, progress=progress)
    times["generate_s"] = time.time() - t0

    t0 = time.time()
    d = apply_overrides(load_preset("cpu"), [f"epochs={epochs}", f"stage2_epochs={stage2_epochs}"])
    cfg = TrainConfig.from_dict(d)
    run = out / "cal_dp"
    train("cal_dp", store, run, cfg, progress=progress)
    times["train_s"] = time.time() - t0

    t0 = time.time()
    ev_dir = out / "eval"
    info = evaluate(EvalConfig(str(run), task, episodes=eval_episodes, workers=workers, videos=videos), ev_dir, progress=progress)
    times["evaluate_s"] = time.time() - t0
    report = write_report(out, task, episodes, cfg, run, info, times)
    a = info["aggregated"]
    print(
        f"Cal. DP on {task}: {a['pc_success']:.0f}% success ({a['n_success']}/{a['n_episodes']}, 95% CI "
        f"{a['ci95_low']:.0f}-{a['ci95_high']:.0f}%). Report: {report}",
        flush=True,
    )
    return report


def _final_loss(run: Path) -> float | None:
    path = run / "metrics.jsonl"
    if not path.exists():
        return None
    lines = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
    return lines[-1]["loss"] if lines else None


def write_report(out: Path, task: str, episodes: int, cfg, run: Path, info: dict, times: dict) -> Path:
    a = info["aggregated"]
    seeds = info["seeds"]
    rel = lambda p: str(Path(p).relative_to(out)) if p else "-"
    videos = "\n".join(f"- [{Path(v).name}]({rel(v)})" for v in info["videos"]) or "- (none)"
    l1, l2 = _final_loss(run / "stage1"), _final_loss(run / "stage2")
    text = f"""# anyview demo report

Task **{task}**; Calibration Diffusion Policy trained on {episodes} expert episodes (store
`{task}.zarr`, scene seeds from 0) with the `cpu` preset for {cfg.epochs} epochs of stage 1 (DP)
and {cfg.stage2_epochs} of stage 2 (calibration network), then evaluated closed-loop.

| | |
|---|---|
| success | **{a['pc_success']:.1f}%** ({a['n_success']}/{a['n_episodes']} episodes) |
| 95% Wilson interval | {a['ci95_low']:.1f}% – {a['ci95_high']:.1f}% |
| protocol | {info['protocol']}: a new viewpoint ({info['view_space']} view space) and object placement every episode |
| evaluation seeds | {seeds[0]}–{seeds[-1]} (disjoint from the training seeds) |
| final training loss | stage 1 {l1 if l1 is None else f'{l1:.4f}'}, stage 2 {l2 if l2 is None else f'{l2:.4f}'} |
| time | generate {_minutes(times['generate_s'])}, train {_minutes(times['train_s'])}, evaluate {_minutes(times['evaluate_s'])} |

This is a laptop-scale run: {episodes} episodes and minutes of training, where the paper trains on
hundreds of episodes for 1,400 epochs on a GPU. Expect a low success rate here; the same
commands at the `paper` preset are the real experiment.

Pictures: [contact sheet]({rel(info['contact_sheet'])}) (predicted 8-step end-effector path drawn
through the calibration; green frame = success), loss curves
[stage 1](cal_dp/stage1/loss_curve.png) and [stage 2](cal_dp/stage2/loss_curve.png), and videos:

{videos}

Per-episode results: [eval/eval_info.json](eval/eval_info.json).

Reproduce:

```
anyview generate --task {task} --episodes {episodes} --image-size 64 --out {out}/{task}.zarr
anyview train --policy cal_dp --dataset {out}/{task}.zarr --out {out}/cal_dp epochs={cfg.epochs} stage2_epochs={cfg.stage2_epochs}
anyview eval --checkpoint {out}/cal_dp --task {task} --episodes {a['n_episodes']} --videos {len(info['videos'])} --out {out}/eval
```
"""
    path = out / "report.md"
    tmp = out / ".report.md.tmp"
    tmp.write_text(text)
    tmp.replace(path)
    return path
