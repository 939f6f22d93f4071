"""The LeRobotDataset v3.0 layout as anyview writes and reads it (docs/lerobot.md).

What LeRobot 0.4.x expects, learnt from its ``lerobot.datasets`` code (``utils.py``,
``lerobot_dataset.py``, ``video_utils.py`` and the v2.1 -> v3.0 conversion script)::

    DIR/meta/info.json                               codebase_version "v3.0", fps, features, paths
    DIR/meta/stats.json                              per-feature min/max/mean/std/count/q01..q99
    DIR/meta/tasks.parquet                           task strings (the pandas index) -> task_index
    DIR/meta/episodes/chunk-000/file-000.parquet     one row per episode: length, frame range,
                                                     where its rows and video frames are, stats
    DIR/data/chunk-000/file-000.parquet              one row per frame (every non-video feature)
    DIR/videos/<video key>/chunk-000/file-000.mp4    the episodes' frames one after another

Files roll over to file-001, ... past a size limit and to chunk-001 after 1,000 files; an
episode never spans two files. This module holds what export and import share: names, paths,
the parquet column types LeRobot's ``datasets`` loader casts to, and the one error type.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from anyview.errors import AnyviewError

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk folder (LeRobot's DEFAULT_CHUNK_SIZE)
DATA_FILES_SIZE_IN_MB = 100  # LeRobot's defaults: a new file past these sizes
VIDEO_FILES_SIZE_IN_MB = 200
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = EPISODES_DIR + "/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
# The keys every v3.0 info.json has (LeRobot's create_empty_dataset_info).
INFO_KEYS = ("codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks", "chunks_size",
             "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits", "data_path", "video_path",
             "features")  # fmt: skip
# Every frame's bookkeeping columns, appended after the dataset's own features (as LeRobot does).
DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}

# anyview's names. The episode's (free-view, calibrated) camera and, in --canonical-view stores,
# the fixed canonical one. Calibration and the privileged object poses live outside
# `observation.*`: LeRobot types every `observation.*` feature as policy input (state), and
# neither is an observation a deployed policy has unless it asks for it.
CAMERA = "free_view"
CANONICAL = "canonical"
STATE = "observation.state"
ACTION = "action"
OBJECT_STATE = "sim.object_state"
STATE_NAMES = ["eef_x", "eef_y", "eef_z", "q_w", "q_x", "q_y", "q_z", "g_left", "g_right"]  # SPEC §3
CALIB_NAMES = ["t_x", "t_y", "t_z", "q_w", "q_x", "q_y", "q_z"]
INTRINSICS_NAMES = ["f_x", "f_y", "c_x", "c_y"]
EXTRINSICS_NAMES = ["row", "col"]
ANYVIEW_KEY = "anyview"  # our section of info.json: the store's attributes, units, conventions
SEED_COLUMN = "anyview/seed"  # per-episode columns of meta/episodes beside LeRobot's own
SUCCESS_COLUMN = "anyview/success"


def task_description(task: str | None) -> str:
    """The task string LeRobot policies are told (meta/tasks.parquet, and the LeRobot env
    plug-in at eval): the registered task's description."""
    from anyview.sim.tasks import TASKS  # a registry lookup; loads no simulator

    return TASKS[task].description if task in TASKS else str(task or "unknown task")


def image_key(camera: str) -> str:
    return f"observation.images.{camera}"


def depth_key(camera: str) -> str:
    # Not observation.images.*: LeRobot requires (3, 1, 1) stats of every key holding "image".
    return f"observation.depth.{camera}"


def camera_key(camera: str, what: str) -> str:
    """Per-frame calibration feature: camera.<camera>.calib | .extrinsics | .intrinsics."""
    return f"camera.{camera}.{what}"


def camera_column(camera: str, what: str) -> str:
    """The same, as a per-episode column of meta/episodes (the layout of any4lerobot#95)."""
    return f"camera/{camera}/{what}"


class LeRobotFormatError(AnyviewError):
    """A LeRobot folder (or a store to export) that cannot be converted; one line, naming the file."""


def fail(path: Path | str, msg: str):
    raise LeRobotFormatError(f"{path}: {msg}")


# ---------------------------------------------------------------- files


@dataclass
class FileSlot:
    """Which chunk-NNN/file-NNN a writer is filling; ``advance`` opens the next one."""

    chunk: int = 0
    file: int = 0

    def advance(self) -> None:
        self.chunk, self.file = (self.chunk + 1, 0) if self.file == CHUNKS_SIZE - 1 else (self.chunk, self.file + 1)


def relpath(pattern: str, slot: FileSlot | tuple[int, int], **kw) -> str:
    chunk, file = (slot.chunk, slot.file) if isinstance(slot, FileSlot) else slot
    return pattern.format(chunk_index=chunk, file_index=file, **kw)


def write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=4, ensure_ascii=False))


# ---------------------------------------------------------------- parquet column types

_ARROW = {"float32": pa.float32(), "float64": pa.float64(), "int64": pa.int64(), "int32": pa.int32(),
          "int16": pa.int16(), "int8": pa.int8(), "uint16": pa.uint16(), "uint8": pa.uint8(), "bool": pa.bool_(),
          "string": pa.string()}  # fmt: skip
_ARRAY_ND = {2: "Array2D", 3: "Array3D", 4: "Array4D", 5: "Array5D"}


def arrow_field(name: str, ft: dict) -> pa.Field:
    """The parquet column of a non-video feature, typed as the ``datasets`` library stores it
    (LeRobot loads data/ with ``datasets.Dataset.from_parquet``): a scalar for shape [1], a
    fixed-size list for [n], nested lists tagged as an ArrayND extension for 2-D and up."""
    shape, base = list(ft["shape"]), _ARROW[ft["dtype"]]
    if shape == [1]:
        return pa.field(name, base)
    if len(shape) == 1:
        return pa.field(name, pa.list_(base, shape[0]))
    t = base
    for _ in shape:
        t = pa.list_(t)
    ext = f"datasets.features.features.{_ARRAY_ND[len(shape)]}ExtensionType"
    meta = {"ARROW:extension:name": ext, "ARROW:extension:metadata": json.dumps([shape, ft["dtype"]])}
    return pa.field(name, t, metadata=meta)


def hf_feature(ft: dict) -> dict:
    """The feature as ``datasets.Features.to_dict`` writes it into the parquet's schema metadata."""
    shape = list(ft["shape"])
    if shape == [1]:
        return {"dtype": ft["dtype"], "_type": "Value"}
    if len(shape) == 1:
        return {"feature": {"dtype": ft["dtype"], "_type": "Value"}, "length": shape[0], "_type": "List"}
    return {"shape": shape, "dtype": ft["dtype"], "_type": _ARRAY_ND[len(shape)]}


def data_schema(features: dict) -> pa.Schema:
    cols = {k: ft for k, ft in features.items() if ft["dtype"] != "video"}
    meta = {"huggingface": json.dumps({"info": {"features": {k: hf_feature(ft) for k, ft in cols.items()}}})}
    return pa.schema([arrow_field(k, ft) for k, ft in cols.items()], metadata=meta)


def to_arrow(values: np.ndarray, field: pa.Field) -> pa.Array:
    """[n, *shape] numbers -> the column ``field`` describes, without a Python list per value."""
    values = np.ascontiguousarray(values)
    n = len(values)
    t = field.type
    if not pa.types.is_list(t) and not pa.types.is_fixed_size_list(t):
        return pa.array(values.reshape(n), type=t)
    inner = pa.array(values.reshape(-1), type=_leaf(t))
    dims = list(values.shape[1:])
    # Build from the innermost list out: each level groups dims[k] items of the level inside it.
    for k in range(len(dims) - 1, -1, -1):
        level = _level(t, k)
        count = int(np.prod(dims[:k], dtype=np.int64)) * n
        if pa.types.is_fixed_size_list(level):
            inner = pa.FixedSizeListArray.from_arrays(inner, type=level)
        else:
            offsets = pa.array(np.arange(count + 1, dtype=np.int32) * dims[k])
            inner = pa.ListArray.from_arrays(offsets, inner, type=level)
    return inner


def _leaf(t: pa.DataType) -> pa.DataType:
    while pa.types.is_list(t) or pa.types.is_fixed_size_list(t):
        t = t.value_type
    return t


def _level(t: pa.DataType, k: int) -> pa.DataType:
    for _ in range(k):
        t = t.value_type
    return t


def from_arrow(column: pa.ChunkedArray | pa.Array, shape: tuple[int, ...], dtype) -> np.ndarray | None:
    """A column of (nested) lists -> numbers [n, *shape] (shape [1]: [n]); None when a value is
    missing or the lists are not of that shape (a ragged row is refused, not reshaped)."""
    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    if isinstance(arr.type, pa.ExtensionType):
        arr = arr.storage
    if arr.null_count:
        return None
    n = len(arr)
    want = () if tuple(shape) in ((1,), ()) else tuple(shape)
    for d in want:
        if pa.types.is_fixed_size_list(arr.type):
            if arr.type.list_size != d:
                return None
        elif pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type):
            lengths = pc.list_value_length(arr).to_numpy(zero_copy_only=False)
            if arr.null_count or not np.all(lengths == d):
                return None
        else:
            return None
        arr = arr.flatten()
    if arr.null_count or pa.types.is_nested(arr.type):
        return None
    return arr.to_numpy(zero_copy_only=False).reshape((n, *want)).astype(dtype, copy=False)
