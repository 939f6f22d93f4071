"""Rollout pictures: the policy's predicted end-effector path drawn into what the camera saw.

The predicted chunk is in the robot base frame; projecting it through the episode's true
calibration (as the paper's Figures 5 and 7 do) shows at a glance whether the policy plans
towards the object. Frames are upscaled so 64-px observations are watchable.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from anyview import geometry as geo
from anyview.gallery import save_png

GREEN, RED, WHITE = (40, 200, 60), (220, 40, 40), (255, 255, 255)


def _scale_for(width: int) -> int:
    return max(1, 256 // width)


def to_pixels(points: np.ndarray, extrinsics, intrinsics, scale: int) -> tuple[np.ndarray, np.ndarray]:
    """Base-frame points [N,3] as pixel centres [N,2] (int) of the frame upscaled by ``scale``,
    and whether each lies in front of the camera [N]."""
    uv, z = geo.project_base_points(np.asarray(points, np.float64)[:, :3], extrinsics, intrinsics)
    return np.rint((uv + 0.5) * scale - 0.5).astype(int), z > 0


def draw_plan(rgb: np.ndarray, plan: np.ndarray | None, extrinsics, intrinsics, scale: int) -> np.ndarray:
    """The frame upscaled by ``scale`` with the plan's positions as a yellow-to-magenta path."""
    img = np.ascontiguousarray(np.kron(rgb, np.ones((scale, scale, 1), np.uint8)))
    if plan is None or len(plan) == 0:
        return img
    p, ok = to_pixels(plan, extrinsics, intrinsics, scale)
    n = len(plan)
    for k in range(n):
        if not ok[k]:
            continue
        s = k / max(1, n - 1)
        colour = (255, int(230 * (1 - s)), int(255 * s))  # yellow (next step) to magenta (last)
        if k + 1 < n and ok[k + 1]:
            cv2.line(img, tuple(p[k]), tuple(p[k + 1]), colour, max(1, scale // 2), cv2.LINE_AA)
        cv2.circle(img, tuple(p[k]), max(2, scale // 2 + 1), colour, -1, cv2.LINE_AA)
    return img


def annotate(img: np.ndarray, text: str, colour=WHITE) -> np.ndarray:
    cv2.putText(img, text, (4, 14), cv2.FONT_HERSHEY_PLAIN, 0.9, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, (4, 14), cv2.FONT_HERSHEY_PLAIN, 0.9, colour, 1, cv2.LINE_AA)
    return img


def episode_video_frames(frames: list[dict], row: dict) -> list[np.ndarray]:
    scale = _scale_for(frames[0]["rgb"].shape[1])
    verdict = "success" if row["success"] else ("failure" if row["failure"] else "time out")
    out = []
    for t, f in enumerate(frames):
        img = draw_plan(f["rgb"], f["plan"], f["extrinsics"], f["intrinsics"], scale)
        last = t == len(frames) - 1
        annotate(img, f"ep {row['episode']} seed {row['seed']} t={t}" + (f" {verdict}" if last else ""),
                 (GREEN if row["success"] else RED) if last else WHITE)  # fmt: skip
        out.append(img)
    return out


def write_episode_video(frames: list[dict], row: dict, path: Path, fps: int = 10) -> Path:
    from anyview.data.view import write_video

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    imgs = episode_video_frames(frames, row)
    write_video(imgs + [imgs[-1]] * (fps // 2), tmp, fps)  # hold the verdict frame a moment
    tmp.replace(path)
    return path


def contact_sheet(episodes: list[tuple[list[dict], dict]], path: Path, per_row: int = 5) -> Path:
    """One row per recorded episode: ``per_row`` frames evenly spaced in time, plan drawn,
    framed green (success) or red."""
    rows = []
    for frames, row in episodes:
        scale = _scale_for(frames[0]["rgb"].shape[1])
        idx = np.linspace(0, len(frames) - 1, per_row).round().astype(int)
        tiles = []
        for j, t in enumerate(idx):
            f = frames[t]
            img = draw_plan(f["rgb"], f["plan"], f["extrinsics"], f["intrinsics"], scale)
            annotate(img, (f"ep {row['episode']} " if j == 0 else "") + f"t={t}")
            tiles.append(np.pad(img, ((3, 3), (3, 3), (0, 0)), constant_values=0))
        strip = np.hstack(tiles)
        colour = np.array(GREEN if row["success"] else RED, np.uint8)
        framed = np.empty((strip.shape[0] + 8, strip.shape[1] + 8, 3), np.uint8)
        framed[:] = colour
        framed[4:-4, 4:-4] = strip
        rows.append(framed)
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    return save_png(path, np.vstack(rows))
