"""How well a view space frames a task: key points in frame over whole expert episodes, and
how many pixels the task objects cover; and which fovy scale frames the task tightest.

    python benchmarks/framing.py --task pick_cube --view-space default --episodes 30
    python benchmarks/framing.py --task all --scales 1,0.8,0.7,0.6 --out framing.json

The expert runs each episode (seeds from 1000) once, recording the task's key points
(gripper and objects) at every step; the key points do not depend on the camera, so every
candidate view space (the named one with its fovy range scaled by each of ``--scales``) is
scored by projecting them through the camera each seed draws from it — the same camera
`FreeViewEnv.reset(seed)` would draw. Reported per candidate: the share of episodes whose key
points stay inside the image (1 px margin) at every step, and the median size in pixels of a
4 cm object at the first frame.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np

from anyview import geometry as geo
from anyview.sim.env import FreeViewEnv, episode_camera


def keypoint_track(env: FreeViewEnv, seed: int) -> tuple[np.ndarray, list[str]]:
    """The task's key points [T, K, 3] at every step of the expert's episode ``seed`` (its first
    and last state included), and their names."""
    obs, _ = env.reset(seed)
    track, done = [], False
    while True:
        kps = env.task.key_points(env.scene)
        track.append([kp.position for kp in kps.values()])
        if done:
            break
        obs, _, term, trunc, _ = env.step(env.expert.act(obs))
        done = term or trunc
    return np.asarray(track), list(kps)


def keypoint_tracks(task: str, episodes: int, first_seed: int = 1000) -> list[tuple[int, np.ndarray, list[str]]]:
    """(seed, key points [T, K, 3] over the expert's episode, key-point names) per episode."""
    env = FreeViewEnv(task, image_size=64, images=False)
    try:
        return [(seed, *keypoint_track(env, seed)) for seed in range(first_seed, first_seed + episodes)]
    finally:
        env.close()


def in_frame(track: np.ndarray, cam) -> tuple[bool, np.ndarray]:
    """Whether every key point of ``track`` [T, K, 3] stays in front of ``cam`` and inside its
    image with 1 px to spare, at every step; and the points' depths [T*K]."""
    uv, z = geo.project_base_points(track.reshape(-1, 3), cam.extrinsics, cam.intrinsics)
    lo, hi = 1, np.array([cam.width, cam.height]) - 2
    return bool(np.all(z > 0) and np.all((uv >= lo) & (uv <= hi))), z


def score(view_space, tracks, image_size: int = 64) -> dict:
    inside, px = [], []
    for seed, track, names in tracks:
        cam = episode_camera(view_space, seed, image_size, image_size)
        ok, z = in_frame(track, cam)
        inside.append(ok)
        obj = [i for i, n in enumerate(names) if n != "gripper"]
        z0 = z.reshape(len(track), -1)[0, obj]
        px.append(float(np.median(0.04 * cam.intrinsics[0] / z0)))
    return {"in_frame_whole_episode": float(np.mean(inside)), "object_px_4cm_median": float(np.median(px))}


def framing(task: str, view_space: str, episodes: int, scales=(1.0,), image_size: int = 64) -> list[dict]:
    from anyview.sim.tasks import make_task

    vs = make_task(task).spaces()[view_space]
    tracks = keypoint_tracks(task, episodes)
    rows = []
    for s in scales:
        cand = replace(vs, fovy=(vs.fovy[0] * s, vs.fovy[1] * s))
        rows.append({"task": task, "view_space": view_space, "fovy_scale": s, "fovy": list(cand.fovy), "episodes": episodes,
                     "image_size": image_size, **score(cand, tracks, image_size)})  # fmt: skip
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="pick_cube", help="task name, or 'all'")
    ap.add_argument("--view-space", default="default", help="view space to measure (default: default)")
    ap.add_argument("--episodes", type=int, default=30, help="expert episodes per task, seeds from 1000 (default: 30)")
    ap.add_argument("--scales", default="1", help="comma-separated factors applied to the fovy range (default: 1)")
    ap.add_argument("--image-size", type=int, default=64, help="image side in pixels (default: 64)")
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    a = ap.parse_args()
    from anyview.sim.tasks import task_names

    tasks = task_names() if a.task == "all" else [a.task]
    scales = [float(s) for s in a.scales.split(",")]
    rows = []
    for t in tasks:
        for r in framing(t, a.view_space, a.episodes, scales, a.image_size):
            print(json.dumps(r), flush=True)
            rows.append(r)
    if a.out:
        with open(a.out, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
