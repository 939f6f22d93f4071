"""`anyview import --format folder`: recorded real-robot episodes become a store of SPEC §4.

The folder layout (docs/real_robot.md has the full description and an example tree)::

    SRC/
      meta.json               optional: {"task", "fps", "robot", "view_space", "notes"}
      calibration.json        the camera of every episode, as `anyview calibrate` writes it
      episode_000/
        rgb/000000.png ...    8-bit colour frames (.png or .jpg), numbered 0..T-1
        depth/000000.png ...  16-bit PNGs, z-depth in millimetres, 0 = invalid, aligned to rgb
        states.npy            [T, 9] (or states.csv): x y z qw qx qy qz g_left g_right
        actions.npy           [T, 9] (or actions.csv): the commanded targets, same layout
        joints.npy            optional: [T, J] (or joints.csv): the robot's joint positions per frame
                              (Panda: 7 arm angles in radians, then the 2 finger joints in metres);
                              every episode or none (markerless calibration needs them)
        calibration.json      optional: this episode's camera, instead of SRC/calibration.json
        episode.json          optional: {"seed": int, "success": bool}

Everything cheap to check (JSON, tables, frame lists) is checked for every episode before
the first image is read; the store is written to a hidden temporary folder beside ``--out``
and renamed into place only once it is complete and opens cleanly, so a refused or
interrupted import leaves nothing behind. :func:`export_folder` writes a store back out in
this layout (to hand-edit, or to check a round trip).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

import anyview
from anyview import geometry as geo
from anyview.data.staging import staged
from anyview.data.store import StoreWriter, open_store
from anyview.errors import AnyviewError

GENERATOR = f"anyview {anyview.__version__} import folder"
EPISODE_DIR = re.compile(r"episode_(\d+)")
RGB_SUFFIXES = (".png", ".jpg", ".jpeg")
STATE_COLUMNS = "x, y, z, qw, qx, qy, qz, g_left, g_right"
META_KEYS = {"task": str, "fps": (int, float), "robot": str, "view_space": str, "notes": str}
EPISODE_KEYS = {"seed": int, "success": bool}
QUAT_TOL = 1e-2  # a stored pose quaternion's norm may be off by this much (rounded CSVs), no more
POSE_TOL = 1e-4  # "calib" and "extrinsics" of one calibration must agree to this (m, and R entries)


class FolderImportError(AnyviewError):
    """A recordings folder that does not follow the layout; the message names the file."""


NEVER = "import never overwrites a store: choose another --out or delete it"


def _fail(path: Path | str, msg: str):
    raise FolderImportError(f"{path}: {msg}")


# ---------------------------------------------------------------- small readers


def _read_json(path: Path) -> dict:
    try:
        d = json.loads(path.read_text())
    except OSError as e:
        _fail(path, f"cannot be read ({e.strerror})")
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        _fail(path, f"is not valid JSON ({e})")
    if not isinstance(d, dict):
        _fail(path, "must hold a JSON object")
    return d


def _typed_keys(path: Path, d: dict, keys: dict) -> dict:
    # A typo ("fsp") silently falling back to a default would be worse than refusing it.
    for k, v in d.items():
        if k not in keys:
            _fail(path, f"unknown key {k!r}; valid keys: {', '.join(keys)}")
        # bool is an int to Python; a seed of `true` is still a mistake.
        if not isinstance(v, keys[k]) or (isinstance(v, bool) and keys[k] is not bool):
            _fail(path, f"{k!r} has the wrong type ({type(v).__name__}: {v!r})")
    return d


def _read_csv(path: Path) -> np.ndarray:
    rows: list[list[float]] = []
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        _fail(path, f"cannot be read ({e})")
    header_ok = True
    for i, line in enumerate(lines, 1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        first, header_ok = header_ok, False  # only the first line may be a header of column names
        try:
            rows.append([float(c) for c in text.split(",")])
        except ValueError:
            if first:
                continue
            _fail(f"{path}:{i}", f"not a row of numbers: {text[:60]!r}")
        if len(rows[-1]) != len(rows[0]):
            _fail(f"{path}:{i}", f"{len(rows[-1])} values, the rows above have {len(rows[0])}")
    if not rows:
        _fail(path, "holds no rows")
    return np.asarray(rows, dtype=np.float64)


def table_path(episode: Path, name: str) -> Path | None:
    """``name.npy`` or ``name.csv`` of an episode, None when it has neither (both: refused)."""
    found = [episode / f"{name}{s}" for s in (".npy", ".csv") if (episode / f"{name}{s}").exists()]
    if len(found) > 1:
        _fail(episode, f"has both {name}.npy and {name}.csv; keep one")
    return found[0] if found else None


def _load_table(path: Path) -> np.ndarray:
    if path.suffix == ".csv":
        return _read_csv(path)
    try:
        a = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        _fail(path, f"is not a readable .npy array ({e})")
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        _fail(path, f"has dtype {a.dtype}, expected numbers")
    return a


def read_joints(episode: Path) -> tuple[np.ndarray, Path] | None:
    """The episode's joint positions ``joints.npy`` / ``joints.csv`` as float32 [T, J], checked;
    None when it has none."""
    path = table_path(episode, "joints")
    if path is None:
        return None
    a = _load_table(path)
    if a.ndim != 2 or a.shape[1] < 1 or len(a) == 0:
        _fail(path, f"has shape {tuple(a.shape)}, expected [T, J] (Panda: J = 9, 7 arm angles then 2 finger joints)")
    bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
    if len(bad):
        _fail(path, f"row {bad[0]} (frame {bad[0]}) has NaN or inf")
    return a.astype(np.float32), path


def read_table(episode: Path, name: str) -> tuple[np.ndarray, Path]:
    """``name.npy`` or ``name.csv`` of an episode as float [T, 9], checked; and its path."""
    path = table_path(episode, name)
    if path is None:
        _fail(episode / f"{name}.npy", f"missing (write the episode's {name} as {name}.npy or {name}.csv, [T, 9])")
    a = _load_table(path)
    if a.ndim != 2 or a.shape[1] != 9:
        _fail(path, f"has shape {tuple(a.shape)}, expected [T, 9] ({STATE_COLUMNS})")
    if len(a) == 0:
        _fail(path, "holds no rows")
    bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
    if len(bad):
        _fail(path, f"row {bad[0]} (frame {bad[0]}) has NaN or inf")
    norm = np.linalg.norm(a[:, 3:7], axis=1)
    off = np.flatnonzero(np.abs(norm - 1.0) > QUAT_TOL)
    if len(off):
        _fail(path, f"row {off[0]} (frame {off[0]}): columns 3-6 (qw qx qy qz) have norm {norm[off[0]]:.3g}, not 1; the layout is {STATE_COLUMNS}")
    return a.astype(np.float32), path


# ---------------------------------------------------------------- calibration


@dataclass(frozen=True)
class Calibration:
    """One camera: T_cam_from_base, its 7-vector and pinhole intrinsics of the recorded image."""

    path: Path
    extrinsics: np.ndarray  # [4, 4]
    calib: np.ndarray  # [7], q_w >= 0
    intrinsics: np.ndarray  # [4] fx fy cx cy
    size: tuple[int, int] | None  # (height, width) the calibration states, if it does


def _matrix(path: Path, d: dict, key: str, shape: tuple) -> np.ndarray | None:
    if key not in d:
        return None
    try:
        a = np.asarray(d[key], dtype=np.float64)
    except (TypeError, ValueError):
        _fail(path, f"{key!r} is not an array of numbers")
    if a.shape != shape:
        _fail(path, f"{key!r} has shape {tuple(a.shape)}, expected {list(shape)}")
    if not np.all(np.isfinite(a)):
        _fail(path, f"{key!r} contains NaN or inf")
    return a


def read_calibration(path: Path) -> Calibration:
    """A calibration JSON of `anyview calibrate`: ``intrinsics`` and ``extrinsics`` and/or
    ``calib`` (both: they must agree); other keys (errors, image lists) are ignored."""
    d = _read_json(path)
    intr = d.get("intrinsics")
    if isinstance(intr, dict):  # {"fx":..., "fy":..., "cx":..., "cy":...} is accepted too
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in intr]
        if missing:
            _fail(path, f"'intrinsics' lacks {', '.join(missing)}")
        d = {**d, "intrinsics": [intr[k] for k in ("fx", "fy", "cx", "cy")]}
    if "intrinsics" not in d:
        _fail(path, "no 'intrinsics' entry ([fx, fy, cx, cy] in pixels)")
    k = _matrix(path, d, "intrinsics", (4,))
    if k[0] <= 0 or k[1] <= 0:
        _fail(path, f"'intrinsics' focal lengths must be positive, got fx={k[0]}, fy={k[1]}")
    ext = _matrix(path, d, "extrinsics", (4, 4))
    cal = _matrix(path, d, "calib", (7,))
    if ext is None and cal is None:
        _fail(path, "no 'extrinsics' (4x4 T_cam_from_base) or 'calib' (7-vector) entry")
    try:
        geo.check_camera_pose(ext, cal, tol=POSE_TOL)
    except ValueError as e:
        _fail(path, str(e))
    if cal is not None:
        cal = np.concatenate([cal[:3], geo.quat_normalize(cal[3:])])
        ext = geo.calib_to_pose(cal) if ext is None else ext
    else:
        cal = geo.pose_to_calib(ext)
    size = None
    if "width" in d or "height" in d:
        w, h = d.get("width"), d.get("height")
        if not (isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0):
            _fail(path, f"'width' and 'height' must both be positive integers, got {w!r}, {h!r}")
        size = (h, w)
    return Calibration(path, ext, cal, k, size)


def _check_camera(cam: Calibration, h: int, w: int, frame: Path) -> None:
    if cam.size is not None and cam.size != (h, w):
        _fail(cam.path, f"is for {cam.size[1]}x{cam.size[0]} images, but {frame} is {w}x{h}")
    cx, cy = cam.intrinsics[2:]
    if not (0 < cx < w and 0 < cy < h):
        _fail(cam.path, f"principal point ({cx:g}, {cy:g}) lies outside the {w}x{h} image {frame}: intrinsics of another resolution?")


# ---------------------------------------------------------------- episodes


@dataclass
class Episode:
    path: Path
    seed: int
    success: bool
    camera: Calibration
    state: np.ndarray
    action: np.ndarray
    rgb: list[Path]
    depth: list[Path]
    joints: np.ndarray | None = None  # [T, J], the robot's joint positions, when recorded
    joints_path: Path | None = None


def _frames(folder: Path, suffixes: tuple[str, ...]) -> list[Path]:
    """The numbered frames 0..T-1 of ``folder`` in order; gaps, duplicates and stray names fail."""
    if not folder.is_dir():
        _fail(folder, "missing (each episode has rgb/ and depth/ folders of numbered frames)")
    by_index: dict[int, Path] = {}
    for p in folder.iterdir():
        if p.name.startswith(".") or p.suffix.lower() not in suffixes:
            continue  # .DS_Store, notes, thumbnails: not frames
        if not p.stem.isdigit():
            _fail(p, f"frame files are named by their index (000000{suffixes[0]}, 000001{suffixes[0]}, ...)")
        i = int(p.stem)
        if i in by_index:
            _fail(p, f"frame {i} is also {by_index[i].name}")
        by_index[i] = p
    if not by_index:
        _fail(folder, f"holds no frames ({' / '.join(suffixes)})")
    n = len(by_index)
    missing = sorted(set(range(n)) - set(by_index))
    if missing:
        _fail(folder, f"has no frame {missing[0]} (frames are numbered 0, 1, ... without gaps; found {n} up to {max(by_index)})")
    return [by_index[i] for i in range(n)]


def _episode_dirs(src: Path) -> list[tuple[int, Path]]:
    found: dict[int, Path] = {}
    for p in sorted(src.iterdir()):
        m = EPISODE_DIR.fullmatch(p.name)
        if m and p.is_dir():
            i = int(m.group(1))
            if i in found:
                _fail(p, f"episode {i} is also {found[i].name}")
            found[i] = p
    if not found:
        _fail(src, "holds no episode_<N> folders (the layout is in docs/real_robot.md)")
    return sorted(found.items())


def plan_episode(index: int, path: Path, shared: Calibration | None, shared_path: Path) -> Episode:
    """Everything about an episode but its pixels, checked."""
    own = path / "calibration.json"
    if own.exists():
        camera = read_calibration(own)
    elif shared is not None:
        camera = shared
    else:
        _fail(shared_path, f"missing, and {path.name} has no calibration.json of its own (write one with `anyview calibrate`)")
    info = {"seed": index, "success": True}
    if (path / "episode.json").exists():
        info.update(_typed_keys(path / "episode.json", _read_json(path / "episode.json"), EPISODE_KEYS))
    state, state_path = read_table(path, "states")
    action, action_path = read_table(path, "actions")
    rgb = _frames(path / "rgb", RGB_SUFFIXES)
    depth = _frames(path / "depth", (".png",))
    if len(depth) != len(rgb):
        _fail(path / "depth", f"has {len(depth)} frames, rgb/ has {len(rgb)}")
    joints = read_joints(path)
    tables = [(state, state_path), (action, action_path)] + ([joints] if joints is not None else [])
    for table, p in tables:
        if len(table) != len(rgb):
            _fail(p, f"has {len(table)} rows, but the episode has {len(rgb)} frames (rgb/, depth/)")
    j, jp = joints if joints is not None else (None, None)
    return Episode(path, int(info["seed"]), bool(info["success"]), camera, state, action, rgb, depth, j, jp)


def read_rgb(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        _fail(path, "cannot be read as an image")
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] not in (3, 4):
        ch = 1 if img.ndim == 2 else img.shape[2]
        _fail(path, f"is {img.dtype} with {ch} channel(s); rgb frames are 8-bit colour")
    return np.ascontiguousarray(img[..., 2::-1])  # BGR(A) -> RGB


def read_depth(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        _fail(path, "cannot be read as an image")
    if img.dtype != np.uint16 or img.ndim != 2:
        ch = 1 if img.ndim == 2 else img.shape[2]
        _fail(path, f"is {img.dtype} with {ch} channel(s); depth frames are 16-bit single-channel PNGs in millimetres")
    return img


@dataclass(frozen=True)
class Resize:
    """Centre-crop a (h, w) frame to its largest square and resize that to ``size``."""

    h: int
    w: int
    size: int

    @property
    def crop(self) -> tuple[int, int, int]:
        s = min(self.h, self.w)
        return (self.h - s) // 2, (self.w - s) // 2, s

    def intrinsics(self, k: np.ndarray) -> np.ndarray:
        y0, x0, s = self.crop
        return geo.crop_resize_intrinsics(k, x0, y0, s, s, self.size, self.size)

    def rgb(self, img: np.ndarray) -> np.ndarray:
        y0, x0, s = self.crop
        img = img[y0 : y0 + s, x0 : x0 + s]
        if s == self.size:
            return np.ascontiguousarray(img)
        # Area averaging when shrinking (no aliasing), bilinear when growing; both sample at
        # pixel centres, as crop_resize_intrinsics assumes.
        interp = cv2.INTER_AREA if self.size < s else cv2.INTER_LINEAR
        return cv2.resize(img, (self.size, self.size), interpolation=interp)

    def depth(self, img: np.ndarray) -> np.ndarray:
        # Nearest neighbour: averaging depths across an edge invents surfaces that are not there.
        # The index maths is done here (cv2's INTER_NEAREST is off by half a pixel).
        y0, x0, s = self.crop
        idx = np.minimum(((np.arange(self.size) + 0.5) * s / self.size).astype(np.int64), s - 1)
        return np.ascontiguousarray(img[y0 + idx[:, None], x0 + idx[None, :]])


def _load_frames(ep: Episode, image_size: int | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int]]:
    """rgb [T,S,S,3], depth [T,S,S], the intrinsics of the stored frames and the recorded (h, w)."""
    first = read_rgb(ep.rgb[0])
    h, w = first.shape[:2]
    _check_camera(ep.camera, h, w, ep.rgb[0])
    if image_size is None and h != w:
        _fail(ep.rgb[0], f"is {w}x{h}, not square; pass --image-size N to centre-crop and resize to NxN")
    resize = Resize(h, w, image_size or h)
    rgb, depth = [], []
    for rp, dp in zip(ep.rgb, ep.depth):
        c = first if rp == ep.rgb[0] else read_rgb(rp)
        d = read_depth(dp)
        if c.shape[:2] != (h, w):
            _fail(rp, f"is {c.shape[1]}x{c.shape[0]}, the episode's first frame {ep.rgb[0].name} is {w}x{h}")
        if d.shape != (h, w):
            _fail(dp, f"is {d.shape[1]}x{d.shape[0]}, the rgb frames are {w}x{h} (record depth aligned to colour)")
        rgb.append(resize.rgb(c))
        depth.append(resize.depth(d))
    return np.stack(rgb), np.stack(depth), resize.intrinsics(ep.camera.intrinsics), (h, w)


# ---------------------------------------------------------------- import


def import_folder(
    src: str | Path, out: str | Path, task: str | None = None, image_size: int | None = None, progress: bool = True
) -> dict:
    """Convert the recordings in ``src`` (layout above) into the new store ``out``."""
    src, out = Path(src), Path(out)
    if not str(out).rstrip("/").endswith(".zarr"):
        raise FolderImportError(f"--out must be a .zarr path, got {out}")
    if out.exists():
        _fail(out, f"already exists; {NEVER}")
    if image_size is not None and image_size < 8:
        raise FolderImportError(f"--image-size must be at least 8 pixels, got {image_size}")
    if not src.is_dir():
        _fail(src, "no such folder")
    meta: dict = {}
    if (src / "meta.json").exists():
        meta = _typed_keys(src / "meta.json", _read_json(src / "meta.json"), META_KEYS)
        if "fps" in meta and meta["fps"] <= 0:
            _fail(src / "meta.json", f"'fps' must be positive, got {meta['fps']}")
    shared_path = src / "calibration.json"
    shared = read_calibration(shared_path) if shared_path.exists() else None
    episodes = [plan_episode(i, p, shared, shared_path) for i, p in _episode_dirs(src)]
    # Joint positions: every episode or none, of one width (a store never mixes the two).
    with_joints = [e for e in episodes if e.joints is not None]
    if with_joints and len(with_joints) < len(episodes):
        lacking = next(e for e in episodes if e.joints is None)
        _fail(lacking.path / "joints.npy", f"missing, but {with_joints[0].joints_path} is there: record joint positions for every episode or none")
    widths = {e.joints.shape[1] for e in with_joints}
    if len(widths) > 1:
        other = next(e for e in with_joints if e.joints.shape[1] != with_joints[0].joints.shape[1])
        _fail(other.joints_path, f"has {other.joints.shape[1]} columns, {with_joints[0].joints_path} has {with_joints[0].joints.shape[1]}")
    j_dim = widths.pop() if widths else None

    # disable=None: no bar when stderr is not a terminal, so a refusal stays one line there.
    bar = tqdm(episodes, desc="import", unit="ep", disable=True if not progress else None)
    with bar, staged(out, "importing", FolderImportError, NEVER) as tmp:
        writer, sizes = None, set()
        for ep in bar:
            rgb, depth, intrinsics, recorded = _load_frames(ep, image_size)
            size = rgb.shape[1]
            sizes.add(recorded)
            if writer is None:
                attrs = {
                    "task": task or meta.get("task") or "real",
                    "fps": meta.get("fps", 10),
                    "image_size": [size, size],
                    "view_space": meta.get("view_space", "real"),
                    "robot": meta.get("robot", "real robot"),
                    "generator": GENERATOR,
                    "source": str(src.resolve()),
                }
                if "notes" in meta:
                    attrs["notes"] = meta["notes"]
                writer = StoreWriter.create(tmp, attrs, joints_dim=j_dim)
            elif size != writer.root.attrs["image_size"][0]:
                before = writer.root.attrs["image_size"][0]
                _fail(ep.rgb[0], f"is {size}x{size}, the episodes before are {before}x{before}; pass --image-size N to bring every episode to NxN")
            writer.append({
                "rgb": rgb, "depth": depth, "state": ep.state, "action": ep.action,
                "calib": ep.camera.calib, "extrinsics": ep.camera.extrinsics, "intrinsics": intrinsics,
                "seed": ep.seed, "success": ep.success, **({"joints": ep.joints} if j_dim is not None else {}),
            })  # fmt: skip
        writer.root.attrs["source_image_sizes"] = [list(hw) for hw in sorted(sizes)]
        open_store(tmp)  # what we wrote must pass the reader's checks before it gets the name
    frames = int(sum(len(e.rgb) for e in episodes))
    return {"episodes": len(episodes), "frames": frames, "image_size": size, "source_image_sizes": sorted(sizes)}


# ---------------------------------------------------------------- export


def _write_png(path: Path, img: np.ndarray) -> None:
    if not cv2.imwrite(str(path), img):
        raise FolderImportError(f"{path}: could not be written")


def _camera_json(root, e: int, size: int, source: str) -> dict:
    return {
        "intrinsics": [float(x) for x in root["meta/intrinsics"][e]],
        "extrinsics": np.asarray(root["meta/extrinsics"][e], np.float64).tolist(),
        "calib": [float(x) for x in root["meta/calib"][e]],
        "width": size,
        "height": size,
        "source": source,
    }


def export_folder(store: str | Path, dst: str | Path, episodes: list[int] | None = None, table_format: str = "npy") -> Path:
    """Write episodes of ``store`` (default: all) to ``dst`` in the layout :func:`import_folder`
    reads; importing it again gives back the same arrays. One shared calibration.json when
    every episode has the same camera, else one per episode."""
    if table_format not in ("npy", "csv"):
        raise FolderImportError(f"table_format must be npy or csv, got {table_format!r}")
    root = open_store(store)
    dst = Path(dst)
    if dst.exists() and any(dst.iterdir()):
        _fail(dst, "exists and is not empty")
    ends = np.asarray(root["meta/episode_ends"][:])
    episodes = list(range(len(ends))) if episodes is None else list(episodes)
    if any(not 0 <= e < len(ends) for e in episodes):
        raise FolderImportError(f"{store}: episode indices out of range for a store of {len(ends)} episodes")
    size = int(root.attrs["image_size"][0])
    dst.mkdir(parents=True, exist_ok=True)
    attrs = dict(root.attrs)
    meta = {"task": attrs.get("task"), "fps": attrs.get("fps", 10), "robot": attrs.get("robot"), "view_space": attrs.get("view_space")}
    (dst / "meta.json").write_text(json.dumps({k: v for k, v in meta.items() if v is not None}, indent=1))
    cams = [_camera_json(root, e, size, f"{store} episode {e}") for e in episodes]
    shared = all(c["intrinsics"] == cams[0]["intrinsics"] and c["extrinsics"] == cams[0]["extrinsics"] for c in cams)
    if shared and cams:
        (dst / "calibration.json").write_text(json.dumps({**cams[0], "source": str(store)}, indent=1))
    for k, e in enumerate(episodes):
        a, b = (int(ends[e - 1]) if e else 0), int(ends[e])
        ep = dst / f"episode_{k:03d}"
        (ep / "rgb").mkdir(parents=True)
        (ep / "depth").mkdir()
        for t, (c, d) in enumerate(zip(root["data/rgb"][a:b], root["data/depth"][a:b])):
            _write_png(ep / "rgb" / f"{t:06d}.png", c[..., ::-1])
            _write_png(ep / "depth" / f"{t:06d}.png", d)
        tables = [("states", "data/state"), ("actions", "data/action")] + ([("joints", "data/joints")] if "data/joints" in root else [])
        for name, key in tables:
            table = np.asarray(root[key][a:b], np.float32)
            if table_format == "npy":
                np.save(ep / f"{name}.npy", table)
            else:  # 9 significant digits write a float32 exactly
                header = STATE_COLUMNS.replace(" ", "") if name != "joints" else ",".join(f"j{i}" for i in range(table.shape[1]))
                np.savetxt(ep / f"{name}.csv", table, fmt="%.9g", delimiter=",", header=header, comments="")
        if not shared:
            (ep / "calibration.json").write_text(json.dumps(cams[k], indent=1))
        episode = {"seed": int(root["meta/seed"][e]), "success": bool(root["meta/success"][e])}
        (ep / "episode.json").write_text(json.dumps(episode))
    return dst


# ---------------------------------------------------------------- command line


def run_cli(args) -> int:
    if args.format != "folder":
        raise FolderImportError(f"--format {args.format}: only 'folder' is supported")
    r = import_folder(args.src, args.out, task=args.task, image_size=args.image_size)
    sizes = ", ".join(f"{w}x{h}" for h, w in r["source_image_sizes"])
    print(f"wrote {args.out}: {r['episodes']} episodes, {r['frames']} frames, {r['image_size']}x{r['image_size']} px (recorded {sizes})")
    return 0
