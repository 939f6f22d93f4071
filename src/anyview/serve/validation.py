"""Client messages checked into typed requests, or a :class:`ProtocolError` naming the problem.

Everything a robot can get wrong is caught here, before a session is touched: an unknown
message type or field, a missing or malformed calibration, arrays of the wrong shape or dtype,
NaN or inf, an image of another size than the policy's. Arrays keep their values exactly as
sent (no renormalised quaternions, no dtype round trips beyond what the evaluator itself does),
so a served episode reproduces an in-process one bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from anyview import geometry as geo
from anyview.serve.protocol import ProtocolError

MESSAGE_TYPES = ("hello", "reset", "infer", "close")
ESTIMATED = "estimated"
_FLOAT = (np.float32, np.float64)


@dataclass(frozen=True)
class ObservationSpec:
    """What one ``infer`` must carry for the served policy."""

    image_size: int
    images: bool  # rgb + depth (False: a state-only policy; images sent anyway are ignored)
    state_dim: int = 9
    object_state_dim: int = 0  # > 0: a privileged policy (sim only) also needs object_state [K]

    def describe(self) -> dict:
        """The ``observations`` field of the hello reply."""
        s = self.image_size
        d: dict[str, Any] = {"state": {"dtype": "float32 | float64", "shape": [self.state_dim]}}
        if self.images:
            d["rgb"] = {"dtype": "uint8", "shape": [s, s, 3]}
            d["depth"] = {"dtype": "uint16", "shape": [s, s], "unit": "mm, 0 = invalid"}
        if self.object_state_dim:
            d["object_state"] = {"dtype": "float32 | float64", "shape": [self.object_state_dim]}
        return d


@dataclass(frozen=True)
class Reset:
    """A new episode: the camera (fixed for the episode) and the session's random stream."""

    intrinsics: np.ndarray  # [4] fx fy cx cy, pixels of the sent images
    extrinsics: np.ndarray | None  # [4,4] T_cam_from_base; None only with ``estimated``
    calib: np.ndarray | None  # [7]; None only with ``estimated``
    estimated: bool  # the policy is told the server's estimator's running estimate
    seed: int | None  # None: the server draws one (and reports it)
    n_action_steps: int | None  # None: the server's default
    calib_noise: float  # evaluation only (paper Tables 9-11): noise on the told calibration


@dataclass(frozen=True)
class Frame:
    """One control step's observation."""

    state: np.ndarray
    rgb: np.ndarray | None = None
    depth: np.ndarray | None = None
    object_state: np.ndarray | None = None


def check_fields(msg: dict, allowed: tuple[str, ...]) -> None:
    unknown = sorted(set(msg) - {"type", "id", *allowed})
    if unknown:
        raise ProtocolError(f"unknown field(s) {', '.join(map(repr, unknown))} in {msg['type']}; "
                            f"its fields: {', '.join(allowed) or 'none'}")  # fmt: skip


def _describe(v: Any) -> str:
    if isinstance(v, np.ndarray):
        return f"{v.dtype} {list(v.shape)}"
    return type(v).__name__


def _array(msg: dict, key: str, shape: tuple[int, ...], dtypes: tuple, what: str) -> np.ndarray:
    """``msg[key]`` as an array of ``shape`` and one of ``dtypes``. Small float arrays may also
    come as lists of numbers (a C++ or hand-written client); images must be typed arrays."""
    v = msg[key]
    floats = dtypes == _FLOAT
    if isinstance(v, list) and floats:
        try:
            flat = np.asarray(v, dtype=object).ravel() if v else np.zeros(0)
            ok = all(type(x) in (int, float) for x in flat)
            v = np.asarray(v, dtype=np.float64) if ok else None
        except (ValueError, TypeError, OverflowError):  # ragged nesting, huge ints
            ok = False
        if not ok:
            raise ProtocolError(f"{key} must be {what}, got a list that is not a regular array of numbers")
    if not isinstance(v, np.ndarray) or v.dtype.type not in dtypes or v.shape != shape:
        raise ProtocolError(f"{key} must be {what}, got {_describe(v)}")
    if floats and not np.all(np.isfinite(v)):
        raise ProtocolError(f"{key} contains NaN or inf")
    return v


def parse_reset(msg: dict, spec: ObservationSpec, horizon: int) -> Reset:
    check_fields(msg, ("intrinsics", "extrinsics", "calib", "seed", "n_action_steps", "calib_noise"))
    if "intrinsics" not in msg:
        raise ProtocolError("reset needs 'intrinsics' [fx, fy, cx, cy] in pixels of the images sent")
    k = _array(msg, "intrinsics", (4,), _FLOAT, "4 numbers [fx, fy, cx, cy]")
    s = spec.image_size
    if k[0] <= 0 or k[1] <= 0:
        raise ProtocolError(f"intrinsics focal lengths must be positive, got fx={k[0]:g}, fy={k[1]:g}")
    if spec.images and not (0 < k[2] < s and 0 < k[3] < s):
        raise ProtocolError(f"intrinsics principal point ({k[2]:g}, {k[3]:g}) lies outside the {s}x{s} images the "
                            "policy takes: intrinsics of another resolution? (crop/resize with anyview.geometry.crop_resize_intrinsics)")  # fmt: skip
    calib = msg.get("calib")
    if isinstance(calib, str) and calib != ESTIMATED:
        raise ProtocolError(f"calib must be 7 numbers or the string 'estimated', got {calib!r}")
    estimated = isinstance(calib, str)
    ext = cal = None
    if estimated:
        if "extrinsics" in msg:
            raise ProtocolError("calib 'estimated' and 'extrinsics' exclude each other")
    else:
        if "extrinsics" not in msg and "calib" not in msg:
            raise ProtocolError("missing calibration: reset needs 'extrinsics' (4x4 T_cam_from_base) and/or 'calib' "
                                "[tx, ty, tz, qw, qx, qy, qz], or calib='estimated'")  # fmt: skip
        if "extrinsics" in msg:
            ext = _array(msg, "extrinsics", (4, 4), _FLOAT, "a 4x4 float matrix T_cam_from_base")
        if "calib" in msg:
            cal = _array(msg, "calib", (7,), _FLOAT, "7 numbers [tx, ty, tz, qw, qx, qy, qz] or 'estimated'")
        try:
            geo.check_camera_pose(ext, cal)
        except ValueError as e:
            raise ProtocolError(str(e)) from None
        # The policy reads the 7-vector; a client that sent only one form gets the other derived.
        cal = geo.pose_to_calib(ext) if cal is None else cal
        ext = geo.calib_to_pose(cal) if ext is None else ext
    seed = msg.get("seed")
    if seed is not None and not (type(seed) is int and 0 <= seed < 2**63):
        raise ProtocolError(f"seed must be an int in [0, 2**63), got {seed!r}")
    steps = msg.get("n_action_steps")
    if steps is not None and not (type(steps) is int and 1 <= steps <= horizon):
        raise ProtocolError(f"n_action_steps must be an int in [1, {horizon}] (the policy's horizon), got {steps!r}")
    noise = msg.get("calib_noise", 0.0)
    if type(noise) not in (int, float) or not np.isfinite(noise) or noise < 0:
        raise ProtocolError(f"calib_noise must be a finite number >= 0, got {noise!r}")
    if noise and estimated:
        raise ProtocolError("calib_noise and calib 'estimated' exclude each other: the estimate is what the policy is told")
    return Reset(k, ext, cal, estimated, seed, steps, float(noise))


def parse_infer(msg: dict, spec: ObservationSpec) -> Frame:
    check_fields(msg, ("state", "rgb", "depth", *(("object_state",) if spec.object_state_dim else ())))
    s = spec.image_size
    need = ("state", "rgb", "depth") if spec.images else ("state",)
    missing = [k for k in need if k not in msg]
    if spec.object_state_dim and "object_state" not in msg:
        missing.append("object_state")
    if missing:
        raise ProtocolError(f"infer lacks {', '.join(missing)} (this policy reads {', '.join(spec.describe())})")
    state = _array(msg, "state", (spec.state_dim,), _FLOAT, f"float32/float64 [{spec.state_dim}]")
    if not spec.images:
        return Frame(state, object_state=_object_state(msg, spec))
    rgb = _array(msg, "rgb", (s, s, 3), (np.uint8,), f"uint8 [{s}, {s}, 3] (the policy's image size)")
    depth = _array(msg, "depth", (s, s), (np.uint16,), f"uint16 [{s}, {s}] in millimetres (the policy's image size)")
    return Frame(state, rgb, depth, _object_state(msg, spec))


def _object_state(msg: dict, spec: ObservationSpec) -> np.ndarray | None:
    if not spec.object_state_dim:
        return None
    return _array(msg, "object_state", (spec.object_state_dim,), _FLOAT, f"float32/float64 [{spec.object_state_dim}]")


def parse_type(msg: dict) -> str:
    t = msg["type"]
    if t not in MESSAGE_TYPES:
        raise ProtocolError(f"unknown message type {t!r}; valid types: {', '.join(MESSAGE_TYPES)}")
    return t
