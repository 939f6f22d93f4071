"""`anyview export STORE --format lerobot --out DIR`: a store as a LeRobotDataset v3.0 folder.

What a frame of the store becomes (docs/lerobot.md has the full table)::

    data/rgb [H,W,3]            observation.images.free_view    video (MP4), one file per ~200 MB
    data/depth [H,W] uint16 mm  observation.depth.free_view     uint16 [H, W] in the parquet
    data/state, data/action     observation.state, action       float32 [9], named (SPEC §3)
    meta/calib, extrinsics,     camera.free_view.calib | .extrinsics | .intrinsics: per frame,
      intrinsics (per episode)  and camera/free_view/... columns of meta/episodes: per episode
    data/object_state           sim.object_state                float32 [K] (privileged, sim-only)
    canonical view (optional)   observation.images.canonical, observation.depth.canonical, camera.canonical.*

meta/episodes also keeps each episode's ``anyview/seed`` and ``anyview/success``, and
meta/anyview.json the store's attributes, so `anyview import --format lerobot` gives the store
back. Everything is written into a hidden folder beside DIR, the videos are decoded again and
checked frame by frame (their PSNR against the store is reported), and only then is the folder
renamed to DIR: a refused or interrupted export leaves nothing behind.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import zarr
from tqdm import tqdm

import anyview
from anyview import geometry as geo
from anyview.data import lerobot_format as lf
from anyview.data import lerobot_stats as ls
from anyview.data.staging import staged
from anyview.data.lerobot_video import VideoCodec, VideoWriter, read_frames, video_info
from anyview.data.store import OBJECT_STATE as STORE_OBJECT_STATE
from anyview.data.store import has_canonical, object_state_dim, open_store

task_description = lf.task_description  # the export's name for it (tests, older callers)

MB = 1024**2
ANYVIEW_JSON = "meta/anyview.json"
NEVER = "export never overwrites: choose another --out or delete it"
PARQUET_COMPRESSION = "zstd"  # a third smaller than LeRobot's snappy on depth maps; every reader has it


@dataclass(frozen=True)
class Camera:
    """One camera of the store: where its frames are and whose calibration they carry."""

    name: str
    rgb: str  # the store's array keys
    depth: str
    canonical: bool  # one fixed camera for the whole store (meta/canonical_*), not one per episode

    def calibration(self, root: zarr.Group, e: int) -> dict[str, np.ndarray]:
        if self.canonical:
            ext = np.asarray(root["meta/canonical_extrinsics"][...], np.float32)
            k = np.asarray(root["meta/canonical_intrinsics"][...], np.float32)
            return {"calib": geo.pose_to_calib(ext).astype(np.float32), "extrinsics": ext, "intrinsics": k}
        return {w: np.asarray(root[f"meta/{w}"][e], np.float32) for w in ("calib", "extrinsics", "intrinsics")}


# Each camera's per-frame calibration features: shape and names.
CALIBRATION = {
    "calib": ((7,), lf.CALIB_NAMES),
    "extrinsics": ((4, 4), lf.EXTRINSICS_NAMES),
    "intrinsics": ((4,), lf.INTRINSICS_NAMES),
}


def cameras_of(root: zarr.Group) -> list[Camera]:
    cams = [Camera(lf.CAMERA, "data/rgb", "data/depth", False)]
    if has_canonical(root):
        cams.append(Camera(lf.CANONICAL, "data/canonical_rgb", "data/canonical_depth", True))
    return cams


def build_features(cams: list[Camera], h: int, w: int, k_obj: int | None) -> dict:
    """info.json's features, in the order of the parquet's columns (videos first, as LeRobot)."""
    f: dict = {}
    for cam in cams:
        f[lf.image_key(cam.name)] = {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"]}
        f[lf.depth_key(cam.name)] = {"dtype": "uint16", "shape": [h, w], "names": ["height", "width"]}
    f[lf.STATE] = {"dtype": "float32", "shape": [9], "names": list(lf.STATE_NAMES)}
    f[lf.ACTION] = {"dtype": "float32", "shape": [9], "names": list(lf.STATE_NAMES)}
    for cam in cams:
        for what, (shape, names) in CALIBRATION.items():
            f[lf.camera_key(cam.name, what)] = {"dtype": "float32", "shape": list(shape), "names": list(names)}
    if k_obj is not None:
        f[lf.OBJECT_STATE] = {"dtype": "float32", "shape": [k_obj], "names": None}
    return {**f, **{k: dict(v) for k, v in lf.DEFAULT_FEATURES.items()}}


# ---------------------------------------------------------------- file writers


@dataclass
class DataFiles:
    """data/chunk-*/file-*.parquet: one row group per episode, a new file past the size limit."""

    root: Path
    schema: pa.Schema
    limit: int  # bytes
    slot: lf.FileSlot = field(default_factory=lf.FileSlot)
    _writer: pq.ParquetWriter | None = None
    _bytes: int = 0  # uncompressed: more than on disk, so files stay under the limit

    def write(self, table: pa.Table) -> tuple[int, int]:
        if self._writer is not None and self._bytes + table.nbytes > self.limit:
            self.close()
            self.slot.advance()
        if self._writer is None:
            path = self.root / lf.relpath(lf.DATA_PATH, self.slot)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._writer, self._bytes = pq.ParquetWriter(path, self.schema, compression=PARQUET_COMPRESSION), 0
        self._writer.write_table(table)
        self._bytes += table.nbytes
        return self.slot.chunk, self.slot.file

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


@dataclass
class VideoFiles:
    """videos/<key>/chunk-*/file-*.mp4 of one camera; an episode starts where the last one ended."""

    root: Path
    key: str
    size: tuple[int, int]
    fps: int
    codec: VideoCodec
    limit: int  # bytes
    slot: lf.FileSlot = field(default_factory=lf.FileSlot)
    paths: list[Path] = field(default_factory=list)
    _writer: VideoWriter | None = None

    def write(self, frames: np.ndarray) -> dict:
        w = self._writer
        if w is not None and w.frames and w.bytes + w.bytes / w.frames * len(frames) > self.limit:
            self.close()
            self.slot.advance()
        if self._writer is None:
            path = self.root / lf.relpath(lf.VIDEO_PATH, self.slot, video_key=self.key)
            self._writer = VideoWriter(path, *self.size, self.fps, self.codec)
            self.paths.append(path)
        start = self._writer.seconds
        self._writer.write(frames)
        return {
            f"videos/{self.key}/chunk_index": self.slot.chunk,
            f"videos/{self.key}/file_index": self.slot.file,
            f"videos/{self.key}/from_timestamp": start,
            f"videos/{self.key}/to_timestamp": self._writer.seconds,
        }

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def write_episodes(root: Path, rows: list[dict], limit: int) -> None:
    """meta/episodes/chunk-*/file-*.parquet, rolled over like the data files."""
    schema = pa.Table.from_pylist(rows[:1]).schema
    for i, name in enumerate(schema.names):  # the calibration columns stay float32, as stored
        if name.startswith("camera/"):
            t = pa.list_(pa.list_(pa.float32())) if name.endswith("/extrinsics") else pa.list_(pa.float32())
            schema = schema.set(i, pa.field(name, t))
    slot, batch, size = lf.FileSlot(), [], 0
    for row in rows:
        row_bytes = len(json.dumps(row))  # a rough size: a file holds thousands of episodes
        if batch and size + row_bytes > limit:
            _write_episode_file(root, slot, batch, schema)
            slot.advance()
            batch, size = [], 0
        row.update({"meta/episodes/chunk_index": slot.chunk, "meta/episodes/file_index": slot.file})
        batch.append(row)
        size += row_bytes
    _write_episode_file(root, slot, batch, schema)


def _write_episode_file(root: Path, slot: lf.FileSlot, rows: list[dict], schema: pa.Schema) -> None:
    schema = schema.append(pa.field("meta/episodes/chunk_index", pa.int64())).append(
        pa.field("meta/episodes/file_index", pa.int64())
    )
    path = root / lf.relpath(lf.EPISODES_PATH, slot)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows, schema=schema), path, compression=PARQUET_COMPRESSION)


def write_tasks(root: Path, tasks: list[str]) -> None:
    """meta/tasks.parquet as pandas writes LeRobot's DataFrame: the task string is the index."""
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
            {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "attributes": {},
        "creator": {"library": "pyarrow", "version": pa.__version__},
    }  # fmt: skip
    schema = pa.schema(
        [("task_index", pa.int64()), ("__index_level_0__", pa.string())], metadata={"pandas": json.dumps(pandas_meta)}
    )
    table = pa.table({"task_index": list(range(len(tasks))), "__index_level_0__": tasks}, schema=schema)
    pq.write_table(table, root / lf.TASKS_PATH)


# ---------------------------------------------------------------- export


def _frame_table(schema: pa.Schema, columns: dict[str, np.ndarray]) -> pa.Table:
    return pa.Table.from_arrays([lf.to_arrow(columns[f.name], f) for f in schema], schema=schema)


def _psnr(sq_err: float, n: int) -> float:
    return math.inf if sq_err == 0 else 10 * math.log10(255.0**2 / (sq_err / n))


def export_lerobot(store: str | Path, out: str | Path, repo_id: str | None = None, codec: VideoCodec | None = None,
                   progress: bool = True) -> dict:  # fmt: skip
    """Write the store as a LeRobotDataset v3.0 folder ``out``; returns a summary with the PSNR."""
    store, out, codec = Path(store), Path(out), codec or VideoCodec()
    if out.exists():
        lf.fail(out, f"already exists; {NEVER}")
    root = open_store(store)
    attrs = dict(root.attrs)
    ends = np.asarray(root["meta/episode_ends"][:], dtype=np.int64)
    if not len(ends):
        lf.fail(store, "holds no episodes")
    h, w = (int(x) for x in attrs["image_size"])
    fps = attrs.get("fps", 10)
    if not float(fps).is_integer() or fps <= 0:
        lf.fail(store, f"fps is {fps}: LeRobot datasets have a whole number of frames per second")
    fps = int(fps)
    codec.check(h, w, store)
    repo_id = repo_id or f"anyview/{store.name.removesuffix('.zarr')}"
    cams, k_obj = cameras_of(root), object_state_dim(root)
    features = build_features(cams, h, w, k_obj)
    schema = lf.data_schema(features)
    task = lf.task_description(attrs.get("task"))

    # disable=None: no bar when stderr is not a terminal, so a refusal stays one line there.
    bar = tqdm(range(len(ends)), desc="export", unit="ep", disable=True if not progress else None)
    with bar, staged(out, "exporting", lf.LeRobotFormatError, NEVER) as tmp:
        # MB read at run time: a test makes it small to see files roll over.
        data = DataFiles(tmp, schema, lf.DATA_FILES_SIZE_IN_MB * MB)
        videos = {
            cam.name: VideoFiles(tmp, lf.image_key(cam.name), (h, w), fps, codec, lf.VIDEO_FILES_SIZE_IN_MB * MB)
            for cam in cams
        }
        rows, ep_stats = [], []
        for e in bar:
            a, b = (int(ends[e - 1]) if e else 0), int(ends[e])
            n = b - a
            cols: dict[str, np.ndarray] = {
                lf.STATE: root["data/state"][a:b], lf.ACTION: root["data/action"][a:b],
                "timestamp": (np.arange(n) / fps).astype(np.float32), "frame_index": np.arange(n, dtype=np.int64),
                "episode_index": np.full(n, e, np.int64), "index": np.arange(a, b, dtype=np.int64),
                "task_index": np.zeros(n, np.int64),
            }  # fmt: skip
            if k_obj is not None:
                cols[lf.OBJECT_STATE] = root[f"data/{STORE_OBJECT_STATE}"][a:b]
            row: dict = {"episode_index": e, "tasks": [task], "length": n}
            stats: dict[str, ls.Stats] = {}
            video_rows: dict = {}
            cam_rows: dict = {}
            for cam in cams:
                rgb = root[cam.rgb][a:b]
                video_rows.update(videos[cam.name].write(rgb))
                stats[lf.image_key(cam.name)] = ls.feature_stats(rgb, video=True)
                cols[lf.depth_key(cam.name)] = root[cam.depth][a:b]
                for what, value in cam.calibration(root, e).items():
                    cols[lf.camera_key(cam.name, what)] = np.broadcast_to(value, (n, *value.shape))
                    cam_rows[lf.camera_column(cam.name, what)] = value.tolist()
            stats.update({k: ls.feature_stats(v) for k, v in cols.items()})
            chunk, file = data.write(_frame_table(schema, cols))
            row.update(
                {"data/chunk_index": chunk, "data/file_index": file, "dataset_from_index": a, "dataset_to_index": b}
            )
            row.update(video_rows)
            row.update(cam_rows)
            row.update({lf.SEED_COLUMN: int(root["meta/seed"][e]), lf.SUCCESS_COLUMN: bool(root["meta/success"][e])})
            row.update(ls.episode_columns({k: stats[k] for k in features if k in stats}))
            rows.append(row)
            ep_stats.append(stats)
        data.close()
        for v in videos.values():
            v.close()
        bar.close()

        write_episodes(tmp, rows, lf.DATA_FILES_SIZE_IN_MB * MB)
        write_tasks(tmp, [task])
        for cam in cams:
            features[lf.image_key(cam.name)]["info"] = video_info(videos[cam.name].paths[0])
        info = {
            "codebase_version": lf.CODEBASE_VERSION, "robot_type": attrs.get("robot"), "total_episodes": len(ends),
            "total_frames": int(ends[-1]), "total_tasks": 1, "chunks_size": lf.CHUNKS_SIZE,
            "data_files_size_in_mb": lf.DATA_FILES_SIZE_IN_MB, "video_files_size_in_mb": lf.VIDEO_FILES_SIZE_IN_MB,
            "fps": fps, "splits": {"train": f"0:{len(ends)}"}, "data_path": lf.DATA_PATH, "video_path": lf.VIDEO_PATH,
            "features": features,
        }  # fmt: skip
        lf.write_json(tmp / lf.INFO_PATH, info)
        stats = {k: ls.aggregate([s[k] for s in ep_stats]) for k in features}
        lf.write_json(tmp / lf.STATS_PATH, ls.to_json(stats))
        lf.write_json(tmp / ANYVIEW_JSON, anyview_json(store, attrs, repo_id, cams, codec))
        (tmp / "README.md").write_text(dataset_card(repo_id, info, attrs, task, out))
        psnr = verify_videos(tmp, root, rows, cams, ends, fps)
    return {"episodes": len(ends), "frames": int(ends[-1]), "repo_id": repo_id, "psnr_db": psnr, "codec": codec,
            "cameras": [c.name for c in cams]}  # fmt: skip


def verify_videos(
    tmp: Path, root: zarr.Group, rows: list[dict], cams: list[Camera], ends: np.ndarray, fps: int
) -> dict[str, float]:
    """Decode every episode's frames as LeRobot finds them (by time, within its tolerance) and
    compare them with the store: the export's RGB PSNR per camera, in dB."""
    psnr = {}
    for cam in cams:
        key, sq, count = lf.image_key(cam.name), 0.0, 0
        for e, row in enumerate(rows):
            a, b = (int(ends[e - 1]) if e else 0), int(ends[e])
            path = tmp / lf.relpath(
                lf.VIDEO_PATH, (row[f"videos/{key}/chunk_index"], row[f"videos/{key}/file_index"]), video_key=key
            )
            times = row[f"videos/{key}/from_timestamp"] + (np.arange(b - a) / fps).astype(np.float32)
            got = read_frames(path, times).astype(np.float64)
            sq += float(((got - root[cam.rgb][a:b]) ** 2).sum())
            count += got.size
        psnr[cam.name] = _psnr(sq, count)
    return psnr


def anyview_json(store: Path, attrs: dict, repo_id: str, cams: list[Camera], codec: VideoCodec) -> dict:
    """meta/anyview.json: what LeRobot's files have no place for, and what import restores."""
    return {
        "format": 1,
        "exported_by": f"anyview {anyview.__version__}",
        "source_store": str(store.resolve()),
        "repo_id": repo_id,
        "store_attrs": attrs,
        "cameras": [c.name for c in cams],
        "video": {"vcodec": codec.vcodec, "pix_fmt": codec.pix_fmt, "crf": codec.crf, "g": codec.g},
        "conventions": {
            "base_frame": "robot base: x forward, z up; every pose is in it",
            "camera_frame": "OpenCV: x right, y down, z along the optical axis",
            "extrinsics": "T_cam_from_base, 4x4: p_cam = R p_base + t",
            "calib": "[t_x, t_y, t_z, q_w, q_x, q_y, q_z] of T_cam_from_base, q_w >= 0",
            "intrinsics": "[f_x, f_y, c_x, c_y] in pixels of the stored image, pixel (0,0) top-left",
            "depth": "uint16 millimetres of z-depth along the optical axis, 0 = invalid",
            "state": "[x, y, z, q_w, q_x, q_y, q_z, g_left, g_right]: end-effector pose in the base frame, finger joints",
            "action": "the commanded absolute target, same layout as the state",
        },
    }


def dataset_card(repo_id: str, info: dict, attrs: dict, task: str, out: Path) -> str:
    """README.md: the front matter the Hub reads (as LeRobot's card), then how to load it."""
    return f"""---
task_categories:
- robotics
tags:
- LeRobot
- anyview
configs:
- config_name: default
  data_files: data/*/*.parquet
---

# {repo_id}

Exported by anyview {anyview.__version__} from a free-view store (task `{attrs.get("task")}`: "{task}"):
{info["total_episodes"]} episodes, {info["total_frames"]} frames at {info["fps"]} Hz, each episode seen by its own
calibrated camera. LeRobotDataset v3.0; load it with

```python
from lerobot.datasets.lerobot_dataset import LeRobotDataset
ds = LeRobotDataset("{repo_id}", root="{out}")
```

Per frame: `observation.images.{lf.CAMERA}` (video), `observation.depth.{lf.CAMERA}` (uint16 millimetres, 0 = invalid),
`observation.state` and `action` (end-effector pose + fingers in the robot base frame), and the camera's
`camera.{lf.CAMERA}.calib` / `.extrinsics` (T_cam_from_base, OpenCV camera frame) / `.intrinsics` ([fx, fy, cx, cy]).
The same calibration is in the `camera/{lf.CAMERA}/...` columns of meta/episodes, one row per episode.
meta/anyview.json lists the conventions.
"""


# ---------------------------------------------------------------- command line


def run_cli(args) -> int:
    if args.format == "folder":
        from anyview.data.importer import export_folder

        print(f"wrote {export_folder(args.dataset, args.out)}: the recordings-folder layout of docs/real_robot.md")
        return 0
    codec = VideoCodec(vcodec=args.vcodec, pix_fmt=args.pix_fmt, crf=args.crf)
    r = export_lerobot(args.dataset, args.out, repo_id=args.repo_id, codec=codec)
    psnr = ", ".join(f"{cam} {v:.1f} dB" for cam, v in r["psnr_db"].items())
    print(f"wrote {args.out}: LeRobotDataset v3.0, {r['episodes']} episodes, {r['frames']} frames; RGB as "
          f"{codec.vcodec} {codec.pix_fmt} crf {codec.crf}, PSNR {psnr}. "
          f"Load with LeRobotDataset({r['repo_id']!r}, root={str(args.out)!r})")  # fmt: skip
    return 0
