"""`anyview import --format lerobot DIR --out STORE`: a LeRobotDataset v3.0 folder becomes a store.

Reads what `anyview export --format lerobot` writes (and gives that store back: every array
bit-identical but RGB, which comes back through the video codec), and LeRobot datasets
recorded elsewhere when they hold what a store needs:

- one camera (``--camera`` picks it when there are several): a video or image feature
  ``observation.images.<camera>``;
- ``observation.state`` and ``action`` of 9 values in anyview's layout (SPEC §3: end-effector
  pose in the robot base frame, quaternion wxyz, two finger joints);
- the camera's calibration: ``camera/<camera>/extrinsics`` and ``.../intrinsics`` columns of
  meta/episodes, or per-frame ``camera.<camera>.extrinsics`` / ``.intrinsics`` features
  (constant within an episode), or one ``--calibration F.json`` (`anyview calibrate`) for all;
- depth as ``observation.depth.<camera>``, uint16 millimetres [H, W].

A dataset without depth or calibration is refused when the chosen ``--policy`` needs it (with
no ``--policy``: when any policy does). Otherwise the store gets depth 0 everywhere (SPEC §3:
0 = invalid) or a placeholder camera, and says so in its attributes ``depth: none`` /
``calibration: none``. Everything is checked before the first frame is decoded; the store is
written to a hidden folder beside STORE and renamed only once it opens cleanly.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

import anyview
from anyview import geometry as geo
from anyview.data import lerobot_format as lf
from anyview.data.importer import NEVER, Calibration, Resize, read_calibration
from anyview.data.lerobot_export import ANYVIEW_JSON
from anyview.data.lerobot_video import read_frames
from anyview.data.staging import staged
from anyview.data.store import OBJECT_STATE as STORE_OBJECT_STATE
from anyview.data.store import StoreWriter, open_store

GENERATOR = f"anyview {anyview.__version__} import lerobot"
# What each policy cannot train without (anyview.policies). Every image policy takes depth as a
# 4th input channel, where 0 = invalid leaves it RGB-only; these two lift depth to 3-D points.
NEEDS_DEPTH = ("pm_dp", "dp3")
NEEDS_CALIBRATION = ("cal_dp", "cal_fp", "pm_dp", "dp3", "calib_est")  # told the camera, or estimate it
NEEDS_CANONICAL = ("stn_dp", "stn_bct")  # align to the canonical view recorded beside each frame
STORE_KEYS_SET_BY_WRITER = ("schema_version", "canonical_view", "object_state_dim")


def _check_policy(policy: str | None) -> None:
    if policy is None:
        return
    from anyview.errors import UnknownNameError
    from anyview.policies import TRAINABLE

    if policy not in TRAINABLE:
        raise UnknownNameError("policy", policy, TRAINABLE, "for --policy")


# ---------------------------------------------------------------- the folder's metadata


def read_info(src: Path) -> dict:
    """meta/info.json of a v3.0 dataset, checked; other versions are refused with the way on."""
    if not src.is_dir():
        lf.fail(src, "no such folder")
    path = src / lf.INFO_PATH
    if not path.exists():
        legacy = (src / "meta/episodes.jsonl").exists() or (src / "meta/info.jsonl").exists()
        lf.fail(
            src,
            "a LeRobot v2 dataset without a readable meta/info.json"
            if legacy
            else "not a LeRobot dataset (no meta/info.json)",
        )
    try:
        info = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        lf.fail(path, f"is not valid JSON ({e})")
    if not isinstance(info, dict):
        lf.fail(path, "must hold a JSON object")
    version = info.get("codebase_version")
    if version != lf.CODEBASE_VERSION:
        lf.fail(src, version_advice(src, version))
    missing = [k for k in lf.INFO_KEYS if k not in info]
    if missing:
        lf.fail(path, f"lacks {', '.join(missing)} (every LeRobot v3.0 info.json has them)")
    if not isinstance(info["features"], dict) or not info["features"]:
        lf.fail(path, "'features' must be a non-empty object")
    for key, ft in info["features"].items():
        if not isinstance(ft, dict) or "dtype" not in ft or not isinstance(ft.get("shape"), list):
            lf.fail(path, f"feature {key!r} needs a dtype and a shape list")
    if not (isinstance(info["fps"], (int, float)) and info["fps"] > 0):
        lf.fail(path, f"'fps' must be a positive number, got {info['fps']!r}")
    return info


def version_advice(src: Path, version) -> str:
    """One line: which version this is, and LeRobot's own way to v3.0."""
    convert = (f"python -m lerobot.datasets.v30.convert_dataset_v21_to_v30 --repo-id={src.name} "
               f"--root={src.resolve().parent} --push-to-hub=false (lerobot 0.4; it converts the folder in place "
               f"and keeps the old one as {src.name}_old)")  # fmt: skip
    if isinstance(version, str) and version.startswith("v2.0"):
        return (f"a LeRobot {version} dataset; anyview reads v3.0. Convert it to v2.1 with lerobot 0.3's "
                f"lerobot/datasets/v21/convert_dataset_v20_to_v21.py, then to v3.0 with {convert}")  # fmt: skip
    if isinstance(version, str) and version.startswith(("v1", "v2")):
        return f"a LeRobot {version} dataset; anyview reads v3.0. Convert it with LeRobot's own script: {convert}"
    return f"codebase_version {version!r} in meta/info.json; anyview reads LeRobot v3.0 datasets"


def _parquet_files(folder: Path) -> list[Path]:
    return sorted(folder.glob("chunk-*/file-*.parquet"))


def read_episodes(src: Path, info: dict) -> list[dict]:
    """meta/episodes rows (no stats columns), in episode order, with consistent frame ranges."""
    files = _parquet_files(src / lf.EPISODES_DIR)
    if not files:
        lf.fail(src / lf.EPISODES_DIR, "holds no chunk-*/file-*.parquet (every v3.0 dataset has its episodes there)")
    rows: list[dict] = []
    for path in files:
        try:
            names = [n for n in pq.read_schema(path).names if not n.startswith("stats/")]
            rows += pq.read_table(path, columns=names).to_pylist()
        except (OSError, pa.ArrowException) as e:
            lf.fail(path, f"cannot be read as parquet ({e})")
    need = ("episode_index", "length", "dataset_from_index", "dataset_to_index", "data/chunk_index", "data/file_index")
    for row in rows:
        missing = [k for k in need if row.get(k) is None]
        if missing:
            lf.fail(src / lf.EPISODES_DIR, f"episode {row.get('episode_index')} lacks {', '.join(missing)}")
    if not rows:
        lf.fail(src / lf.EPISODES_DIR, "holds no episodes")
    rows.sort(key=lambda r: r["episode_index"])
    if [r["episode_index"] for r in rows] != list(range(len(rows))):
        lf.fail(src / lf.EPISODES_DIR, f"episode indices are not 0..{len(rows) - 1} without gaps")
    if len(rows) != info["total_episodes"]:
        lf.fail(src / lf.INFO_PATH, f"says total_episodes {info['total_episodes']}, meta/episodes has {len(rows)}")
    end = 0
    for r in rows:
        e, n = r["episode_index"], r["length"]
        if r["dataset_to_index"] - r["dataset_from_index"] != n or n < 1:
            lf.fail(
                src / lf.EPISODES_DIR,
                f"episode {e} has length {n} but frames {r['dataset_from_index']}..{r['dataset_to_index']}",
            )
        if r["dataset_from_index"] != end:
            lf.fail(
                src / lf.EPISODES_DIR,
                f"episode {e} starts at frame {r['dataset_from_index']}, the episode before ends at {end}",
            )
        end = r["dataset_to_index"]
    if end != info["total_frames"]:
        lf.fail(src / lf.INFO_PATH, f"says total_frames {info['total_frames']}, the episodes add up to {end}")
    return rows


def read_tasks(src: Path) -> list[str]:
    """Task strings by task_index (pandas stores them as the index of LeRobot's DataFrame)."""
    path = src / lf.TASKS_PATH
    if not path.exists():
        return []
    t = pq.read_table(path)
    meta = json.loads((t.schema.metadata or {}).get(b"pandas", b"{}"))
    index = [c for c in meta.get("index_columns", []) if isinstance(c, str)]
    col = next((c for c in [*index, "task", "__index_level_0__"] if c in t.column_names), None)
    if col is None or "task_index" not in t.column_names:
        lf.fail(path, "has no task strings and task_index columns")
    by_index = dict(zip(t.column("task_index").to_pylist(), t.column(col).to_pylist()))
    return [by_index[i] for i in sorted(by_index)]


# ---------------------------------------------------------------- what to read


@dataclass
class Plan:
    """The checked choices of an import: which features become which store arrays."""

    camera: str
    rgb_kind: str  # video | image
    depth: bool
    calibration: str  # episodes | frames | file | none
    calibration_file: Calibration | None
    canonical: bool
    object_state_dim: int | None
    size: tuple[int, int]  # recorded (height, width)
    anyview: dict | None  # meta/anyview.json of an anyview export


def choose_camera(src: Path, features: dict, camera: str | None) -> str:
    cams = sorted(k.removeprefix("observation.images.") for k, ft in features.items()
                  if k.startswith("observation.images.") and ft["dtype"] in ("video", "image"))  # fmt: skip
    if camera is not None:
        name = camera.removeprefix("observation.images.")
        if name not in cams:
            lf.fail(src, f"has no camera {camera!r}; its cameras: {', '.join(cams) or 'none'}")
        return name
    if not cams:
        lf.fail(src, "has no camera (no observation.images.<camera> video or image feature)")
    if len(cams) > 1:
        if lf.CAMERA in cams:  # an anyview export: the free-view camera; canonical is beside it
            return lf.CAMERA
        lf.fail(src, f"has {len(cams)} cameras ({', '.join(cams)}); choose one with --camera")
    return cams[0]


def _check_vector(src: Path, features: dict, key: str) -> None:
    ft = features.get(key)
    if ft is None:
        lf.fail(src, f"has no {key} feature; anyview stores need a 9-D {key} ({', '.join(lf.STATE_NAMES)})")
    if ft["dtype"] not in ("float32", "float64") or ft["shape"] != [9]:
        names = f" (names {', '.join(map(str, ft.get('names') or []))})" if ft.get("names") else ""
        lf.fail(src, f"{key} is {ft['dtype']} {ft['shape']}{names}; anyview stores need 9 values in the robot base "
                f"frame: {', '.join(lf.STATE_NAMES)} (SPEC §3)")  # fmt: skip


def _has_calibration(features: dict, episode_columns: set[str], cam: str) -> str | None:
    if {lf.camera_column(cam, "extrinsics"), lf.camera_column(cam, "intrinsics")} <= episode_columns:
        return "episodes"
    if lf.camera_key(cam, "extrinsics") in features and lf.camera_key(cam, "intrinsics") in features:
        return "frames"
    return None


def plan_import(src: Path, info: dict, episodes: list[dict], camera: str | None, calibration: Path | None,
                policy: str | None) -> Plan:  # fmt: skip
    """Every refusal that needs no pixels: camera, state, action, depth, calibration, files."""
    features = info["features"]
    cam = choose_camera(src, features, camera)
    _check_vector(src, features, lf.STATE)
    _check_vector(src, features, lf.ACTION)
    shape = features[lf.image_key(cam)]["shape"]
    names = features[lf.image_key(cam)].get("names") or ["height", "width", "channels"]
    if len(shape) != 3 or 3 not in (shape[0], shape[2]):
        lf.fail(src, f"{lf.image_key(cam)} has shape {shape}, expected height x width x 3")
    size = (shape[1], shape[2]) if names[0] in ("channel", "channels") else (shape[0], shape[1])

    dkey = lf.depth_key(cam)
    depth = dkey in features
    if depth and (features[dkey]["dtype"] != "uint16" or features[dkey]["shape"] != list(size)):
        lf.fail(src, f"{dkey} is {features[dkey]['dtype']} {features[dkey]['shape']}; anyview reads depth as uint16 "
                f"millimetres of the camera's {size[0]}x{size[1]} frames")  # fmt: skip
    if not depth and (policy is None or policy in NEEDS_DEPTH):
        why = (f"{policy} lifts depth to 3-D points" if policy else
               "pm_dp and dp3 need it; name the policy you will train with --policy (the others take depth 0 = invalid)")  # fmt: skip
        lf.fail(src, f"has no depth for camera {cam} (no {dkey} feature): {why}")

    columns = set(episodes[0])
    source = "file" if calibration is not None else _has_calibration(features, columns, cam)
    if source is None and (policy is None or policy in NEEDS_CALIBRATION):
        why = (f"{policy} is told the calibration" if policy else
               "or name a policy that is not told it with --policy (dp, fp, bct, act, stn_dp, stn_bct)")  # fmt: skip
        lf.fail(src, f"has no calibration for camera {cam} (no {lf.camera_column(cam, 'extrinsics')} column in meta/episodes, "
                f"no {lf.camera_key(cam, 'extrinsics')} feature): give one with --calibration F.json (`anyview calibrate`), {why}")  # fmt: skip
    cal_file = read_calibration(calibration) if calibration is not None else None

    canonical = (
        cam != lf.CANONICAL and lf.image_key(lf.CANONICAL) in features and lf.depth_key(lf.CANONICAL) in features
    )
    canonical = canonical and _has_calibration(features, columns, lf.CANONICAL) is not None
    if policy in NEEDS_CANONICAL and not canonical:
        lf.fail(src, f"has no canonical view ({lf.image_key(lf.CANONICAL)}, {lf.depth_key(lf.CANONICAL)} and its camera): "
                f"{policy} aligns every frame to it")  # fmt: skip
    k_obj = None
    if lf.OBJECT_STATE in features:
        ft = features[lf.OBJECT_STATE]
        if ft["dtype"] != "float32" or len(ft["shape"]) != 1:
            lf.fail(src, f"{lf.OBJECT_STATE} is {ft['dtype']} {ft['shape']}, expected float32 [K]")
        k_obj = int(ft["shape"][0])

    rgb_kind = features[lf.image_key(cam)]["dtype"]
    cams = [cam, lf.CANONICAL] if canonical else [cam]
    check_files(src, info, episodes, [lf.image_key(c) for c in cams] if rgb_kind == "video" else [])
    anyview_meta = None
    if (src / ANYVIEW_JSON).exists():
        try:
            anyview_meta = json.loads((src / ANYVIEW_JSON).read_text())
        except (OSError, json.JSONDecodeError) as e:
            lf.fail(src / ANYVIEW_JSON, f"is not valid JSON ({e})")
    return Plan(cam, rgb_kind, depth, source or "none", cal_file, canonical, k_obj, size, anyview_meta)


def check_files(src: Path, info: dict, episodes: list[dict], video_keys: list[str]) -> None:
    """Every data and video file an episode points at is there (before anything is written)."""
    for r in episodes:
        e = r["episode_index"]
        path = src / lf.relpath(info["data_path"], (r["data/chunk_index"], r["data/file_index"]))
        if not path.exists():
            lf.fail(path, f"missing (meta/episodes says episode {e}'s frames are there)")
        for key in video_keys:
            cols = [f"videos/{key}/{c}" for c in ("chunk_index", "file_index", "from_timestamp")]
            if any(r.get(c) is None for c in cols):
                lf.fail(
                    src / lf.EPISODES_DIR, f"episode {e} does not say where its {key} frames are ({', '.join(cols)})"
                )
            if not info.get("video_path"):
                lf.fail(src / lf.INFO_PATH, f"{key} is a video feature but video_path is null")
            path = src / lf.relpath(info["video_path"], (r[cols[0]], r[cols[1]]), video_key=key)
            if not path.exists():
                lf.fail(path, f"missing (meta/episodes says episode {e}'s {key} frames are there)")


# ---------------------------------------------------------------- frames


def _decode_images(path: Path, column: pa.ChunkedArray, e: int) -> np.ndarray:
    """An image feature (PNG/JPEG bytes embedded in the parquet, as LeRobot writes them)."""
    out = []
    for v in column.to_pylist():
        data = v.get("bytes") if isinstance(v, dict) else None
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
        if img is None:
            lf.fail(path, f"an image of episode {e} has no readable embedded bytes")
        out.append(img[..., ::-1])
    return np.stack(out)


def _column(table: pa.Table, key: str, shape, dtype, path: Path, e: int) -> np.ndarray:
    if key not in table.column_names:
        lf.fail(path, f"has no column {key} (info.json lists the feature)")
    a = lf.from_arrow(table.column(key), tuple(shape), dtype)
    if a is None:
        lf.fail(path, f"column {key} of episode {e} is not {np.dtype(dtype).name} {list(shape)} in every row")
    if np.issubdtype(a.dtype, np.floating) and not np.all(np.isfinite(a)):
        lf.fail(path, f"column {key} of episode {e} has NaN or inf")
    return a


def _camera(
    plan: Plan, row: dict, rows: pa.Table, cam: str, path: Path, e: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """calib [7], extrinsics [4,4], intrinsics [4] (of the recorded frames) of one episode."""
    if cam == plan.camera and plan.calibration == "file":
        c = plan.calibration_file
        return c.calib.astype(np.float32), c.extrinsics.astype(np.float32), c.intrinsics.astype(np.float32)
    if cam == plan.camera and plan.calibration == "none":
        h, w = plan.size
        return (np.array([0, 0, 0, 1, 0, 0, 0], np.float32), np.eye(4, dtype=np.float32),
                np.array([w, w, (w - 1) / 2, (h - 1) / 2], np.float32))  # fmt: skip
    if lf.camera_column(cam, "extrinsics") in row:
        ext = np.asarray(row[lf.camera_column(cam, "extrinsics")], np.float32)
        k = np.asarray(row[lf.camera_column(cam, "intrinsics")], np.float32)
        cal = row.get(lf.camera_column(cam, "calib"))
        where = f"{lf.EPISODES_DIR} episode {e}"
    else:
        ext = _column(rows, lf.camera_key(cam, "extrinsics"), (4, 4), np.float32, path, e)
        k = _column(rows, lf.camera_key(cam, "intrinsics"), (4,), np.float32, path, e)
        if np.ptp(ext, axis=0).max() > 1e-6 or np.ptp(k, axis=0).max() > 1e-6:
            lf.fail(path, f"camera {cam} moves during episode {e}; an anyview store has one calibration per episode")
        key = lf.camera_key(cam, "calib")
        cal = _column(rows, key, (7,), np.float32, path, e)[0] if key in rows.column_names else None
        ext, k, where = ext[0], k[0], f"{path} episode {e}"
    if ext.shape != (4, 4) or k.shape != (4,) or not (np.all(np.isfinite(ext)) and np.all(np.isfinite(k))):
        lf.fail(where, f"camera {cam}: extrinsics must be 4x4 and intrinsics [fx, fy, cx, cy], all finite")
    cal = geo.pose_to_calib(ext).astype(np.float32) if cal is None else np.asarray(cal, np.float32)
    if cal[3] < 0:  # q and -q are one rotation; SPEC §3 stores the one with q_w >= 0
        cal = np.concatenate([cal[:3], -cal[3:]])
    try:
        geo.check_camera_pose(ext, cal, tol=1e-3)
    except ValueError as err:
        lf.fail(where, f"camera {cam}: {err}")
    return cal, ext, k


def load_episode(src: Path, info: dict, plan: Plan, row: dict, rows: pa.Table, path: Path, resize: Resize) -> dict:
    """One episode of the dataset as the arrays of a store episode."""
    e, n = row["episode_index"], row["length"]
    fps = info["fps"]
    ts = (
        _column(rows, "timestamp", (1,), np.float32, path, e)
        if "timestamp" in rows.column_names
        else np.arange(n) / fps
    )
    out: dict = {
        "state": _column(rows, lf.STATE, (9,), np.float32, path, e),
        "action": _column(rows, lf.ACTION, (9,), np.float32, path, e),
        "seed": int(row.get(lf.SEED_COLUMN, e)),
        "success": bool(row.get(lf.SUCCESS_COLUMN, True)),
    }
    if plan.object_state_dim is not None:
        out[STORE_OBJECT_STATE] = _column(rows, lf.OBJECT_STATE, (plan.object_state_dim,), np.float32, path, e)
    cams = [(plan.camera, "")] + ([(lf.CANONICAL, "canonical_")] if plan.canonical else [])
    for cam, prefix in cams:
        key = lf.image_key(cam)
        if plan.rgb_kind == "video":
            vpath = src / lf.relpath(
                info["video_path"], (row[f"videos/{key}/chunk_index"], row[f"videos/{key}/file_index"]), video_key=key
            )
            rgb = read_frames(vpath, row[f"videos/{key}/from_timestamp"] + ts, plan.size)
        else:
            rgb = _decode_images(path, rows.column(key), e)
            if rgb.shape[1:3] != plan.size:
                lf.fail(
                    path,
                    f"{key} frames of episode {e} are {rgb.shape[2]}x{rgb.shape[1]}, info.json says {plan.size[1]}x{plan.size[0]}",
                )
        if plan.depth or cam != plan.camera:
            depth = _column(rows, lf.depth_key(cam), plan.size, np.uint16, path, e)
        else:
            depth = np.zeros((n, *plan.size), np.uint16)
        cal, ext, k = _camera(plan, row, rows, cam, path, e)
        if _resizes(resize):
            rgb = np.stack([resize.rgb(im) for im in rgb])
            depth = np.stack([resize.depth(d) for d in depth])
            k = resize.intrinsics(k).astype(np.float32)
        if cam == plan.camera:
            out.update({"calib": cal, "extrinsics": ext, "intrinsics": k})
        else:
            out.update({"canonical_extrinsics": ext, "canonical_intrinsics": k})
        out[f"{prefix}rgb"], out[f"{prefix}depth"] = rgb, depth
    return out


def _resizes(resize: Resize) -> bool:
    return not (resize.h == resize.w == resize.size)


# ---------------------------------------------------------------- import


def store_attrs(src: Path, info: dict, plan: Plan, tasks: list[str], task: str | None, size: int) -> dict:
    saved = (plan.anyview or {}).get("store_attrs")
    if isinstance(saved, dict):  # an anyview export: its store's attributes, as they were
        attrs = {k: v for k, v in saved.items() if k not in STORE_KEYS_SET_BY_WRITER}
    else:
        attrs = {"task": "real", "fps": info["fps"], "view_space": "real", "robot": info.get("robot_type") or "real robot",
                 "generator": GENERATOR, "lerobot_tasks": tasks}  # fmt: skip
    attrs.update({"image_size": [size, size], "lerobot_source": str(src.resolve())})
    if task:
        attrs["task"] = task
    if not plan.depth:
        attrs["depth"] = "none"
    if plan.calibration == "none":
        attrs["calibration"] = "none"
    return attrs


def import_lerobot(src: str | Path, out: str | Path, camera: str | None = None, calibration: str | Path | None = None,
                   policy: str | None = None, task: str | None = None, image_size: int | None = None,
                   progress: bool = True) -> dict:  # fmt: skip
    """Convert the LeRobot v3.0 folder ``src`` into the new store ``out`` (layout above)."""
    src, out = Path(src), Path(out)
    if not str(out).rstrip("/").endswith(".zarr"):
        lf.fail(out, "--out must be a .zarr path")
    if out.exists():
        lf.fail(out, f"already exists; {NEVER}")
    if image_size is not None and image_size < 8:
        lf.fail(out, f"--image-size must be at least 8 pixels, got {image_size}")
    _check_policy(policy)
    info = read_info(src)
    episodes = read_episodes(src, info)
    plan = plan_import(src, info, episodes, camera, Path(calibration) if calibration else None, policy)
    h, w = plan.size
    if image_size is None and h != w:
        lf.fail(
            src,
            f"{lf.image_key(plan.camera)} is {w}x{h}, not square; pass --image-size N to centre-crop and resize to NxN",
        )
    resize = Resize(h, w, image_size or h)
    if plan.calibration_file is not None:
        from anyview.data.importer import _check_camera  # the folder importer's size check, one line

        _check_camera(plan.calibration_file, h, w, src / lf.image_key(plan.camera))
    tasks = read_tasks(src)

    bar = tqdm(total=len(episodes), desc="import", unit="ep", disable=True if not progress else None)
    with bar, staged(out, "importing", lf.LeRobotFormatError, NEVER) as tmp:
        writer = None
        by_file: dict[tuple[int, int], list[dict]] = {}
        for r in episodes:
            by_file.setdefault((r["data/chunk_index"], r["data/file_index"]), []).append(r)
        # Store episodes must be appended in order: walk the files in the order of their first episode.
        for slot, rows in sorted(by_file.items(), key=lambda kv: kv[1][0]["episode_index"]):
            path = src / lf.relpath(info["data_path"], slot)
            try:
                table = pq.read_table(path)
            except (OSError, pa.ArrowException) as err:
                lf.fail(path, f"cannot be read as parquet ({err})")
            for col in ("episode_index", "index"):
                if col not in table.column_names:
                    lf.fail(path, f"has no {col} column")
            ep_col = table.column("episode_index").to_numpy()
            for r in rows:
                e = r["episode_index"]
                sel = np.flatnonzero(ep_col == e)
                part = table.take(pa.array(sel)).sort_by("index")
                if part.num_rows != r["length"]:
                    lf.fail(
                        path,
                        f"holds {part.num_rows} rows of episode {e}, meta/episodes says its length is {r['length']}",
                    )
                idx = part.column("index").to_numpy()
                if not np.array_equal(idx, np.arange(r["dataset_from_index"], r["dataset_to_index"])):
                    lf.fail(path, f"episode {e}'s rows have index {idx[0]}..{idx[-1]}, meta/episodes says "
                            f"{r['dataset_from_index']}..{r['dataset_to_index'] - 1}")  # fmt: skip
                ep = load_episode(src, info, plan, r, part, path, resize)
                if writer is None:
                    canonical = (
                        (ep.pop("canonical_extrinsics"), ep.pop("canonical_intrinsics")) if plan.canonical else None
                    )
                    attrs = store_attrs(src, info, plan, tasks, task, resize.size)
                    writer = StoreWriter.create(tmp, attrs, canonical=canonical, object_state_dim=plan.object_state_dim)
                writer.append(ep)
                bar.update()
        open_store(tmp)  # what we wrote must pass the reader's checks before it gets the name
    return {"episodes": len(episodes), "frames": int(episodes[-1]["dataset_to_index"]), "camera": plan.camera,
            "image_size": resize.size, "recorded": plan.size, "depth": plan.depth, "calibration": plan.calibration,
            "canonical": plan.canonical}  # fmt: skip


# ---------------------------------------------------------------- command line


def run_cli(args) -> int:
    r = import_lerobot(args.src, args.out, camera=args.camera, calibration=args.calibration, policy=args.policy,
                       task=args.task, image_size=args.image_size)  # fmt: skip
    cal = {"episodes": "meta/episodes", "frames": "the per-frame camera features", "file": str(args.calibration),
           "none": "none (placeholder camera; attribute calibration: none)"}[r["calibration"]]  # fmt: skip
    depth = lf.depth_key(r["camera"]) if r["depth"] else "none (0 = invalid everywhere; attribute depth: none)"
    print(f"wrote {args.out}: {r['episodes']} episodes, {r['frames']} frames, {r['image_size']}x{r['image_size']} px "
          f"from camera {r['camera']}; calibration from {cal}; depth {depth}")  # fmt: skip
    return 0
