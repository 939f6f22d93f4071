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
from anyview.sim.env import FreeViewEnv

log = logging.getLogger("anyview.generate")
GENERATOR = f"anyview {anyview.__version__} expert"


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


def _episodes(task: str, image_size: int, view_space: str, first_seed: int, workers: int) -> Iterator[tuple[int, dict | None]]:
    """(seed, episode or None) for seeds first_seed, first_seed+1, ... in order, forever."""
    if workers <= 1:
        _init_worker(task, image_size, view_space)
        seed = first_seed
        while True:
            yield _work(seed)
            seed += 1
    ctx = mp.get_context("spawn")  # fresh GL contexts; fork would share the parent's
    with ctx.Pool(workers, initializer=_init_worker, initargs=(task, image_size, view_space)) as pool:
        # A bounded window of seeds in flight, collected in seed order (Pool.imap would
        # drain an endless seed iterator into its queue).
        pending: deque = deque()
        seed = first_seed
        while True:
            while len(pending) < 2 * workers:
                pending.append(pool.apply_async(_work, (seed,)))
                seed += 1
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
    max_failures: int | None = None,
    progress: bool = True,
) -> dict:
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
    }
    probe.close()
    writer = StoreWriter.resume(out, attrs) if resume else StoreWriter.create(out, attrs)
    done = writer.n_episodes
    next_seed = seed if writer.last_seed() is None else writer.last_seed() + 1
    max_failures = max_failures if max_failures is not None else max(20, episodes)
    failed: list[int] = []
    t0 = time.time()
    if done < episodes:
        bar = tqdm(total=episodes, initial=done, unit="ep", desc=f"generate {task}", disable=not progress)
        stream = _episodes(task, image_size, view_space, next_seed, workers)
        try:
            for s, ep in stream:
                if ep is None:
                    failed.append(s)
                    log.warning("seed %d: the expert failed; skipped", s)
                    if len(failed) > max_failures:
                        raise RuntimeError(f"{len(failed)} expert failures (seeds {failed[:10]}...): is the task broken?")
                    continue
                writer.append(ep)
                done += 1
                bar.update(1)
                bar.set_postfix(seed=s, failed=len(failed))
                if done >= episodes:
                    break
        finally:
            stream.close()
            bar.close()
    return {"episodes": writer.n_episodes, "frames": writer.n_frames, "failed_seeds": failed, "wall_s": time.time() - t0}
