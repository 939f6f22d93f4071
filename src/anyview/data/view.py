"""`anyview view`: look at a stored episode (RGB and depth side by side) or a grid of episodes."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from anyview.data.store import StoreError, open_store
from anyview.gallery import draw_axes, save_png


def depth_to_rgb(depth_mm: np.ndarray) -> np.ndarray:
    """Colour-mapped depth (near = bright), invalid pixels black; range from this frame."""
    d = depth_mm.astype(np.float32)
    valid = d > 0
    if not valid.any():
        return np.zeros((*d.shape, 3), np.uint8)
    lo, hi = np.percentile(d[valid], [1, 99])
    norm = np.clip((hi - d) / max(hi - lo, 1.0), 0, 1)
    img = cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)[..., ::-1]
    img[~valid] = 0
    return img


def episode_frames(root, episode: int, scale: int = 3) -> list[np.ndarray]:
    ends = np.asarray(root["meta/episode_ends"][:])
    if not 0 <= episode < len(ends):
        raise StoreError(f"episode {episode} out of range: the store has {len(ends)} episodes (0-{len(ends) - 1})")
    start = int(ends[episode - 1]) if episode else 0
    rgb = root["data/rgb"][start : ends[episode]]
    depth = root["data/depth"][start : ends[episode]]
    state = root["data/state"][start : ends[episode]]
    ext, intr = root["meta/extrinsics"][episode], root["meta/intrinsics"][episode]
    up = np.ones((scale, scale, 1), np.uint8)
    out = []
    for c, d, s in zip(rgb, depth, state):
        left = draw_axes(np.kron(c, up), ext, intr, s[:3].astype(np.float64), length=0.06, scale=scale)
        out.append(np.hstack([left, np.kron(depth_to_rgb(d), up)]))
    return out


def write_video(frames: list[np.ndarray], path: Path, fps: int) -> None:
    if path.suffix.lower() == ".gif":
        import imageio.v2 as imageio

        imageio.mimsave(path, frames, duration=1.0 / fps, loop=0)
        return
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    if not vw.isOpened():
        raise StoreError(f"could not open a video writer for {path}")
    for f in frames:
        vw.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    vw.release()


def view(store: str | Path, episode: int, out: str | Path, grid: int = 16) -> Path:
    root = open_store(store, check_values=False)
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".mp4", ".gif", ".png"):
        raise StoreError(f"--out must end in .mp4, .gif or .png, got {out.name}")
    out.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".png":  # first frames of `grid` episodes from `episode` on
        n = root["meta/episode_ends"].shape[0]
        eps = list(range(episode, min(n, episode + grid)))
        if not eps:
            raise StoreError(f"episode {episode} out of range: the store has {n} episodes")
        tiles = [episode_frames(root, e, scale=2)[0] for e in eps]
        cols = min(4, len(tiles))
        tiles += [np.zeros_like(tiles[0])] * (-len(tiles) % cols)
        img = np.vstack([np.hstack(tiles[r : r + cols]) for r in range(0, len(tiles), cols)])
        return save_png(out, img)
    frames = episode_frames(root, episode)
    tmp = out.with_name(f".{out.stem}.partial{out.suffix}")
    write_video(frames, tmp, int(root.attrs.get("fps", 10)))
    tmp.replace(out)
    return out
