"""Merge the shards of a generation (`anyview generate --shard i/N`) into one store.

Shard i tried the seeds first_seed + i + k*N in order. Below the smallest seed any shard has
not reached yet, every seed was tried by exactly one shard, so the successful episodes there,
in seed order, are exactly what an unsharded run writes: the merge keeps the first
``episodes`` of them and writes them in that order (byte-identical stores).
"""

from __future__ import annotations

from pathlib import Path

from tqdm import tqdm

from anyview.data.store import (
    CANONICAL_CAMERA,
    CANONICAL_DATA,
    DATA,
    JOINTS,
    META,
    OBJECT_STATE,
    StoreError,
    StoreWriter,
    has_canonical,
    joints_dim,
    object_state_dim,
    open_store,
)


def _one_width(roots, width_of, array: str, why: str) -> int | None:
    """The one width of an optional per-frame array over all shards (None: none has it); shards
    that disagree are refused, naming ``why``."""
    widths = {width_of(r) for r in roots}
    if len(widths) > 1:
        shown = sorted("none" if w is None else str(w) for w in widths)
        raise StoreError(f"shards disagree on {array} (widths {shown}): {why}; regenerate those shards")
    return widths.pop()


def merge(shards: list[str | Path], out: str | Path, episodes: int, progress: bool = True) -> dict:
    roots = [open_store(p) for p in shards]
    attrs = [dict(r.attrs) for r in roots]
    n = attrs[0].get("shard", [0, 1])[1]
    for key in ("task", "image_size", "view_space", "first_seed", "generator"):
        vals = {str(a.get(key)) for a in attrs}
        if len(vals) > 1:
            raise StoreError(f"shards disagree on {key}: {sorted(vals)}")
    canonical = {has_canonical(r) for r in roots}
    if len(canonical) > 1:
        raise StoreError("shards disagree on canonical_view: some were generated with --canonical-view, some without")
    camera = tuple(roots[0][f"meta/{k}"][...] for k in CANONICAL_CAMERA) if canonical == {True} else None
    # The privileged object poses and the robot's joint positions: all shards or none, of one width.
    k_obj = _one_width(roots, object_state_dim, "data/object_state", "some were resumed from stores made before it was recorded")
    j_dim = _one_width(roots, joints_dim, "data/joints",
                       "some were resumed from schema version 1 stores, made before joints were recorded")  # fmt: skip
    got = sorted(a.get("shard", [0, 1])[0] for a in attrs)
    if got != list(range(n)) or any(a.get("shard", [0, 1])[1] != n for a in attrs):
        raise StoreError(f"need shards 0..{n - 1} of {n} exactly once, got indices {got}")
    frontier = min(int(a.get("last_tried_seed", -1)) for a in attrs)
    index = []  # (seed, shard, episode)
    for k, r in enumerate(roots):
        for e, s in enumerate(r["meta/seed"][:]):
            if s <= frontier:
                index.append((int(s), k, e))
    index.sort()
    if len(index) < episodes:
        raise StoreError(f"the shards hold {len(index)} episodes below seed {frontier + 1}, fewer than {episodes}: generate more per shard")
    merged = {k: v for k, v in attrs[0].items() if k not in ("shard", "last_tried_seed")}
    merged["shard"] = [0, 1]
    merged.pop("schema_version", None)  # the writer's own (a version 1 shard merges into a store without joints)
    writer = StoreWriter.create(out, merged, canonical=camera, object_state_dim=k_obj, joints_dim=j_dim)
    for seed, k, e in tqdm(index[:episodes], desc="merge", unit="ep", disable=not progress):
        r = roots[k]
        ends = r["meta/episode_ends"]
        a, b = (int(ends[e - 1]) if e else 0), int(ends[e])
        ep = {name: r[f"data/{name}"][a:b] for name in DATA}
        ep.update({name: r[f"meta/{name}"][e] for name in META})
        if camera is not None:  # the writer checks every shard's camera against the first's
            ep.update({name: r[f"data/{name}"][a:b] for name in CANONICAL_DATA})
            ep.update({name: r[f"meta/{name}"][...] for name in CANONICAL_CAMERA})
        if k_obj is not None:
            ep[OBJECT_STATE] = r[f"data/{OBJECT_STATE}"][a:b]
        if j_dim is not None:
            ep[JOINTS] = r[f"data/{JOINTS}"][a:b]
        writer.append(ep)
    writer.root.attrs["last_tried_seed"] = index[episodes - 1][0]
    return {"episodes": writer.n_episodes, "frames": writer.n_frames, "frontier_seed": frontier}
