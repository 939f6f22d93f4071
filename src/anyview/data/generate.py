"""`anyview generate`: expert episodes from free-view cameras, written to a zarr store.

Scene seeds are tried in order from ``--seed``; the store keeps, in seed order, the first N
seeds whose expert episode succeeds. Workers only simulate; the parent commits in seed
order, so the arrays are byte-identical for any number of workers.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import time
from collections import deque
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from tqdm import tqdm

import anyview
from anyview.data.store import StoreWriter
from anyview.errors import AnyviewError
from anyview.sim.env import FreeViewEnv

log = logging.getLogger("anyview.generate")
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


def record_episode(env: FreeViewEnv, seed: int) -> dict | None:
    """The expert's episode for ``seed`` as arrays, or None if the expert failed."""
    obs, _ = env.reset(seed)
    frames: dict[str, list] = {"rgb": [], "depth": [], "state": [], "action": []}
    info = {"success": False}
    done = False
    while not done:
        action = env.expert.act(obs)
        for k in ("rgb", "depth", "state"):
            frames[k].append(obs[k])
        frames["action"].append(action.astype(np.float32))
        obs, _, term, trunc, info = env.step(action)
        done = term or trunc
    if not info["success"]:
        return None
    ep = {k: np.stack(v) for k, v in frames.items()}
    ep.update(calib=obs["calib"], extrinsics=obs["extrinsics"], intrinsics=obs["intrinsics"], seed=seed, success=True)
    return ep


_ENV: FreeViewEnv | None = None


def _init_worker(task: str, image_size: int, view_space: str) -> None:
    global _ENV
    _ENV = FreeViewEnv(task, image_size=image_size, view_space=view_space)


def _work(seed: int) -> tuple[int, dict | None]:
    return seed, record_episode(_ENV, seed)


def _episodes(
    task: str, image_size: int, view_space: str, first_seed: int, workers: int, stride: int = 1
) -> Iterator[tuple[int, dict | None]]:
    """(seed, episode or None) for seeds first_seed, first_seed+stride, ... in order, forever."""
    if workers <= 1:
        _init_worker(task, image_size, view_space)
        seed = first_seed
        while True:
            yield _work(seed)
            seed += stride
    ctx = mp.get_context("spawn")  # fresh GL contexts; fork would share the parent's
    with ctx.Pool(workers, initializer=_init_worker, initargs=(task, image_size, view_space)) as pool:
        # A bounded window of seeds in flight, collected in seed order (Pool.imap would
        # drain an endless seed iterator into its queue).
        pending: deque = deque()
        seed = first_seed
        while True:
            while len(pending) < 2 * workers:
                pending.append(pool.apply_async(_work, (seed,)))
                seed += stride
            yield pending.popleft().get()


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
) -> dict:
    """Write the first ``episodes`` successful expert episodes from ``seed`` on to ``out``.

    With ``shard=(i, n)`` only the seeds ``seed + i + k*n`` are tried and the shard stores
    ``ceil(episodes/n) + 1`` of them; :func:`anyview.data.merge.merge` turns the n shards into
    exactly the store an unsharded run would have written.
    """
    index, count = shard
    if not 0 <= index < count:
        raise AnyviewError(f"--shard {index}/{count}: the index must be in 0..{count - 1}")
    if count > 1:
        episodes = -(-episodes // count) + 1
    # Build one env here first: bad task / view-space names fail before anything is written.
    probe = FreeViewEnv(task, image_size=image_size, view_space=view_space, images=False)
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
    probe.close()
    writer = StoreWriter.resume(out, attrs) if resume else StoreWriter.create(out, attrs)
    done = writer.n_episodes
    next_seed = seed + index if writer.last_seed() is None else writer.last_seed() + count
    max_failures = max_failures if max_failures is not None else max(20, episodes)
    failed: list[int] = []
    t0 = time.time()
    if done < episodes:
        bar = tqdm(total=episodes, initial=done, unit="ep", desc=f"generate {task}", disable=not progress)
        stream = _episodes(task, image_size, view_space, next_seed, workers, stride=count)
        try:
            for s, ep in stream:
                if ep is None:
                    failed.append(s)
                    log.warning("seed %d: the expert failed; skipped", s)
                    if len(failed) > max_failures:
                        raise RuntimeError(f"{len(failed)} expert failures (seeds {failed[:10]}...): is the task broken?")
                    continue
                writer.append(ep)
                writer.root.attrs["last_tried_seed"] = s  # merge: every seed of this shard up to here was tried
                done += 1
                bar.update(1)
                bar.set_postfix(seed=s, failed=len(failed))
                if done >= episodes:
                    break
        finally:
            stream.close()
            bar.close()
    return {"episodes": writer.n_episodes, "frames": writer.n_frames, "failed_seeds": failed, "wall_s": time.time() - t0}
