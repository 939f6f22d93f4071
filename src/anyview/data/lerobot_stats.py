"""meta/stats.json and the per-episode ``stats/<feature>/<stat>`` columns, as LeRobot 0.4.x lays them out.

Shapes follow LeRobot's ``compute_episode_stats``: a video feature has per-channel stats of
shape (3, 1, 1) in [0, 1]; a numeric feature is reduced over every axis but its last, so [9]
gives (9,), a scalar (1,), and a 2-D [H, W] depth map (W,) (LeRobot's own writer does the same).
``count`` is the number of frames. One difference, on purpose: the quantiles of an episode are
exact (``np.quantile``) where LeRobot estimates them from a histogram. The dataset's stats
combine the episodes' with LeRobot's ``aggregate_stats`` formulas (count-weighted means and
quantiles, pooled variance), so a LeRobot tool that merges datasets gets the numbers it expects.
"""

from __future__ import annotations

import numpy as np

QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
Stats = dict[str, np.ndarray]


def feature_stats(values: np.ndarray, video: bool = False) -> Stats:
    """Stats of one episode's values [n, *shape] (video: uint8 RGB [n, H, W, 3])."""
    values = np.asarray(values)
    n = len(values)
    if video:
        x = values.reshape(-1, values.shape[-1]).astype(np.float64) / 255.0
    else:
        # Every axis but the last is a sample axis; a column of scalars is one value wide.
        x = values.reshape(-1, values.shape[-1]) if values.ndim > 1 else values.reshape(n, 1)
    xf = x.astype(np.float64, copy=False)
    stats = {
        "min": x.min(axis=0),
        "max": x.max(axis=0),
        "mean": xf.mean(axis=0),
        "std": xf.std(axis=0),
        "count": np.array([n], dtype=np.int64),
    }
    qs = np.quantile(xf, list(QUANTILES.values()), axis=0)
    stats.update({k: qs[i] for i, k in enumerate(QUANTILES)})
    if video:
        stats = {k: v if k == "count" else v.reshape(-1, 1, 1) for k, v in stats.items()}
    return stats


def aggregate(episodes: list[Stats]) -> Stats:
    """The stats of the episodes together (LeRobot's ``aggregate_feature_stats``)."""
    counts = np.array([int(s["count"][0]) for s in episodes], dtype=np.float64)
    total = counts.sum()

    def weighted(key: str, values=None) -> np.ndarray:
        v = np.stack([s[key] for s in episodes]) if values is None else values
        return (v * counts.reshape((-1,) + (1,) * (v.ndim - 1))).sum(axis=0) / total

    mean = weighted("mean")
    means = np.stack([s["mean"] for s in episodes])
    out = {
        "min": np.min(np.stack([s["min"] for s in episodes]), axis=0),
        "max": np.max(np.stack([s["max"] for s in episodes]), axis=0),
        "mean": mean,
        "std": np.sqrt(weighted("std", np.stack([s["std"] for s in episodes]) ** 2 + (means - mean) ** 2)),
        "count": np.array([int(total)], dtype=np.int64),
    }
    out.update({k: weighted(k) for k in QUANTILES})
    return out


def to_json(stats: dict[str, Stats]) -> dict:
    return {key: {k: v.tolist() for k, v in s.items()} for key, s in stats.items()}


def episode_columns(stats: dict[str, Stats]) -> dict[str, list]:
    """One episode's stats as meta/episodes values ``stats/<feature>/<stat>``."""
    return {f"stats/{key}/{k}": v.tolist() for key, s in stats.items() for k, v in s.items()}
