"""Viewpoint galleries: first frames of many episodes in one picture, calibration drawn in."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from anyview import geometry as geo


def draw_axes(rgb: np.ndarray, extrinsics: np.ndarray, intrinsics: np.ndarray, origin: np.ndarray, length: float = 0.1, scale: int = 1) -> np.ndarray:
    """Draw base-frame x/y/z axes (red/green/blue) at ``origin`` through the calibration.

    If the calibration is right, the axes sit on the gripper and point along the table's
    edges and up: a check a person can do at a glance.
    """
    img = np.ascontiguousarray(rgb)
    pts = origin + np.vstack([np.zeros(3), np.eye(3) * length])
    uv, z = geo.project_base_points(pts, extrinsics, intrinsics)
    if np.any(z <= 0):
        return img
    # Pixel centres sit at integer coordinates; an upscaled image's centres at k*scale + (scale-1)/2.
    p = np.rint((uv + 0.5) * scale - 0.5).astype(int)
    for k, color in enumerate([(255, 0, 0), (0, 200, 0), (0, 0, 255)]):
        cv2.line(img, tuple(p[0]), tuple(p[k + 1]), color, max(1, scale // 2), cv2.LINE_AA)
    return img


def gallery(env, seeds: list[int], cols: int = 4, scale: int = 2, axes: bool = True, progress: bool = True, label: str = "seed") -> np.ndarray:
    """A grid of the first frames of ``seeds`` in ``env`` (a FreeViewEnv); tiles are
    captioned ``{label} {seed}``."""
    tiles = []
    for seed in tqdm(seeds, desc=f"gallery {env.task.name}", unit="view", disable=not progress):
        obs, _ = env.reset(seed)
        img = np.kron(obs["rgb"], np.ones((scale, scale, 1), dtype=np.uint8))
        if axes:
            img = draw_axes(img, obs["extrinsics"], obs["intrinsics"], obs["state"][:3].astype(np.float64), scale=scale)
        cv2.putText(img, f"{label} {seed}", (3, 12), cv2.FONT_HERSHEY_PLAIN, 0.8, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(img)
    rows = -(-len(tiles) // cols)
    blank = np.zeros_like(tiles[0])
    tiles += [blank] * (rows * cols - len(tiles))
    pad = lambda t: np.pad(t, ((1, 1), (1, 1), (0, 0)), constant_values=255)
    return np.vstack([np.hstack([pad(t) for t in tiles[r * cols : (r + 1) * cols]]) for r in range(rows)])


def save_png(path: str | Path, img: np.ndarray) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.png")
    if not cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")
    tmp.replace(path)  # a half-written picture never replaces a good one
    return path
