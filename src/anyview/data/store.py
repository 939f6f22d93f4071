"""The free-view dataset on disk: a zarr store in diffusion_policy's ReplayBuffer layout (SPEC §4).

    <name>.zarr/data/{rgb,depth,state,action}      one row per frame
    <name>.zarr/meta/episode_ends                   cumulative frame count per episode
    <name>.zarr/meta/{calib,extrinsics,intrinsics,seed,success}   one row per episode

Stores made with ``anyview generate --canonical-view`` also hold, beside every frame, an RGB-D
render from one fixed canonical camera (the STN baselines' alignment target, SPEC §7):

    <name>.zarr/data/{canonical_rgb,canonical_depth}            one row per frame
    <name>.zarr/meta/{canonical_extrinsics,canonical_intrinsics}  [4,4] and [4]: one camera per store

and the attribute ``canonical_view: true``. The SPEC §4 arrays are the same with or without them.

Stores written by this anyview on also hold the task objects' simulator poses beside every frame
(privileged, sim-only: :meth:`anyview.sim.tasks.base.Task.object_state`, read only by policies
trained with ``policy.privileged=true``):

    <name>.zarr/data/object_state   float32 [N, K]   K = the attribute ``object_state_dim`` (per task)

Schema version 2 stores also hold the robot's joint positions beside every frame, what markerless
self-calibration (:mod:`anyview.markerless`) poses the robot's meshes from:

    <name>.zarr/data/joints         float32 [N, J]   Panda: J = 9, the 7 arm angles (radians,
                                                     joint1 first) and the 2 finger joints (metres,
                                                     as the state's g_left, g_right)

Generated stores always have it; imported ones when the recordings carry joint positions. Older
stores (version 1) and stores without it open and train exactly as before; only what needs the
joints refuses them, in one line (:func:`require_joints`).

Older stores have none of these; they open and train exactly as before.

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

SCHEMA_VERSION = 2  # 2: data/joints (the robot's joint positions) may be present; 1 never has it
READABLE_VERSIONS = (1, 2)  # a version 1 store is a version 2 store without data/joints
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
# The optional privileged object poses: one row of K (the attribute ``object_state_dim``) per frame.
OBJECT_STATE = "object_state"
OBJECT_STATE_DTYPE = "float32"
# The robot's joint positions: one row of J per frame (Panda: 7 arm angles + 2 finger joints).
JOINTS = "joints"
JOINTS_DTYPE = "float32"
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


def has_object_state(root: zarr.Group) -> bool:
    """Whether the store holds the privileged per-frame object poses (the array or its attribute)."""
    return f"data/{OBJECT_STATE}" in root or root.attrs.get("object_state_dim") is not None


def object_state_dim(root: zarr.Group) -> int | None:
    """K of data/object_state [N, K], or None for a store without it."""
    key = f"data/{OBJECT_STATE}"
    return int(root[key].shape[1]) if key in root and len(root[key].shape) == 2 else None


def joints_dim(root: zarr.Group) -> int | None:
    """J of data/joints [N, J], or None for a store without the robot's joint positions."""
    key = f"data/{JOINTS}"
    return int(root[key].shape[1]) if key in root and len(root[key].shape) == 2 else None


def require_joints(root: zarr.Group, path: str | Path, what: str = "markerless calibration") -> None:
    """Raise one StoreError line when the store lacks data/joints, which ``what`` needs."""
    if joints_dim(root) is None:
        version = root.attrs.get("schema_version")
        raise StoreError(
            f"{path}: has no data/joints (the robot's joint positions per frame), which {what} needs; "
            + (f"it is a schema version {version} store: regenerate it with this anyview (`anyview generate`)"
               if version == 1 else "import the recordings with a joints.npy per episode (docs/real_robot.md)")
        )  # fmt: skip


def _frame_arrays(root: zarr.Group) -> list[str]:
    names = list(DATA)
    if all(f"data/{k}" in root for k in CANONICAL_DATA):
        names += list(CANONICAL_DATA)
    if f"data/{OBJECT_STATE}" in root:
        names.append(OBJECT_STATE)
    if f"data/{JOINTS}" in root:
        names.append(JOINTS)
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
    _require(
        version in READABLE_VERSIONS, path,
        f"schema version {version}, this anyview reads schema version {' or '.join(map(str, READABLE_VERSIONS))}",
    )  # fmt: skip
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
    privileged = has_object_state(root)
    if privileged:
        key, k_obj = f"data/{OBJECT_STATE}", attrs.get("object_state_dim")
        _require(key in root, path, f"array {key} is missing (the store has the attribute object_state_dim)")
        _require(
            isinstance(k_obj, int) and not isinstance(k_obj, bool) and k_obj >= 1, path,
            f"attribute object_state_dim is {k_obj!r}, expected a positive integer (the width of {key})",
        )  # fmt: skip
        a = root[key]
        _require(str(a.dtype) == OBJECT_STATE_DTYPE, path, f"array {key} has dtype {a.dtype}, expected {OBJECT_STATE_DTYPE}")
        _require(tuple(a.shape[1:]) == (k_obj,), path, f"array {key} has shape {a.shape}, expected (N, {k_obj}) (object_state_dim)")
    has_j = f"data/{JOINTS}" in root
    if has_j:
        key = f"data/{JOINTS}"
        a = root[key]
        _require(version != 1, path, f"array {key} in a schema version 1 store (version 2 introduced it)")
        _require(str(a.dtype) == JOINTS_DTYPE, path, f"array {key} has dtype {a.dtype}, expected {JOINTS_DTYPE}")
        _require(len(a.shape) == 2 and a.shape[1] >= 1, path, f"array {key} has shape {a.shape}, expected (N, J)")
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
    if privileged:
        n = root[f"data/{OBJECT_STATE}"].shape[0]
        _require(n == n_frames, path, f"array data/{OBJECT_STATE} has {n} rows, data/state has {n_frames}")
    if has_j:
        n = root[f"data/{JOINTS}"].shape[0]
        _require(n == n_frames, path, f"array data/{JOINTS} has {n} rows, data/state has {n_frames}")
    _require(bool(np.all(np.diff(ends) > 0)) and (k == 0 or ends[0] > 0), path, "array meta/episode_ends is not strictly increasing")
    if check_values:
        keys = ["data/state", "data/action", "meta/calib", "meta/extrinsics", "meta/intrinsics"]
        keys += [f"meta/{k}" for k in CANONICAL_CAMERA] if canonical else []
        keys += [f"data/{OBJECT_STATE}"] if privileged else []
        keys += [f"data/{JOINTS}"] if has_j else []
        for key in keys:
            v = root[key][:]
            _require(bool(np.all(np.isfinite(v))), path, f"array {key} contains NaN or inf")
    return root


def store_summary(root: zarr.Group) -> dict:
    attrs = dict(root.attrs)
    ends = np.asarray(root["meta/episode_ends"][:])
    lengths = np.diff(np.concatenate([[0], ends]))
    seeds = np.asarray(root["meta/seed"][:])
    shapes = {f"{g}/{k}": list(root[f"{g}/{k}"].shape) for g, specs in _groups(root) for k in specs}
    for name in (OBJECT_STATE, JOINTS):
        if f"data/{name}" in root:
            shapes[f"data/{name}"] = list(root[f"data/{name}"].shape)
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
        "shapes": shapes,
        "canonical_view": has_canonical(root),
        "object_state_dim": object_state_dim(root),
        "joints_dim": joints_dim(root),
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
    def create(
        cls, path: str | Path, attrs: dict, canonical: tuple[np.ndarray, np.ndarray] | None = None,
        object_state_dim: int | None = None, joints_dim: int | None = None,
    ) -> StoreWriter:
        """A new, empty store. ``canonical=(extrinsics [4,4], intrinsics [4])``: it also holds
        canonical-view frames from that one camera (every episode appended must carry them).
        ``object_state_dim=K``: it also holds data/object_state [N, K] (every episode appended
        must carry ``object_state`` [n, K]); None: a store without it. ``joints_dim=J``: it also
        holds data/joints [N, J], the robot's joint positions (every episode must carry ``joints``
        [n, J]); None: a store without them."""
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
        if object_state_dim is not None:
            k = int(object_state_dim)
            if k < 1:
                raise StoreError(f"object_state_dim must be >= 1, got {object_state_dim}")
            root.create_array(
                f"data/{OBJECT_STATE}", shape=(0, k), chunks=(1024, k), dtype=OBJECT_STATE_DTYPE, compressors=_compressor()
            )
            attrs["object_state_dim"] = k
        else:
            attrs.pop("object_state_dim", None)
        if joints_dim is not None:
            j = int(joints_dim)
            if j < 1:
                raise StoreError(f"joints_dim must be >= 1, got {joints_dim}")
            root.create_array(f"data/{JOINTS}", shape=(0, j), chunks=(1024, j), dtype=JOINTS_DTYPE, compressors=_compressor())
        root.attrs.update({"schema_version": SCHEMA_VERSION, **attrs})
        return cls(root)

    @classmethod
    def resume(cls, path: str | Path, attrs: dict) -> StoreWriter:
        """Reopen an interrupted store made with the same settings and cut any partial tail.

        The store keeps its own layout for data/object_state: one made before stores carried it
        goes on without it (:attr:`object_state_dim` is None; the caller drops the episodes'
        ``object_state``), so a store never mixes episodes with and without it. One that has it
        must be resumed with the same ``object_state_dim``. data/joints likewise: a store made
        without it (schema version 1) goes on without it and keeps its version."""
        path = Path(path)
        if not path.exists():
            raise StoreError(f"{path}: nothing to resume (no store there yet); run without --resume to start one")
        root = zarr.open_group(str(path), mode="r+")
        old = dict(root.attrs)
        if old.get("schema_version") not in READABLE_VERSIONS:
            raise StoreError(f"{path}: schema version {old.get('schema_version')}, this anyview writes {SCHEMA_VERSION}")
        for key in ("task", "image_size", "view_space", "first_seed", "generator", "shard"):
            if key in attrs and _norm(old.get(key)) != _norm(attrs[key]):
                raise StoreError(f"{path}: was generated with {key}={old.get(key)!r}, not {attrs[key]!r}; resume with the same arguments")
        # Stores without canonical frames carry no canonical_view attribute at all.
        if bool(old.get("canonical_view", False)) != bool(attrs.get("canonical_view", False)):
            made = "with" if old.get("canonical_view") else "without"
            raise StoreError(f"{path}: was generated {made} --canonical-view; resume with the same arguments")
        old_k = object_state_dim(root) if has_object_state(root) else None
        new_k = attrs.get("object_state_dim")
        if has_object_state(root) and old_k is None:
            raise StoreError(f"{path}: has the attribute object_state_dim but no data/object_state [N, K]; generate a new store")
        if old_k is not None and _norm(old_k) != _norm(new_k):
            raise StoreError(
                f"{path}: records data/object_state of width {old_k}, this generator writes "
                f"{'none' if new_k is None else new_k}; generate a new store (another --out)"
            )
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

    @property
    def object_state_dim(self) -> int | None:
        """K of the store's data/object_state, or None when it has none."""
        return object_state_dim(self.root)

    def append(self, episode: dict) -> None:
        n = len(episode["state"])
        if self.canonical:
            self._check_canonical(episode, n)
        elif any(k in episode for k in CANONICAL_DATA):
            raise StoreError("this episode has canonical-view frames but the store was created without them")
        k_obj = self.object_state_dim
        self._check_optional(episode, OBJECT_STATE, n, k_obj)
        j_dim = self.joints_dim
        self._check_optional(episode, JOINTS, n, j_dim)
        for name in DATA:
            self.root[f"data/{name}"].append(np.asarray(episode[name], dtype=DATA[name].dtype))
        if self.canonical:
            for name, spec in CANONICAL_DATA.items():
                self.root[f"data/{name}"].append(np.asarray(episode[name], dtype=spec.dtype))
        if k_obj is not None:
            self.root[f"data/{OBJECT_STATE}"].append(np.asarray(episode[OBJECT_STATE], dtype=OBJECT_STATE_DTYPE))
        if j_dim is not None:
            self.root[f"data/{JOINTS}"].append(np.asarray(episode[JOINTS], dtype=JOINTS_DTYPE))
        for name in META:
            self.root[f"meta/{name}"].append(np.asarray([episode[name]], dtype=META[name].dtype))
        self.root["meta/episode_ends"].append(np.asarray([self.n_frames + n], dtype=np.int64))

    @property
    def joints_dim(self) -> int | None:
        """J of the store's data/joints, or None when it has none."""
        return joints_dim(self.root)

    @staticmethod
    def _check_optional(episode: dict, name: str, n: int, width: int | None) -> None:
        """An optional per-frame array (data/object_state, data/joints): present exactly when the
        store records it, [n, width] and finite. Checked before anything is written: a refused
        episode leaves the store as it was."""
        if width is None:
            if name in episode:
                raise StoreError(f"this episode has {name} but the store was created without data/{name}")
            return
        if name not in episode:
            raise StoreError(f"the store records data/{name} [N, {width}] but the episode has no {name}")
        v = np.asarray(episode[name])
        if v.shape != (n, width):
            raise StoreError(f"{name} of the episode has shape {v.shape}, expected {(n, width)}")
        if not np.all(np.isfinite(v)):
            raise StoreError(f"{name} of the episode contains NaN or inf")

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
