"""``anyview calibrate``: a real camera's intrinsics and ``T_cam_from_base`` from checkerboard images.

Two ways to tie the board to the robot base frame (docs/calibration.md):

- ``board_pose``: the board lies at a known pose ``T_base_from_board``; every image (or the
  ones the JSON lists) shows it there from the fixed camera. One joint PnP over all of them.
- ``hand_eye``: the board rides on the gripper (camera fixed) or stands in the world (camera
  on the gripper); the robot's pose is recorded per image. OpenCV's robot-world/hand-eye
  solver gives a start that a joint reprojection fit refines.

Without ``intrinsics`` they are estimated (``cv2.calibrateCamera``) from every image in which
the board is found, including images not tied to the base frame (the board held at other tilts).

The board frame is fixed by the squares' colours, not by the detector's corner order, which
flips on symmetric views: origin at the inner corner of a black corner square, x along the
rows of COLS corners, y along the ROWS corners, both pointing into the board from the origin,
and z = x × y pointing into the board (away from a camera that sees its printed face). When
COLS is odd, x therefore runs towards the end of the row whose corner square is white.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from anyview import geometry as geo
from anyview.errors import AnyviewError, BadConfigError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
MIN_INTRINSIC_VIEWS = 3  # Zhang's method: three views of a plane fix fx, fy, cx, cy (and skew)
MIN_HAND_EYE_VIEWS = 3  # two robot motions, about different axes
MAX_FOCAL_STD = 0.01  # relative 1-sigma of fx, fy above which the views do not pin the intrinsics
MIN_CONTRAST = 20.0  # grey levels between the board's dark and light squares for a colour decision


class CalibrationError(AnyviewError):
    """The images cannot give a calibration (too few boards found, degenerate views)."""


# ---------------------------------------------------------------- inputs


@dataclass(frozen=True)
class Board:
    """A checkerboard of ``cols`` x ``rows`` inner corners, squares of ``square`` metres."""

    cols: int
    rows: int
    square: float

    @classmethod
    def parse(cls, spec: str, square: float) -> Board:
        m = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", str(spec))
        if not m:
            raise BadConfigError(f"--board must be COLSxROWS inner corners, e.g. 9x6, got {spec!r}")
        cols, rows = int(m.group(1)), int(m.group(2))
        if cols < 3 or rows < 3:
            raise BadConfigError(f"--board {spec}: the detector needs at least 3 inner corners each way")
        if (cols + rows) % 2 == 0:
            # Turned by half a turn, such a board shows the same colours in the same places.
            raise BadConfigError(
                f"--board {spec}: with both counts {'even' if cols % 2 == 0 else 'odd'} the board looks the same "
                "turned by 180 degrees, so its pose is ambiguous; use one odd and one even count, e.g. 9x6"
            )
        if not (isinstance(square, (int, float)) and math.isfinite(square) and square > 0):
            raise BadConfigError(f"--square must be a positive length in metres, got {square}")
        if square > 1.0:
            raise BadConfigError(f"--square is in metres; {square} m squares look like millimetres")
        return cls(cols, rows, float(square))

    def object_points(self) -> np.ndarray:
        """``[rows*cols, 3]`` corners ``(i*square, j*square, 0)``, row after row (i fastest)."""
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        return np.stack([i.ravel() * self.square, j.ravel() * self.square, np.zeros(i.size)], axis=1)

    def __str__(self) -> str:
        return f"{self.cols}x{self.rows}"


@dataclass
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))

    @property
    def K(self) -> np.ndarray:
        return geo.intrinsics_to_matrix([self.fx, self.fy, self.cx, self.cy])

    def as_list(self) -> list[float]:
        return [float(self.fx), float(self.fy), float(self.cx), float(self.cy)]


def _read_json(path: str | Path, what: str) -> Any:
    p = Path(path)
    if not p.is_file():
        raise BadConfigError(f"{what} file {p} does not exist")
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise BadConfigError(f"{what} file {p} is not valid JSON ({e.msg} at line {e.lineno})") from None
    except UnicodeDecodeError:
        raise BadConfigError(f"{what} file {p} is not a text file") from None


def _as_json(spec: str | Path | dict, what: str) -> tuple[Any, str]:
    """A JSON document and the name errors call it by (a path is read; a dict is taken as is)."""
    if isinstance(spec, dict):
        return spec, what
    return _read_json(spec, what), str(spec)


def _number(obj: dict, key: str, where: str, positive: bool = True) -> float:
    v = obj.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or (positive and v <= 0):
        kind = "a positive number" if positive else "a number"
        raise BadConfigError(f"{where}: {key!r} must be {kind}, got {v!r}")
    return float(v)


def _pose(value: Any, where: str) -> np.ndarray:
    """A rigid 4x4 pose from JSON, its rotation re-orthonormalised (JSON keeps ~15 digits)."""
    try:
        t = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise BadConfigError(f"{where} must be a 4x4 matrix of numbers") from None
    if t.shape != (4, 4):
        raise BadConfigError(f"{where} must be a 4x4 matrix, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise BadConfigError(f"{where} has non-finite entries")
    if not np.allclose(t[3], [0, 0, 0, 1], atol=1e-6):
        raise BadConfigError(f"{where}: the last row must be [0, 0, 0, 1], got {t[3].tolist()}")
    r = t[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-4) or np.linalg.det(r) <= 0:
        raise BadConfigError(f"{where}: the top-left 3x3 block is not a rotation")
    u, _, vt = np.linalg.svd(r)
    return geo.make_pose(u @ vt, t[:3, 3])


def load_intrinsics(spec: str | Path | dict) -> Intrinsics:
    """``{"fx","fy","cx","cy","width","height","dist"}``, or the output of an earlier calibration."""
    obj, where = _as_json(spec, "--intrinsics")
    if not isinstance(obj, dict):
        raise BadConfigError(f"{where}: expected a JSON object with fx, fy, cx, cy, width, height")
    if "fx" not in obj and isinstance(obj.get("intrinsics"), list) and len(obj["intrinsics"]) == 4:
        obj = {**obj, **dict(zip(("fx", "fy", "cx", "cy"), obj["intrinsics"]))}
    missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in obj]
    if missing:
        raise BadConfigError(f"{where}: missing {', '.join(missing)}")
    fx, fy = _number(obj, "fx", where), _number(obj, "fy", where)
    cx, cy = _number(obj, "cx", where, positive=False), _number(obj, "cy", where, positive=False)
    w, h = _number(obj, "width", where), _number(obj, "height", where)
    if w != int(w) or h != int(h):
        raise BadConfigError(f"{where}: width and height must be whole pixels, got {w} x {h}")
    dist = obj.get("dist", [0.0] * 5)
    try:
        d = np.asarray(dist, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise BadConfigError(f"{where}: 'dist' must be a list of numbers [k1, k2, p1, p2, k3]") from None
    if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
        raise BadConfigError(f"{where}: 'dist' must hold 4, 5, 8, 12 or 14 OpenCV coefficients, got {dist!r}")
    return Intrinsics(fx, fy, cx, cy, int(w), int(h), d)


@dataclass(frozen=True)
class BoardPoseSpec:
    base_from_board: np.ndarray
    images: tuple[str, ...] | None  # None: every image shows the board at this pose


def load_board_pose(spec: str | Path | dict) -> BoardPoseSpec:
    """``{"T_base_from_board": 4x4, "images": [optional names]}``."""
    obj, where = _as_json(spec, "--board-pose")
    if not isinstance(obj, dict) or "T_base_from_board" not in obj:
        raise BadConfigError(f'{where}: expected a JSON object {{"T_base_from_board": 4x4}}')
    pose = _pose(obj["T_base_from_board"], f"{where}: T_base_from_board")
    images = obj.get("images")
    if images is not None and (not isinstance(images, list) or not all(isinstance(n, str) for n in images)):
        raise BadConfigError(f"{where}: 'images' must be a list of image file names")
    return BoardPoseSpec(pose, tuple(images) if images is not None else None)


@dataclass(frozen=True)
class HandEyeSpec:
    mount: str  # "gripper": board on the gripper, camera fixed; "world": board fixed, camera on the gripper
    poses: dict[str, np.ndarray]  # image name -> T_base_from_gripper when it was taken
    reference: np.ndarray | None  # world mount: T_base_from_gripper at which extrinsics are reported


def load_hand_eye(spec: str | Path | dict) -> HandEyeSpec:
    """``{"mount": "gripper"|"world", "poses": {"img.png": 4x4 T_base_from_gripper}, "reference_pose": 4x4}``."""
    obj, where = _as_json(spec, "--hand-eye")
    if not isinstance(obj, dict) or not isinstance(obj.get("poses"), dict):
        raise BadConfigError(f'{where}: expected a JSON object {{"mount": ..., "poses": {{"img.png": 4x4, ...}}}}')
    mount = obj.get("mount", "gripper")
    if mount not in ("gripper", "world"):
        raise BadConfigError(f"{where}: 'mount' must be 'gripper' or 'world', got {mount!r}")
    poses = {str(k): _pose(v, f"{where}: poses[{k!r}]") for k, v in obj["poses"].items()}
    ref = obj.get("reference_pose")
    if ref is not None and mount != "world":
        raise BadConfigError(f"{where}: 'reference_pose' only applies to mount 'world' (a camera on the gripper)")
    return HandEyeSpec(mount, poses, _pose(ref, f"{where}: reference_pose") if ref is not None else None)


def list_images(folder: str | Path) -> list[Path]:
    d = Path(folder)
    if not d.exists():
        raise BadConfigError(f"--images folder {d} does not exist")
    if not d.is_dir():
        raise BadConfigError(f"--images {d} is not a folder")
    files = sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise BadConfigError(f"--images folder {d} holds no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


# ---------------------------------------------------------------- detection


class _Unusable(Exception):
    """Why one image cannot be used (it is listed as rejected, not raised to the user)."""


def _find_corners(gray: np.ndarray, board: Board) -> np.ndarray | None:
    size = (board.cols, board.rows)
    # The sector-based detector is the more accurate; the classic one (with sub-pixel
    # refinement) sometimes finds a board it misses, e.g. under strong blur.
    ok, c = cv2.findChessboardCornersSB(gray, size, flags=cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY)
    if ok:
        return c.reshape(-1, 2).astype(np.float64)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, c = cv2.findChessboardCorners(gray, size, flags=flags)
    if not ok:
        return None
    # Half the smallest corner spacing, so the window never reaches the next corner.
    g = c.reshape(board.rows, board.cols, 2)
    spacing = min(np.linalg.norm(np.diff(g, axis=0), axis=-1).min(), np.linalg.norm(np.diff(g, axis=1), axis=-1).min())
    win = int(np.clip(spacing / 2 - 1, 2, 11))
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    c = cv2.cornerSubPix(gray, c, (win, win), (-1, -1), crit)
    return c.reshape(-1, 2).astype(np.float64)


def _square_means(gray: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Mean grey level inside each interior square ``[rows-1, cols-1]`` of a corner grid."""
    p00, p10 = grid[:-1, :-1], grid[:-1, 1:]
    p01, p11 = grid[1:, :-1], grid[1:, 1:]
    means = np.zeros(p00.shape[:2])
    h, w = gray.shape
    n = 0
    # Sample the middle of each square (bilinear in its four corners): clear of the edges.
    for s in (0.3, 0.5, 0.7):
        for t in (0.3, 0.5, 0.7):
            q = (1 - s) * (1 - t) * p00 + s * (1 - t) * p10 + (1 - s) * t * p01 + s * t * p11
            u = np.clip(np.rint(q[..., 0]).astype(int), 0, w - 1)
            v = np.clip(np.rint(q[..., 1]).astype(int), 0, h - 1)
            means += gray[v, u]
            n += 1
    return means / n


def order_corners(corners: np.ndarray, gray: np.ndarray, board: Board) -> np.ndarray:
    """Detected corners ``[rows*cols, 2]`` put in the board frame's order (module docstring).

    The detector may start its rows at any of the four grid corners. Mirrored orders are the
    ones whose x × y points at the camera; of the two that remain (half a turn apart), the
    right one has the black squares where the board frame puts them: the square outside the
    origin is black, so interior square (a, b) is black when a + b is even.
    """
    g = np.asarray(corners, dtype=np.float64).reshape(board.rows, board.cols, 2)
    x = g[0, -1] - g[0, 0]
    y = g[-1, 0] - g[0, 0]
    if x[0] * y[1] - x[1] * y[0] < 0:  # image u right, v down: positive means z into the image
        g = g[:, ::-1]
    means = _square_means(gray.astype(np.float64), g)
    even = (np.add.outer(np.arange(board.rows - 1), np.arange(board.cols - 1)) % 2) == 0
    dark_even, dark_odd = means[even].mean(), means[~even].mean()
    if abs(dark_even - dark_odd) < MIN_CONTRAST:
        raise _Unusable("cannot tell the dark squares from the light ones")
    if dark_even > dark_odd:
        g = g[::-1, ::-1]
    return np.ascontiguousarray(g.reshape(-1, 2))


@dataclass
class View:
    name: str
    corners: np.ndarray  # [rows*cols, 2] in board order


def detect(files: Sequence[Path], board: Board, size: tuple[int, int] | None, progress: bool = False):
    """Board corners per image; ``(views, rejected {name: reason}, image size (w, h))``.

    Images of another size than ``size`` (or, when it is None, than most of the images) are
    rejected: one camera, one resolution.
    """
    if not files:
        return [], {}, size
    from tqdm import tqdm

    grays: dict[str, np.ndarray] = {}
    rejected: dict[str, str] = {}
    for f in files:
        img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        if img is None:
            rejected[f.name] = "not a readable image"
        else:
            grays[f.name] = img
    if size is None and grays:
        size = Counter((g.shape[1], g.shape[0]) for g in grays.values()).most_common(1)[0][0]
    views = []
    for name, gray in tqdm(grays.items(), desc="calibrate: finding the board", unit="img", disable=not progress):
        if (gray.shape[1], gray.shape[0]) != size:
            rejected[name] = f"{gray.shape[1]}x{gray.shape[0]} pixels, not {size[0]}x{size[1]}"
            continue
        corners = _find_corners(gray, board)
        if corners is None:
            rejected[name] = f"no {board} board found"
            continue
        try:
            views.append(View(name, order_corners(corners, gray, board)))
        except _Unusable as e:
            rejected[name] = str(e)
    return views, rejected, size


# ---------------------------------------------------------------- solvers


def _to_pose(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    return geo.make_pose(cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3))[0], np.ravel(tvec))


def _rvec_tvec(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return cv2.Rodrigues(np.ascontiguousarray(t[:3, :3]))[0], t[:3, 3].copy()


def _project(t_cam_from_board: np.ndarray, obj: np.ndarray, intr: Intrinsics) -> np.ndarray:
    r, t = _rvec_tvec(t_cam_from_board)
    return cv2.projectPoints(obj, r, t, intr.K, intr.dist)[0].reshape(-1, 2)


def _rms(residuals: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(np.reshape(residuals, (-1, 2)) ** 2, axis=1))))


def solve_pnp(obj: np.ndarray, img: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """``T_cam_from_board`` of one view: IPPE (made for planar targets), then Levenberg-Marquardt."""
    ok, r, t = cv2.solvePnP(obj, img, intr.K, intr.dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError("OpenCV's PnP found no board pose for a detected board")
    r, t = cv2.solvePnPRefineLM(obj, img, intr.K, intr.dist, r, t)
    return _to_pose(r, t)


def estimate_intrinsics(views: list[View], board: Board, size: tuple[int, int]) -> tuple[Intrinsics, float]:
    """Zhang's calibration over every view; k3 stays 0 (few views cannot separate it from k1, k2)."""
    if len(views) < MIN_INTRINSIC_VIEWS:
        raise CalibrationError(
            f"estimating the intrinsics needs the board in at least {MIN_INTRINSIC_VIEWS} images, found it in "
            f"{len(views)}; add images or pass --intrinsics"
        )
    obj = board.object_points().astype(np.float32)
    try:
        rms, k, dist, _, _, std, _, _ = cv2.calibrateCameraExtended(
            [obj] * len(views), [v.corners.astype(np.float32) for v in views], size, None, None,
            flags=cv2.CALIB_FIX_K3,
        )  # fmt: skip
    except cv2.error:
        raise CalibrationError("OpenCV could not estimate the intrinsics from these views; pass --intrinsics") from None
    rel = np.asarray(std).ravel()[:2] / np.array([k[0, 0], k[1, 1]])
    if not np.all(np.isfinite(rel)) or rel.max() > MAX_FOCAL_STD:
        raise CalibrationError(
            f"the {len(views)} views do not pin down the focal length (uncertainty {100 * np.nanmax(rel):.1f}%): "
            "add images of the board at other tilts and distances, or pass --intrinsics"
        )
    intr = Intrinsics(k[0, 0], k[1, 1], k[0, 2], k[1, 2], size[0], size[1], np.asarray(dist, dtype=np.float64).ravel())
    return intr, float(rms)


def _exp(d: np.ndarray) -> np.ndarray:
    return geo.make_pose(cv2.Rodrigues(np.asarray(d[:3], dtype=np.float64))[0], d[3:6])


def _levenberg_marquardt(f: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, iters: int = 50) -> np.ndarray:
    """Minimise ``|f(x)|²`` (a handful of parameters; forward-difference Jacobian)."""
    x = np.asarray(x0, dtype=np.float64).copy()
    r = f(x)
    cost, lam = float(r @ r), 1e-3
    for _ in range(iters):
        eps = 1e-7
        jac = np.stack([(f(x + eps * e) - r) / eps for e in np.eye(x.size)], axis=1)
        a, g = jac.T @ jac, jac.T @ r
        while True:
            dx = -np.linalg.solve(a + lam * np.diag(np.diag(a) + 1e-12), g)
            r_new = f(x + dx)
            c_new = float(r_new @ r_new)
            if c_new < cost:
                x, r, lam = x + dx, r_new, max(lam / 10, 1e-12)
                improved, cost = cost - c_new, c_new
                break
            lam *= 10
            if lam > 1e10:
                return x
        if improved < 1e-12 * max(cost, 1e-30) or np.linalg.norm(dx) < 1e-12:
            break
    return x


def _check_rotations(motions: list[np.ndarray], where: str) -> None:
    """AX = ZB has a unique solution only for motions rotating about two different axes."""
    r0 = motions[0][:3, :3]
    axes = []
    for m in motions[1:]:
        w = geo.quat_to_rotvec(geo.mat_to_quat(r0.T @ m[:3, :3]))
        if np.linalg.norm(w) > np.deg2rad(2.0):
            axes.append(w / np.linalg.norm(w))
    s = np.linalg.svd(np.array(axes), compute_uv=False) if len(axes) >= 2 else np.zeros(2)
    if s[1] < 0.1 * max(s[0], 1e-12) or s[1] < 0.05:
        raise CalibrationError(
            f"{where}: hand-eye calibration needs robot poses that turn the gripper about at least two different "
            "axes (by more than 2 degrees); these do not"
        )


def solve_hand_eye(
    views: list[View], motions: list[np.ndarray], board: Board, intr: Intrinsics
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``Z, X`` with ``T_cam_from_board_i = Z · M_i · X`` for every view, and the residuals.

    Gripper mount: ``M_i = T_base_from_gripper_i``, ``Z = T_cam_from_base``, ``X = T_gripper_from_board``.
    World mount: ``M_i = T_gripper_from_base_i``, ``Z = T_cam_from_gripper``, ``X = T_base_from_board``.
    """
    obj = board.object_points()
    a = [solve_pnp(obj, v.corners, intr) for v in views]
    # calibrateRobotWorldHandEye solves A_i · W = Z · M_i (W = X⁻¹): "world2cam" A_i, "base2gripper" M_i.
    try:
        r_w, t_w, r_z, t_z = cv2.calibrateRobotWorldHandEye(
            [p[:3, :3] for p in a], [p[:3, 3] for p in a], [m[:3, :3] for m in motions], [m[:3, 3] for m in motions]
        )
    except cv2.error:
        raise CalibrationError("OpenCV's hand-eye solver failed on these robot poses") from None
    z0, x0 = geo.make_pose(r_z, np.ravel(t_z)), geo.pose_inv(geo.make_pose(r_w, np.ravel(t_w)))
    measured = np.concatenate([v.corners.ravel() for v in views])

    def model(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return _exp(p[:6]) @ z0, x0 @ _exp(p[6:])

    def residuals(p: np.ndarray) -> np.ndarray:
        z, x = model(p)
        return np.concatenate([_project(z @ m @ x, obj, intr).ravel() for m in motions]) - measured

    p = _levenberg_marquardt(residuals, np.zeros(12))
    z, x = model(p)
    return z, x, residuals(p)


def solve_fixed_board(views: list[View], board: Board, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """One ``T_cam_from_board`` for views all taken with the board and the camera in place."""
    obj = board.object_points()
    singles = [solve_pnp(obj, v.corners, intr) for v in views]
    start = singles[int(np.argmin([_rms(_project(t, obj, intr) - v.corners) for t, v in zip(singles, views)]))]
    r, t = _rvec_tvec(start)
    allobj = np.concatenate([obj] * len(views))
    allimg = np.concatenate([v.corners for v in views])
    ok, r, t = cv2.solvePnP(allobj, allimg, intr.K, intr.dist, r, t.reshape(3, 1), True, cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CalibrationError("the joint PnP fit over the board-pose images failed")
    pose = _to_pose(r, t)
    return pose, (_project(pose, allobj, intr) - allimg).ravel()


# ---------------------------------------------------------------- the calibration


def _names(names: Sequence[str], n: int = 5) -> str:
    return ", ".join(names[:n]) + (f" and {len(names) - n} more" if len(names) > n else "")


def calibrate(
    images: str | Path,
    board: str | Board,
    square: float | None = None,
    board_pose: str | Path | dict | None = None,
    hand_eye: str | Path | dict | None = None,
    intrinsics: str | Path | dict | None = None,
    progress: bool = False,
) -> dict:
    """The calibration of one camera (the JSON ``anyview calibrate`` writes; docs/calibration.md)."""
    if isinstance(board, str):
        if square is None:
            raise BadConfigError("the square size (--square, metres) is required")
        board = Board.parse(board, square)
    if (board_pose is None) == (hand_eye is None):
        raise BadConfigError("give exactly one of --board-pose and --hand-eye")
    files = list_images(images)
    names = {f.name for f in files}
    intr = load_intrinsics(intrinsics) if intrinsics is not None else None
    bp = load_board_pose(board_pose) if board_pose is not None else None
    he = load_hand_eye(hand_eye) if hand_eye is not None else None

    # Which images tie the board to the base frame; the others only help estimate intrinsics.
    if bp is not None:
        listed = set(bp.images) if bp.images is not None else names
        source = f"--board-pose {board_pose if not isinstance(board_pose, dict) else ''}".strip()
    else:
        listed = set(he.poses)
        source = f"--hand-eye {hand_eye if not isinstance(hand_eye, dict) else ''}".strip()
    absent = sorted(listed - names)
    if absent:
        raise BadConfigError(f"{source} names images that are not in {images}: {_names(absent)}")
    if not listed:
        raise BadConfigError(f"{source} lists no images")

    size = (intr.width, intr.height) if intr is not None else None
    # With the intrinsics given, images not tied to the robot have nothing to add.
    todo = files if intr is None else [f for f in files if f.name in listed]
    views, rejected, size = detect(todo, board, size, progress=progress)
    pose_views = [v for v in views if v.name in listed]
    need = 1 if bp is not None else MIN_HAND_EYE_VIEWS
    if len(pose_views) < need:
        why = f"; rejected: {_names([f'{n} ({r})' for n, r in rejected.items()], 3)}" if rejected else ""
        raise CalibrationError(
            f"the {board} board was found in {len(pose_views)} of the {len(listed)} images {source} ties to the "
            f"robot (need {need}){why}"
        )

    intr_rms = None
    if intr is None:
        intr, intr_rms = estimate_intrinsics(views, board, size)
        used = views
    else:
        used = pose_views
        for name in sorted(names - listed):
            rejected[name] = f"not tied to the robot by {source} (only used when estimating intrinsics)"

    out: dict[str, Any] = {}
    if bp is not None:
        cam_from_board, res = solve_fixed_board(pose_views, board, intr)
        extrinsics = cam_from_board @ geo.pose_inv(bp.base_from_board)
        out["mode"] = "board-pose"
    else:
        motions = [he.poses[v.name] for v in pose_views]
        if he.mount == "world":
            motions = [geo.pose_inv(m) for m in motions]
        _check_rotations(motions, source)
        z, x, res = solve_hand_eye(pose_views, motions, board, intr)
        out.update(mode="hand-eye", mount=he.mount)
        if he.mount == "gripper":
            extrinsics = z
            out["T_gripper_from_board"] = x.tolist()
        else:
            ref = he.reference if he.reference is not None else he.poses[pose_views[0].name]
            extrinsics = z @ geo.pose_inv(ref)
            out["T_cam_from_gripper"] = z.tolist()
            out["T_base_from_board"] = x.tolist()
    n = board.rows * board.cols
    per_image = {v.name: _rms(res[2 * n * i : 2 * n * (i + 1)]) for i, v in enumerate(pose_views)}
    used_names = sorted(v.name for v in used)
    return {
        "intrinsics": intr.as_list(),
        "extrinsics": extrinsics.tolist(),
        "calib": geo.pose_to_calib(extrinsics).tolist(),
        "reprojection_error_px": _rms(res),
        "images_used": used_names,
        "images_rejected": sorted(rejected),
        "rejected_reasons": dict(sorted(rejected.items())),
        "per_image_error_px": per_image,
        "width": int(size[0]),
        "height": int(size[1]),
        "dist": [float(d) for d in intr.dist],
        "intrinsics_source": "estimated" if intr_rms is not None else "given",
        **({"intrinsics_reprojection_error_px": intr_rms} if intr_rms is not None else {}),
        "board": {"cols": board.cols, "rows": board.rows, "square": board.square},
        **out,
    }


def run_cli(args: argparse.Namespace) -> int:
    if getattr(args, "markerless", False):
        board_args = [n for n in ("images", "board", "square", "board_pose", "hand_eye", "intrinsics") if getattr(args, n, None)]
        if board_args:
            raise BadConfigError(f"--markerless needs no board: drop --{board_args[0].replace('_', '-')}")
        from anyview.markerless import run_cli as markerless_cli

        return markerless_cli(args)
    if getattr(args, "dataset", None) or getattr(args, "recording", None):
        raise BadConfigError("--dataset and --recording are for --markerless")
    missing = [f"--{n}" for n in ("images", "board", "square") if getattr(args, n, None) is None]
    if missing:
        raise BadConfigError(f"checkerboard calibration needs {', '.join(missing)} (or --markerless --dataset STORE)")
    if not (args.board_pose or args.hand_eye):
        raise BadConfigError("checkerboard calibration needs --board-pose or --hand-eye (or --markerless --dataset STORE)")
    board = Board.parse(args.board, args.square)
    result = calibrate(
        args.images, board, board_pose=args.board_pose, hand_eye=args.hand_eye, intrinsics=args.intrinsics,
        progress=True,
    )  # fmt: skip
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    t = np.asarray(result["extrinsics"])
    cam = geo.pose_inv(t)[:3, 3]
    print(
        f"used {len(result['images_used'])} images, rejected {len(result['images_rejected'])}; reprojection error "
        f"{result['reprojection_error_px']:.3f} px; camera at {np.round(cam, 4).tolist()} m in the base frame"
    )
    by_reason: dict[str, list[str]] = {}
    for name, why in result["rejected_reasons"].items():
        by_reason.setdefault(why, []).append(name)
    for why, names in by_reason.items():
        print(f"  rejected {_names(names)}: {why}")
    print(f"wrote {out}")
    return 0
