"""View spaces: where a free-view camera may stand, where it looks, and how wide it sees.

A view space is a union of regions of camera positions in the robot base frame — axis-aligned
boxes (the paper's "camera random position range") or spherical shells around the workspace
(:class:`Shell`: azimuth, elevation and distance ranges, the ``wide`` space) — a look-at target
with uniform jitter, and a range of vertical fields of view. Sampling one gives a :class:`Camera`: its intrinsics and
``T_cam_from_base`` in the conventions of :mod:`anyview.geometry`.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from anyview import geometry as geo
from anyview.errors import BadConfigError


@dataclass(frozen=True)
class Box:
    """Axis-aligned box ``lo <= p <= hi`` in the robot base frame (metres)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def __post_init__(self) -> None:
        if len(self.lo) != 3 or len(self.hi) != 3:
            raise BadConfigError(f"a box needs 3-D corners, got lo={self.lo} hi={self.hi}")
        if any(a > b for a, b in zip(self.lo, self.hi)):
            raise BadConfigError(f"box lo {self.lo} exceeds hi {self.hi}")

    @property
    def volume(self) -> float:
        return float(np.prod(np.subtract(self.hi, self.lo)))

    @property
    def center(self) -> np.ndarray:
        return (np.asarray(self.lo) + np.asarray(self.hi)) / 2.0

    def corners(self) -> np.ndarray:
        return np.array(list(itertools.product(*zip(self.lo, self.hi))), dtype=np.float64)

    def contains(self, p: np.ndarray) -> bool:
        return bool(np.all(p >= self.lo) and np.all(p <= self.hi))

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(self.lo, self.hi)


@dataclass(frozen=True)
class Shell:
    """Camera positions around the point ``around`` (base frame, metres): azimuth about the base
    z axis from +x (the side of the table facing the robot; +-180 is behind the robot), elevation
    above the horizontal plane through ``around``, and distance from it, each drawn uniformly
    from its range (degrees, degrees, metres)."""

    around: tuple[float, float, float]
    azimuth: tuple[float, float]
    elevation: tuple[float, float]
    distance: tuple[float, float]

    def __post_init__(self) -> None:
        (a0, a1), (e0, e1), (d0, d1) = self.azimuth, self.elevation, self.distance
        if not (-180.0 <= a0 <= a1 <= 180.0 and -90.0 <= e0 <= e1 <= 90.0 and 0.0 < d0 <= d1):
            raise BadConfigError(
                f"a shell needs -180 <= azimuth lo <= hi <= 180, -90 <= elevation lo <= hi <= 90 and "
                f"0 < distance lo <= hi; got {self.azimuth}, {self.elevation}, {self.distance}"
            )

    def point(self, azimuth: float, elevation: float, distance: float) -> np.ndarray:
        a, e = np.radians(azimuth), np.radians(elevation)
        return np.asarray(self.around, dtype=np.float64) + distance * np.array(
            [np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)]
        )

    @property
    def volume(self) -> float:
        """The sector's volume (m^3): weighs it against a view space's other regions."""
        (a0, a1), (e0, e1), (d0, d1) = self.azimuth, self.elevation, self.distance
        return float(np.radians(a1 - a0) * (np.sin(np.radians(e1)) - np.sin(np.radians(e0))) * (d1**3 - d0**3) / 3.0)

    @property
    def center(self) -> np.ndarray:
        """The camera position at the middle of every range (as a box's centre)."""
        return self.point(*(float(np.mean(r)) for r in (self.azimuth, self.elevation, self.distance)))

    def corners(self) -> np.ndarray:
        """The extreme positions (every combination of the ranges' ends, and the middle azimuth)."""
        az = (self.azimuth[0], float(np.mean(self.azimuth)), self.azimuth[1])
        return np.array([self.point(a, e, d) for a in az for e in self.elevation for d in self.distance])

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        a, e, d = (rng.uniform(*r) for r in (self.azimuth, self.elevation, self.distance))
        return self.point(a, e, d)


MUST_SEE_MARGIN = 0.02  # 1.3 px of a 64 px image
MUST_SEE_DRAWS = 1000  # a space that needs more draws than this is misconfigured, not unlucky


@dataclass(frozen=True)
class Camera:
    """One sampled free-view camera."""

    position: np.ndarray  # (3,) in the base frame
    target: np.ndarray  # (3,) the point the optical axis passes
    fovy: float  # degrees, vertical
    width: int
    height: int

    @property
    def intrinsics(self) -> np.ndarray:
        return geo.intrinsics_from_fovy(self.fovy, self.width, self.height)

    @property
    def base_from_cam(self) -> np.ndarray:
        return geo.look_at(self.position, self.target)

    @property
    def extrinsics(self) -> np.ndarray:
        """``T_cam_from_base``."""
        return geo.pose_inv(self.base_from_cam)

    @property
    def calib(self) -> np.ndarray:
        return geo.pose_to_calib(self.extrinsics)

    def project(self, points_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return geo.project_base_points(points_base, self.extrinsics, self.intrinsics)

    def sees(self, region: Box, margin: float = MUST_SEE_MARGIN) -> bool:
        """Whether the whole of ``region`` is in front of the camera and inside the image with
        ``margin`` (a fraction of its size) free at the border. The corners suffice: a box is
        convex, and so is its image under a projection it lies wholly in front of."""
        uv, z = self.project(region.corners())
        size = np.array([self.width, self.height], dtype=np.float64)
        lo, hi = margin * size - 0.5, (1.0 - margin) * size - 0.5
        return bool(np.all(z > 0.05) and np.all((uv >= lo) & (uv <= hi)))


@dataclass(frozen=True)
class ViewSpace:
    """Where free-view cameras are drawn from. All lengths in metres, the robot base frame."""

    name: str
    boxes: tuple[Box | Shell, ...]  # the regions of camera positions
    target: tuple[float, float, float]
    target_jitter: tuple[float, float, float] = (0.05, 0.05, 0.05)  # half-widths, uniform
    fovy: tuple[float, float] = (40.0, 50.0)  # degrees, uniform in [lo, hi]
    description: str = ""
    # A region every camera must see whole (its corners inside the image, MUST_SEE_MARGIN of it
    # kept free at the border): a draw that does not is drawn again from the same generator, so
    # the cameras that already see it are the ones drawn without it. None: every draw is kept.
    must_see: Box | None = None
    _weights: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.boxes:
            raise BadConfigError(f"view space {self.name!r} has no camera boxes")
        lo, hi = self.fovy
        if not 1.0 <= lo <= hi <= 150.0:
            raise BadConfigError(f"view space {self.name!r}: fovy range {self.fovy} is not in [1, 150] deg")
        if any(j < 0 for j in self.target_jitter):
            raise BadConfigError(f"view space {self.name!r}: negative target jitter {self.target_jitter}")
        vols = np.array([b.volume for b in self.boxes])
        # A flat box (volume 0, e.g. a fixed height) still gets drawn; weight it by its area.
        w = np.where(vols > 0, vols, 1e-9) if vols.sum() > 0 else np.ones(len(vols))
        object.__setattr__(self, "_weights", w / w.sum())

    def sample(self, rng: np.random.Generator, width: int, height: int) -> Camera:
        """Draw a camera: a box by volume, a point in it, a jittered target, a fovy; again while
        it does not see ``must_see``."""
        for _ in range(MUST_SEE_DRAWS):
            box = self.boxes[int(rng.choice(len(self.boxes), p=self._weights))]
            pos = box.sample(rng)
            target = np.asarray(self.target) + rng.uniform(-1.0, 1.0, 3) * np.asarray(self.target_jitter)
            fovy = float(rng.uniform(*self.fovy))
            cam = Camera(position=pos, target=target, fovy=fovy, width=width, height=height)
            if self.must_see is None or cam.sees(self.must_see):
                return cam
        raise BadConfigError(
            f"view space {self.name!r}: none of {MUST_SEE_DRAWS} cameras drawn sees the whole region "
            f"{self.must_see.lo}-{self.must_see.hi} it must see"
        )

    def validate(self, workspace: Box, width: int = 96, height: int = 96, margin: float = 0.0) -> None:
        """Reject a view space whose cameras cannot see ``workspace``.

        Checked at every corner and the centre of every camera box, for the extreme targets
        and the narrowest fovy: the camera must stand outside the workspace, the whole
        workspace must be in front of it, and the workspace centre must project inside the
        image (with ``margin`` as a fraction of the image kept free at the border).
        """
        ws_center = workspace.center
        ws_corners = workspace.corners()
        jitter = np.asarray(self.target_jitter)
        targets = [np.asarray(self.target) + s * jitter for s in itertools.product((-1, 1), repeat=3)]
        for box in self.boxes:
            for eye in np.vstack([box.corners(), box.center[None]]):
                if workspace.contains(eye):
                    raise BadConfigError(
                        f"view space {self.name!r}: camera position {np.round(eye, 3).tolist()} "
                        "lies inside the task workspace"
                    )
                for target in targets:
                    if np.linalg.norm(target - eye) < 1e-3:
                        raise BadConfigError(f"view space {self.name!r}: a camera stands on its look-at target")
                    cam = Camera(eye, target, self.fovy[0], width, height)
                    uv, z = cam.project(np.vstack([ws_corners, ws_center[None]]))
                    if np.any(z[:-1] <= 0.05):
                        raise BadConfigError(
                            f"view space {self.name!r}: from {np.round(eye, 3).tolist()} part of the "
                            "workspace is behind the camera"
                        )
                    u, v = uv[-1]
                    mu, mv = margin * width, margin * height
                    if not (mu - 0.5 <= u <= width - 0.5 - mu and mv - 0.5 <= v <= height - 0.5 - mv):
                        raise BadConfigError(
                            f"view space {self.name!r}: from {np.round(eye, 3).tolist()} looking at "
                            f"{np.round(target, 3).tolist()} the workspace centre falls outside the image"
                        )


def fixed_view(default: ViewSpace) -> ViewSpace:
    """The one-camera ``fixed`` space of a task (SPEC §5): the centre of its ``default`` space's
    first box, looking at its target without jitter, the middle of its fovy range. The rung
    against which free-view success is judged, and the STN baselines' canonical camera."""
    c = tuple(float(v) for v in default.boxes[0].center)
    f = float(np.mean(default.fovy))
    return ViewSpace(
        name="fixed", boxes=(Box(lo=c, hi=c),), target=tuple(default.target), target_jitter=(0.0, 0.0, 0.0),
        fovy=(f, f), description=f"one camera: the centre of the default box, its target, fovy {f:g} deg",
    )  # fmt: skip


# The ``wide`` space of every task (issue 35): cameras all around the workspace except behind
# the robot, low to steep, near to far, narrow lens to wide, each aimed near the workspace.
WIDE_AZIMUTH = (-120.0, 120.0)
WIDE_ELEVATION = (10.0, 75.0)
WIDE_DISTANCE = (0.7, 2.5)
WIDE_FOVY = (20.0, 60.0)


def wide_view(workspace: Box, must_see: Box | None = None) -> ViewSpace:
    """The ``wide`` space around ``workspace``: azimuth +-120 deg from the front, elevation 10-75
    deg, 0.7-2.5 m from the workspace centre, fovy 20-60 deg, aimed at the centre jittered by a
    fifth of the workspace's half-size; with ``must_see``, only the cameras that see it whole."""
    c = tuple(float(v) for v in workspace.center)
    jitter = tuple(float(v) for v in 0.2 * (np.asarray(workspace.hi) - np.asarray(workspace.lo)) / 2.0)
    return ViewSpace(
        name="wide",
        boxes=(Shell(around=c, azimuth=WIDE_AZIMUTH, elevation=WIDE_ELEVATION, distance=WIDE_DISTANCE),),
        target=c, target_jitter=jitter, fovy=WIDE_FOVY, must_see=must_see,
        description="all around the workspace but behind the robot (azimuth +-120 deg), elevation 10-75 deg, "
        "0.7-2.5 m from its centre, fovy 20-60 deg" + ("; only cameras that see the task's key region whole" if must_see else ""),
    )  # fmt: skip

