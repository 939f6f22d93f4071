"""The free-view dataset on disk: a zarr store in diffusion_policy's ReplayBuffer layout (SPEC §4).

    <name>.zarr/data/{rgb,depth,state,action}      one row per frame
    <name>.zarr/meta/episode_ends                   cumulative frame count per episode
    <name>.zarr/meta/{calib,extrinsics,intrinsics,seed,success}   one row per episode

Stores made with ``anyview generate --canonical-view`` also hold, beside every frame, an RGB-D
render from one fixed canonical camera (the STN baselines' alignment target, SPEC §7):

    <name>.zarr/data/{canonical_rgb,canonical_depth}            one row per frame
    <name>.zarr/meta/{canonical_extrinsics,canonical_intrinsics}  [4,4] and [4]: one camera per store

and the attribute ``canonical_view: true``. The SPEC §4 arrays are the same with or without them.

Episodes are appended with ``episode_ends`` written last. zarr's local store writes every
chunk and metadata file atomically (temporary file + rename), so a run killed at any point
leaves whole committed episodes plus, at most, a tail of rows past the last committed
``episode_end``: :func:`committed_episodes` finds where that tail starts, opening a store
with one refuses with a pointer to ``--resume``, and :meth:`StoreWriter.open` with
``resume=True`` cuts it off.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numcodecs
import numpy as np
import zarr

from anyview.errors import AnyviewError

SCHEMA_VERSION = 1
FRAME_CHUNK = 64  # frames per chunk of the image arrays: ~a few episodes, cheap to append


class StoreError(AnyviewError):
    """A store that is missing, corrupt, incomplete or of another schema."""


@dataclass(frozen=True)
class Spec:
    dtype: str
    tail: tuple  # shape after the leading axis; "H"/"W" stand for the image size


DATA = {
    "rgb": Spec("uint8", ("H", "W", 3)),
    "depth": Spec("uint16", ("H", "W")),
    "state": Spec("float32", (9,)),
    "action": Spec("float32", (9,)),
}
# The optional canonical view: per-frame images and the one camera they were rendered from.
CANONICAL_DATA = {
    "canonical_rgb": Spec("uint8", ("H", "W", 3)),
    "canonical_depth": Spec("uint16", ("H", "W")),
}
CANONICAL_CAMERA = {
    "canonical_extrinsics": Spec("float32", (4, 4)),
    "canonical_intrinsics": Spec("float32", (4,)),
}
META = {
    "calib": Spec("float32", (7,)),
    "extrinsics": Spec("float32", (4, 4)),
    "intrinsics": Spec("float32", (4,)),
    "seed": Spec("int64", ()),
    "success": Spec("bool", ()),
}


def has_canonical(root: zarr.Group) -> bool:
    """Whether the store holds canonical-view frames (any of their arrays, or the attribute)."""
    return bool(root.attrs.get("canonical_view")) or any(
        f"data/{k}" in root for k in CANONICAL_DATA
    ) or any(f"meta/{k}" in root for k in CANONICAL_CAMERA)


def _frame_arrays(root: zarr.Group) -> list[str]:
    names = list(DATA)
    if all(f"data/{k}" in root for k in CANONICAL_DATA):
        names += list(CANONICAL_DATA)
    return names


def _shape(spec: Spec, h: int, w: int) -> tuple:
    return tuple(h if d == "H" else w if d == "W" else d for d in spec.tail)


def _compressor():
    return numcodecs.Blosc(cname="zstd", clevel=3, shuffle=numcodecs.Blosc.BITSHUFFLE)


def committed_episodes(root: zarr.Group) -> int:
    """How many episodes are wholly written: the longest prefix of ``episode_ends`` that
    increases strictly and that every array is long enough to hold."""
    ends = np.asarray(root["meta/episode_ends"][:], dtype=np.int64)
    n_frames = min(root[f"data/{k}"].shape[0] for k in _frame_arrays(root))
    n_meta = min(root[f"meta/{k}"].shape[0] for k in META)
    k, prev = 0, 0
    while k < len(ends) and k < n_meta and prev < ends[k] <= n_frames:
        prev = ends[k]
        k += 1
    return k


def _require(cond: bool, path, msg: str) -> None:
    if not cond:
        raise StoreError(f"{path}: {msg}")


def open_store(path: str | Path, check_values: bool = True) -> zarr.Group:
    """Open a store for reading and validate it; any problem raises one clear StoreError."""
    path = Path(path)
    _require(path.exists(), path, "no such dataset")
    try:
        root = zarr.open_group(str(path), mode="r")
    except Exception as e:  # noqa: BLE001 (zarr raises many kinds)
        raise StoreError(f"{path}: not a zarr store ({type(e).__name__}: {e})") from None
    attrs = dict(root.attrs)
    version = attrs.get("schema_version")
    _require(version is not None, path, "not an anyview dataset (no schema_version attribute)")
    _require(version == SCHEMA_VERSION, path, f"schema version {version}, this anyview reads version {SCHEMA_VERSION}")
    h, w = attrs.get("image_size", (None, None))
    for group, specs in (("data", DATA), ("meta", META)):
        for name, spec in specs.items():
            key = f"{group}/{name}"
            _require(key in root, path, f"array {key} is missing")
            a = root[key]
            _require(str(a.dtype) == spec.dtype, path, f"array {key} has dtype {a.dtype}, expected {spec.dtype}")
            _require(tuple(a.shape[1:]) == _shape(spec, h, w), path, f"array {key} has shape {a.shape}, expected (N, {', '.join(map(str, _shape(spec, h, w)))})")
    _require("meta/episode_ends" in root, path, "array meta/episode_ends is missing")
    canonical = has_canonical(root)
    if canonical:
        for name, spec in CANONICAL_DATA.items():
            key = f"data/{name}"
            _require(key in root, path, f"array {key} is missing (the store has other canonical-view arrays)")
            a = root[key]
            _require(str(a.dtype) == spec.dtype, path, f"array {key} has dtype {a.dtype}, expected {spec.dtype}")
            _require(tuple(a.shape[1:]) == _shape(spec, h, w), path, f"array {key} has shape {a.shape}, expected (N, {', '.join(map(str, _shape(spec, h, w)))})")
        for name, spec in CANONICAL_CAMERA.items():
            key = f"meta/{name}"
            _require(key in root, path, f"array {key} is missing (the store has other canonical-view arrays)")
            a = root[key]
            _require(str(a.dtype) == spec.dtype, path, f"array {key} has dtype {a.dtype}, expected {spec.dtype}")
            _require(tuple(a.shape) == spec.tail, path, f"array {key} has shape {a.shape}, expected {spec.tail}")
    ends = np.asarray(root["meta/episode_ends"][:])
    k = committed_episodes(root)
    n_frames = root["data/state"].shape[0]
    if k < len(ends) or (k and ends[k - 1] != n_frames) or (not k and n_frames) or root["meta/seed"].shape[0] != k:
        raise StoreError(
            f"{path}: incomplete — {k} whole episodes, then an interrupted write "
            "(rerun the same `anyview generate` command with --resume to finish it)"
        )
    if canonical:
        for name in CANONICAL_DATA:
            n = root[f"data/{name}"].shape[0]
            _require(n == n_frames, path, f"array data/{name} has {n} rows, data/state has {n_frames}")
    _require(bool(np.all(np.diff(ends) > 0)) and (k == 0 or ends[0] > 0), path, "array meta/episode_ends is not strictly increasing")
    if check_values:
        keys = ["data/state", "data/action", "meta/calib", "meta/extrinsics", "meta/intrinsics"]
        keys += [f"meta/{k}" for k in CANONICAL_CAMERA] if canonical else []
        for key in keys:
            v = root[key][:]
            _require(bool(np.all(np.isfinite(v))), path, f"array {key} contains NaN or inf")
    return root


def store_summary(root: zarr.Group) -> dict:
    attrs = dict(root.attrs)
    ends = np.asarray(root["meta/episode_ends"][:])
    lengths = np.diff(np.concatenate([[0], ends]))
    seeds = np.asarray(root["meta/seed"][:])
    return {
        "task": attrs.get("task"),
        "episodes": len(ends),
        "frames": int(ends[-1]) if len(ends) else 0,
        "episode_length": {"mean": float(lengths.mean()) if len(ends) else 0.0, "min": int(lengths.min()) if len(ends) else 0, "max": int(lengths.max()) if len(ends) else 0},
        "image_size": attrs.get("image_size"),
        "view_space": attrs.get("view_space"),
        "fps": attrs.get("fps"),
        "success_rate": float(np.mean(root["meta/success"][:])) if len(ends) else 0.0,
        "seeds": [int(seeds.min()), int(seeds.max())] if len(seeds) else [],
        "shapes": {f"{g}/{k}": list(root[f"{g}/{k}"].shape) for g, specs in _groups(root) for k in specs},
        "canonical_view": has_canonical(root),
        "schema_version": attrs.get("schema_version"),
        "generator": attrs.get("generator"),
    }


def _groups(root: zarr.Group) -> list[tuple[str, dict]]:
    groups = [("data", DATA), ("meta", META)]
    if has_canonical(root):
        groups += [("data", CANONICAL_DATA), ("meta", CANONICAL_CAMERA)]
    return groups


class StoreWriter:
    """Appends whole episodes to a store, ``episode_ends`` last (the commit)."""

    def __init__(self, root: zarr.Group):
        self.root = root

    @classmethod
    def create(cls, path: str | Path, attrs: dict, canonical: tuple[np.ndarray, np.ndarray] | None = None) -> StoreWriter:
        """A new, empty store. ``canonical=(extrinsics [4,4], intrinsics [4])``: it also holds
        canonical-view frames from that one camera (every episode appended must carry them)."""
        path = Path(path)
        if path.exists():
            raise StoreError(f"{path} already exists (use --resume to continue it, or choose another --out)")
        root = zarr.open_group(str(path), mode="w-", zarr_format=2)
        h, w = attrs["image_size"]
        for group, specs in (("data", DATA), ("meta", META)):
            for name, spec in specs.items():
                tail = _shape(spec, h, w)
                chunk = FRAME_CHUNK if group == "data" and name in ("rgb", "depth") else 1024
                root.create_array(
                    f"{group}/{name}", shape=(0, *tail), chunks=(chunk, *tail), dtype=spec.dtype, compressors=_compressor()
                )
        root.create_array("meta/episode_ends", shape=(0,), chunks=(1024,), dtype="int64", compressors=_compressor())
        attrs = dict(attrs)
        if canonical is not None:
            for name, spec in CANONICAL_DATA.items():
                tail = _shape(spec, h, w)
                root.create_array(
                    f"data/{name}", shape=(0, *tail), chunks=(FRAME_CHUNK, *tail), dtype=spec.dtype, compressors=_compressor()
                )
            for (name, spec), value in zip(CANONICAL_CAMERA.items(), canonical):
                value = np.asarray(value, dtype=spec.dtype)
                if value.shape != spec.tail:
                    raise StoreError(f"meta/{name} must have shape {spec.tail}, got {value.shape}")
                root.create_array(f"meta/{name}", shape=spec.tail, dtype=spec.dtype)[...] = value
            attrs["canonical_view"] = True
        else:
            attrs.pop("canonical_view", None)
        root.attrs.update({"schema_version": SCHEMA_VERSION, **attrs})
        return cls(root)

    @classmethod
    def resume(cls, path: str | Path, attrs: dict) -> StoreWriter:
        """Reopen an interrupted store made with the same settings and cut any partial tail."""
        path = Path(path)
        if not path.exists():
            raise StoreError(f"{path}: nothing to resume")
        root = zarr.open_group(str(path), mode="r+")
        old = dict(root.attrs)
        if old.get("schema_version") != SCHEMA_VERSION:
            raise StoreError(f"{path}: schema version {old.get('schema_version')}, this anyview writes {SCHEMA_VERSION}")
        for key in ("task", "image_size", "view_space", "first_seed", "generator", "shard"):
            if key in attrs and _norm(old.get(key)) != _norm(attrs[key]):
                raise StoreError(f"{path}: was generated with {key}={old.get(key)!r}, not {attrs[key]!r}; resume with the same arguments")
        # Stores without canonical frames carry no canonical_view attribute at all.
        if bool(old.get("canonical_view", False)) != bool(attrs.get("canonical_view", False)):
            made = "with" if old.get("canonical_view") else "without"
            raise StoreError(f"{path}: was generated {made} --canonical-view; resume with the same arguments")
        writer = cls(root)
        writer.truncate(committed_episodes(root))
        return writer

    def truncate(self, episodes: int) -> None:
        ends = np.asarray(self.root["meta/episode_ends"][:episodes])
        frames = int(ends[-1]) if episodes else 0
        for name in _frame_arrays(self.root):
            a = self.root[f"data/{name}"]
            a.resize((frames, *a.shape[1:]))
        for name in META:
            a = self.root[f"meta/{name}"]
            a.resize((episodes, *a.shape[1:]))
        self.root["meta/episode_ends"].resize((episodes,))

    @property
    def n_episodes(self) -> int:
        return self.root["meta/episode_ends"].shape[0]

    @property
    def n_frames(self) -> int:
        e = self.root["meta/episode_ends"]
        return int(e[-1]) if e.shape[0] else 0

    def last_seed(self) -> int | None:
        s = self.root["meta/seed"]
        return int(s[-1]) if s.shape[0] else None

    @property
    def canonical(self) -> bool:
        return has_canonical(self.root)

    def append(self, episode: dict) -> None:
        n = len(episode["state"])
        if self.canonical:
            self._check_canonical(episode, n)
        elif any(k in episode for k in CANONICAL_DATA):
            raise StoreError("this episode has canonical-view frames but the store was created without them")
        for name in DATA:
            self.root[f"data/{name}"].append(np.asarray(episode[name], dtype=DATA[name].dtype))
        if self.canonical:
            for name, spec in CANONICAL_DATA.items():
                self.root[f"data/{name}"].append(np.asarray(episode[name], dtype=spec.dtype))
        for name in META:
            self.root[f"meta/{name}"].append(np.asarray([episode[name]], dtype=META[name].dtype))
        self.root["meta/episode_ends"].append(np.asarray([self.n_frames + n], dtype=np.int64))


    def _check_canonical(self, episode: dict, n: int) -> None:
        # Checked before anything is written: a refused episode leaves the store as it was.
        h, w = self.root.attrs["image_size"]
        for name, spec in CANONICAL_DATA.items():
            if name not in episode:
                raise StoreError(f"the store holds canonical-view frames but the episode has no {name}")
            shape = np.shape(episode[name])
            if shape != (n, *_shape(spec, h, w)):
                raise StoreError(f"{name} of the episode has shape {shape}, expected {(n, *_shape(spec, h, w))}")
        for name in CANONICAL_CAMERA:
            # One canonical camera per store: an episode rendered from another one does not belong.
            if name in episode and not np.allclose(episode[name], self.root[f"meta/{name}"][...], atol=1e-5):
                raise StoreError(f"the episode's {name} differs from the store's canonical camera")


def _norm(v):
    return list(v) if isinstance(v, (list, tuple)) else v
