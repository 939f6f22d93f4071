"""`anyview generate`: expert episodes from free-view cameras, written to a zarr store.

Scene seeds are tried in order from ``--seed``; the store keeps, in seed order, the first N
seeds whose expert episode succeeds. Workers only simulate; the parent commits in seed
order, so the arrays are byte-identical for any number of workers.

With ``canonical_view=True`` (``--canonical-view``) every frame is also rendered from one fixed
camera per task, :func:`canonical_camera`, the alignment target of the STN baselines (paper
appendix A.5). It is rendered after the free-view frame with the scene's one camera moved there
and back, so the free-view arrays are bit-identical to those of a run without it.

Every frame also records the task objects' simulator poses, ``data/object_state`` [N, K]
(:meth:`anyview.sim.tasks.base.Task.object_state`; privileged and sim-only, read only by policies
trained with ``policy.privileged=true``). ``--resume`` of a store made before it was recorded
goes on without it, so no store mixes the two. Likewise ``data/joints`` [N, 9], the robot's joint
positions (7 arm angles and 2 finger joints), which markerless self-calibration reads.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Iterator
from pathlib import Path

import mujoco
import numpy as np
from tqdm import tqdm

import anyview
from anyview import geometry as geo
from anyview.data.store import StoreWriter
from anyview.errors import AnyviewError
from anyview.sim.camera import Camera
from anyview.sim.env import FreeViewEnv
from anyview.worker_processes import worker_pool

log = logging.getLogger("anyview.generate")
JOINTS_DIM = 9  # data/joints: the Panda's 7 arm angles and 2 finger joints (Scene.joint_positions)
GENERATOR = f"anyview {anyview.__version__} expert"

# Episodes per task in the paper's simulated free-view set (appendix A.1; 5,185 in all).
PAPER_COUNTS = {
    "pick_cube": 588,
    "pull_drawer": 752,
    "classify_fruits": 984,
    "push_stick": 675,
    "arrange_bottle": 526,
    "plan_path": 544,
    "strike_ball": 532,
    "insert_stick": 584,
}


def canonical_camera(env: FreeViewEnv) -> Camera:
    """The task's canonical camera: the one camera of its ``fixed`` view space
    (:func:`anyview.sim.camera.fixed_view`: the centre of the ``default`` box, looking at its
    target without jitter, the middle of its fovy range).

    It depends on the task and the image size only (not on ``--view-space`` or any seed), so
    every episode of every store of a task at one image size shares it.
    """
    vs = env.view_spaces["fixed"]
    return Camera(
        position=vs.boxes[0].center, target=np.asarray(vs.target, dtype=np.float64),
        fovy=float(vs.fovy[0]), width=env.width, height=env.height,
    )  # fmt: skip


def _set_camera(env: FreeViewEnv, cam: Camera) -> None:
    s = env.scene
    s.set_camera(cam.base_from_cam, cam.fovy)
    # Camera poses in data come from the model's; recompute only them (no physics touched).
    mujoco.mj_camlight(s.model, s.data)


def render_canonical(env: FreeViewEnv, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """rgb uint8 [H,W,3] and depth uint16 mm [H,W] of the current state seen from ``cam``;
    the env's free-view camera is restored afterwards."""
    _set_camera(env, cam)
    try:
        rgb, depth_m = env.renderer.render(env.scene.data, env.scene.camera_id)
    finally:
        _set_camera(env, env.camera)
    return rgb, geo.depth_to_mm(depth_m)


def record_episode(env: FreeViewEnv, seed: int, canonical: Camera | None = None) -> dict | None:
    """The expert's episode for ``seed`` as arrays, or None if the expert failed. With a
    ``canonical`` camera every frame is also rendered from it (``canonical_rgb``/``_depth``).
    ``object_state`` [n, K] holds the task objects' poses of every frame, ``joints`` [n, 9] the
    robot's joint positions (7 arm angles, 2 finger joints)."""
    obs, _ = env.reset(seed)
    frames: dict[str, list] = {"rgb": [], "depth": [], "state": [], "action": [], "object_state": [], "joints": []}
    if canonical is not None:
        frames.update(canonical_rgb=[], canonical_depth=[])
    info = {"success": False}
    done = False
    while not done:
        action = env.expert.act(obs)
        for k in ("rgb", "depth", "state", "object_state", "joints"):
            frames[k].append(obs[k])
        if canonical is not None:
            rgb, depth = render_canonical(env, canonical)
            frames["canonical_rgb"].append(rgb)
            frames["canonical_depth"].append(depth)
        frames["action"].append(action.astype(np.float32))
        obs, _, term, trunc, info = env.step(action)
        done = term or trunc
    if not info["success"]:
        return None
    ep = {k: np.stack(v) for k, v in frames.items()}
    ep.update(calib=obs["calib"], extrinsics=obs["extrinsics"], intrinsics=obs["intrinsics"], seed=seed, success=True)
    if canonical is not None:
        ep.update(
            canonical_extrinsics=canonical.extrinsics.astype(np.float32),
            canonical_intrinsics=canonical.intrinsics.astype(np.float32),
        )
    return ep


_ENV: FreeViewEnv | None = None
_CANONICAL: Camera | None = None


def _init_worker(task: str, image_size: int, view_space: str, canonical_view: bool = False) -> None:
    global _ENV, _CANONICAL
    _ENV = FreeViewEnv(task, image_size=image_size, view_space=view_space)
    _CANONICAL = canonical_camera(_ENV) if canonical_view else None


def _work(seed: int) -> tuple[int, dict | None]:
    return seed, record_episode(_ENV, seed, canonical=_CANONICAL)


def _episodes(
    task: str, image_size: int, view_space: str, first_seed: int, workers: int, stride: int = 1,
    canonical_view: bool = False,
) -> Iterator[tuple[int, dict | None]]:
    """(seed, episode or None) for seeds first_seed, first_seed+stride, ... in order, forever."""
    init = (task, image_size, view_space, canonical_view)
    if workers <= 1:
        _init_worker(*init)
        seed = first_seed
        while True:
            yield _work(seed)
            seed += stride
    # Fresh GL contexts (fork would share the parent's), without importing in each: anyview.worker_processes.
    with worker_pool(["anyview.data.generate"], workers, _init_worker, init) as pool:
        # A bounded window of seeds in flight, collected in seed order (Pool.imap would
        # drain an endless seed iterator into its queue).
        pending: deque = deque()
        seed = first_seed
        while True:
            while len(pending) < 2 * workers:
                pending.append(pool.apply_async(_work, (seed,)))
                seed += stride
            yield pending.popleft().get()


def progress_note(seed: int, failed: int) -> str:
    """The progress bar's note: integers as integers (tqdm's own postfix writes 5000000 as 5e+6)."""
    return f"seed={int(seed)}, failed={int(failed)}"


def generate(
    task: str,
    episodes: int,
    out: str | Path,
    image_size: int = 64,
    workers: int = 2,
    seed: int = 0,
    view_space: str = "default",
    resume: bool = False,
    shard: tuple[int, int] = (0, 1),
    max_failures: int | None = None,
    progress: bool = True,
    canonical_view: bool = False,
) -> dict:
    """Write the first ``episodes`` successful expert episodes from ``seed`` on to ``out``.

    With ``shard=(i, n)`` only the seeds ``seed + i + k*n`` are tried and the shard stores
    ``ceil(episodes/n) + 1`` of them; :func:`anyview.data.merge.merge` turns the n shards into
    exactly the store an unsharded run would have written. ``canonical_view`` also records
    every frame from the task's :func:`canonical_camera` (data/canonical_rgb, _depth).
    """
    index, count = shard
    if not 0 <= index < count:
        raise AnyviewError(f"--shard {index}/{count}: the index must be in 0..{count - 1}")
    if count > 1:
        episodes = -(-episodes // count) + 1
    # Build one env here first: bad task / view-space names fail before anything is written.
    probe = FreeViewEnv(task, image_size=image_size, view_space=view_space, images=False)
    # The width of data/object_state: fixed per task, read off one reset scene.
    k_obj = len(probe.reset(seed + index)[0]["object_state"]) or None
    attrs = {
        "task": task,
        "fps": probe.fps,
        "image_size": [image_size, image_size],
        "view_space": view_space,
        "robot": "Panda (robosuite 1.5, OSC_POSE absolute, base frame)",
        "generator": GENERATOR,
        "first_seed": seed,
        "max_steps": probe.max_steps,
        "shard": [index, count],
    }
    if k_obj is not None:
        attrs["object_state_dim"] = k_obj
    canonical = None
    if canonical_view:
        cam = canonical_camera(probe)
        canonical = (cam.extrinsics.astype(np.float32), cam.intrinsics.astype(np.float32))
        attrs["canonical_view"] = True
    probe.close()
    if resume:
        writer = StoreWriter.resume(out, attrs)
        if k_obj is not None and writer.object_state_dim is None:
            log.warning(
                "%s was made before stores recorded data/object_state: resuming without it "
                "(policy.privileged needs a store generated by this anyview)", out
            )
        if writer.joints_dim is None:
            log.warning(
                "%s was made before stores recorded data/joints (schema version 1): resuming without it "
                "(markerless calibration needs a store generated by this anyview)", out
            )
    else:
        writer = StoreWriter.create(out, attrs, canonical=canonical, object_state_dim=k_obj, joints_dim=JOINTS_DIM)
    keep_object_state = writer.object_state_dim is not None
    keep_joints = writer.joints_dim is not None
    done = writer.n_episodes
    next_seed = seed + index if writer.last_seed() is None else writer.last_seed() + count
    max_failures = max_failures if max_failures is not None else max(20, episodes)
    failed: list[int] = []
    t0 = time.time()
    if done < episodes:
        bar = tqdm(total=episodes, initial=done, unit="ep", desc=f"generate {task}", disable=not progress)
        stream = _episodes(task, image_size, view_space, next_seed, workers, stride=count, canonical_view=canonical_view)
        try:
            for s, ep in stream:
                if ep is None:
                    failed.append(s)
                    log.warning("seed %d: the expert failed; skipped", s)
                    if len(failed) > max_failures:
                        raise RuntimeError(f"{len(failed)} expert failures (seeds {failed[:10]}...): is the task broken?")
                    continue
                if not keep_object_state:
                    ep.pop("object_state", None)
                if not keep_joints:
                    ep.pop("joints", None)
                writer.append(ep)
                writer.root.attrs["last_tried_seed"] = s  # merge: every seed of this shard up to here was tried
                done += 1
                bar.update(1)
                bar.set_postfix_str(progress_note(s, len(failed)))
                if done >= episodes:
                    break
        finally:
            stream.close()
            bar.close()
    return {"episodes": writer.n_episodes, "frames": writer.n_frames, "failed_seeds": failed, "wall_s": time.time() - t0}
