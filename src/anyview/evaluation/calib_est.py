"""Held-out error of a trained calibration estimator on a store's episodes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from anyview.policies.calib_est.modeling import RunningCalibration, calib_errors, to_calib


def held_out_errors(run: str | Path, dataset: str | Path, episodes: list[int] | None = None, batch: int = 256) -> dict:
    """Per-episode errors of the first frame's estimate and of the mean over all its frames.
    ``episodes`` defaults to the run's validation episodes (viewpoints it never trained on)."""
    import yaml

    from anyview.data.store import open_store
    from anyview.errors import BadConfigError
    from anyview.policies.loading import load_policy

    est = load_policy(run)
    if episodes is None:
        cfg_path = Path(run) / "config.yaml"
        episodes = (
            list((yaml.safe_load(cfg_path.read_text()) or {}).get("val_episodes") or []) if cfg_path.exists() else []
        )
        if not episodes:
            raise BadConfigError(f"{run} has no validation episodes; name the episodes to check")
    root = open_store(dataset)
    ends = np.asarray(root["meta/episode_ends"][:])
    starts = np.concatenate([[0], ends[:-1]])
    calib = np.asarray(root["meta/calib"][:], np.float64)
    intr = np.asarray(root["meta/intrinsics"][:], np.float32)
    rows = []
    for e in episodes:
        sl = slice(int(starts[e]), int(ends[e]))
        rgb = torch.from_numpy(np.asarray(root["data/rgb"][sl])).permute(0, 3, 1, 2)[:, None]
        depth = torch.from_numpy(np.asarray(root["data/depth"][sl]).astype(np.float32) / 1000.0)[:, None, None]
        state = torch.from_numpy(np.asarray(root["data/state"][sl], np.float32))[:, None]
        n = rgb.shape[0]
        cs, rs = [], []
        with torch.no_grad():
            for i in range(0, n, batch):
                obs = {"rgb": rgb[i : i + batch], "depth": depth[i : i + batch], "state": state[i : i + batch],
                       "intrinsics": torch.from_numpy(intr[e]).expand(min(batch, n - i), 4)}  # fmt: skip
                c, r = est.estimate(obs)
                cs.append(c.double().numpy())
                rs.append(r.double().numpy())
        c, r = np.concatenate(cs), np.concatenate(rs)
        run_mean = RunningCalibration()
        for k in range(n):
            mean = run_mean.add(c[k], r[k])
        rows.append({"episode": int(e), "frames": n, "first_frame": calib_errors(to_calib(c[0], r[0]), calib[e]),
                     "episode_mean": calib_errors(mean, calib[e])})  # fmt: skip
    summary = {}
    for which in ("first_frame", "episode_mean"):
        for k in ("centre_mm", "rot_deg", "rms_component"):
            v = np.array([row[which][k] for row in rows])
            summary[f"{which}_{k}_median"] = float(np.median(v)) if len(v) else None
            summary[f"{which}_{k}_mean"] = float(np.mean(v)) if len(v) else None
    return {
        "run": str(run),
        "dataset": str(dataset),
        "episodes": [int(e) for e in episodes],
        "summary": summary,
        "per_episode": rows,
    }
