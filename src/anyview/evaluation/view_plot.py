"""Success against where the camera stood: `anyview plot-views`.

Every episode row of an eval_info.json records its camera's placement relative to the centre of
the task's workspace (``camera``: distance, azimuth, elevation, fovy; see
:func:`anyview.geometry.camera_placement`). This module bins the episodes of one or more
evaluations along each of the four and plots the success rate per bin with its Wilson interval,
one line per evaluation, so a policy's view-space generalisation reads at a glance: where it
still works, and from which distance or side it stops.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from anyview.errors import AnyviewError
from anyview.evaluation.rollout import wilson_interval

AXES = (("distance_m", "camera distance from the workspace centre (m)"), ("azimuth_deg", "azimuth (deg, 0 = facing the robot)"),
        ("elevation_deg", "elevation (deg)"), ("fovy_deg", "vertical field of view (deg)"))  # fmt: skip


def read_episodes(path: str | Path) -> tuple[dict, list[dict]]:
    """(eval_info.json, its episode rows) of an eval folder or file; rows without the camera's
    placement (an evaluation older than the field) are refused in one line."""
    p = Path(path)
    f = p / "eval_info.json" if p.is_dir() else p
    try:
        info = json.loads(f.read_text())
        rows = info["per_episode"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise AnyviewError(f"{f}: not a readable eval_info.json ({type(e).__name__}: {e})") from None
    if not rows or any("camera" not in r for r in rows):
        raise AnyviewError(f"{f}: its episodes do not record the camera's placement; evaluate again with this anyview version")
    return info, rows


def binned(values: np.ndarray, success: np.ndarray, edges: np.ndarray) -> list[dict]:
    """Per bin ``[edges[i], edges[i+1])`` (the last one closed): its centre, episode count,
    successes, rate and 95% Wilson interval (percent). Empty bins are left out."""
    out = []
    idx = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, len(edges) - 2)
    for i in range(len(edges) - 1):
        m = idx == i
        n = int(m.sum())
        if n == 0:
            continue
        k = int(success[m].sum())
        lo, hi = wilson_interval(k, n)
        out.append({"centre": float((edges[i] + edges[i + 1]) / 2), "lo_edge": float(edges[i]), "hi_edge": float(edges[i + 1]),
                    "n": n, "k": k, "pc": 100.0 * k / n, "ci95": [100.0 * lo, 100.0 * hi]})  # fmt: skip
    return out


def summarise(evals: list[tuple[str, list[dict]]], bins: int = 5) -> dict:
    """Each axis' common bin edges (equal width over all the evaluations' episodes) and, per
    evaluation, its bins."""
    out = {}
    for key, _ in AXES:
        allv = np.concatenate([[r["camera"][key] for r in rows] for _, rows in evals])
        lo, hi = float(allv.min()), float(allv.max())
        edges = np.linspace(lo, hi if hi > lo else lo + 1e-6, bins + 1)
        out[key] = {"edges": edges.tolist(), "evals": {
            label: binned(np.asarray([r["camera"][key] for r in rows]), np.asarray([bool(r["success"]) for r in rows]), edges)
            for label, rows in evals}}  # fmt: skip
    return out


def plot_views(paths: list[str], out: str | Path, labels: list[str] | None = None, bins: int = 5) -> dict:
    """Write the picture ``out`` (PNG) and its numbers beside it (``out`` with .json)."""
    if bins < 1:
        raise AnyviewError(f"--bins must be >= 1, got {bins}")
    if labels is not None and len(labels) != len(paths):
        raise AnyviewError(f"{len(labels)} labels for {len(paths)} evaluations")
    evals = []
    for i, p in enumerate(paths):
        info, rows = read_episodes(p)
        name = labels[i] if labels else f"{info.get('policy')} on {info.get('view_space')} ({Path(p).name})"
        evals.append((name, rows))
    numbers = summarise(evals, bins)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(AXES), figsize=(4.2 * len(AXES), 3.6), sharey=True)
    for ax, (key, title) in zip(axes, AXES):
        for label, _ in evals:
            b = numbers[key]["evals"][label]
            x = [c["centre"] for c in b]
            y = [c["pc"] for c in b]
            err = [[c["pc"] - c["ci95"][0] for c in b], [c["ci95"][1] - c["pc"] for c in b]]
            ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=label)
        ax.set_xlabel(title)
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success (%), 95% interval")
    axes[0].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    out.with_suffix(".json").write_text(json.dumps({"evaluations": [{"label": lbl, "path": str(p)} for (lbl, _), p in zip(evals, paths)],
                                                    "bins": numbers}, indent=1))  # fmt: skip
    return numbers


def run_cli(args) -> int:
    paths, labels = [], []
    for a in args.evals:
        path, _, label = a.partition("=")
        paths.append(path)
        labels.append(label or None)
    numbers = plot_views(paths, args.out, [lbl or Path(p).name for p, lbl in zip(paths, labels)] if any(labels) else None, args.bins)
    print(f"wrote {args.out} and {Path(args.out).with_suffix('.json')} ({len(paths)} evaluations, {len(numbers)} axes)")
    return 0
