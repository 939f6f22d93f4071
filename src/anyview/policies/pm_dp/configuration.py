"""pm_dp configuration: the shared :class:`PolicyConfig` with the name set.

The point-map policy's own settings live in ``PolicyConfig.extra`` (the shared config stays as
it is, as for the STN baselines), e.g. ``anyview train --policy pm_dp ... policy.extra.pm_keypoints=xyz+uv``:

- ``pm_keypoints`` (``xyz``): what each spatial-softmax attention map yields — ``xyz``, the
  expected base-frame point under it (view-invariant by construction), or ``xyz+uv``, that and
  the usual expected image-plane (u, v) of the same map;
- ``pm_relative`` (false): the points relative to the current gripper tool point (the newest
  state's xyz, metres) instead of absolute base-frame points;
- ``pm_box_lo`` / ``pm_box_hi`` (unset): the workspace box (base frame, metres) that scales the
  points into [-1, 1]: absolute points map the box onto [-1, 1]^3, relative ones are divided by
  the box's size (two points of the box differ by at most 1 per axis). ``anyview train`` fills
  it from the store's task workspace when unset, so the checkpoint carries it to evaluation;
- ``pm_clip`` (1.0): the scaled points are clamped to [-pm_clip, pm_clip] (what lies outside
  the box, e.g. a far wall, saturates at it instead of dominating the input).
- ``pm_depth`` (``sensor``): where each pixel's depth comes from — ``sensor``, the frame's depth
  image, or ``plane``, the depth at which the pixel's ray meets the table plane (computed from
  the intrinsics and the calibration alone; :func:`anyview.geometry.plane_depth`): a policy for
  cameras without depth, which still lifts its pixels into the robot frame through the
  calibration (objects on the table land where their rays meet it);
- ``pm_plane_z`` (unset: ``pm_box_lo``'s z, the workspace's floor, which is the table top in
  every task): the plane's height in the base frame, metres.
- ``pm_view`` (``camera``): ``workspace`` resamples every frame, its RGB and its point map, to
  the square window around the workspace box's projection through the told calibration
  (:mod:`anyview.nn.workspace_view`), ``pm_view_margin`` (1.1) times the projection's longer side:
  every camera, near or far, wide lens or narrow, then shows the workspace at one place and about
  one scale; ``top_down`` draws every frame's lifted points again from one orthographic camera
  looking straight down on the workspace box (:mod:`anyview.nn.top_down_view`; each cell its
  highest point, ``pm_view_fill`` (2) passes filling empty cells from their neighbours): every
  camera, from the front or the side, low or steep, then shows the table from the same place,
  with holes where it saw nothing (``pm_view_shadow`` p, training only: that share of the
  samples also lose what a random second camera would not see,
  :func:`anyview.nn.top_down_view.cast_shadows`, so that the policy meets occlusions from
  directions its cameras never took); ``camera`` keeps the camera's own framing. ``pm_view_size``
  (unset: the frame's own side) is the side of the workspace and top-down views in pixels, so a
  larger frame (a 128 px store) can feed the network the same 64 px input with more detail in it.
- ``pm_anchor`` (``none``): ``gripper`` asks the first keypoint to sit on the gripper as the
  frame shows it (an auxiliary loss, ``pm_anchor_weight`` 1.0, on its distance to the tool point
  mapped through the told calibration), and hands the network the other keypoints *relative to
  it*. A rigid calibration error moves every lifted point, the gripper's own included, by nearly
  the same offset near the workspace, so the relative keypoints survive it, and the state says
  where the gripper truly is (issue 34). Meant for training with ``calib_error``; the
  demonstrations' head then learns its target relative to the gripper too.

Of the shared fields, pm_dp reads DP's (encoder small_cnn | resnet18_gn, encoder_dim, crop,
n_obs_images, the UNet and the DDPM/DDIM settings), ``background_removal`` with its box, and
``calib_noise`` (constant schedule only): Gaussian noise on the calibration the training
batches' point maps are built with, so that the policy learns to tolerate a miscalibration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from anyview.errors import BadConfigError
from anyview.nn.point_maps import POINT_MAP_DEFAULTS, number, workspace_box
from anyview.policies.base import PolicyConfig

KEYPOINT_MODES = ("xyz", "xyz+uv")
DEPTH_SOURCES = ("sensor", "plane")
VIEWS = ("camera", "workspace", "top_down")
ANCHORS = ("none", "gripper")
PM_DEFAULTS: dict = {"pm_keypoints": "xyz", "pm_relative": False, **POINT_MAP_DEFAULTS, "pm_depth": "sensor",
                     "pm_view": "camera", "pm_view_margin": 1.1, "pm_view_size": None, "pm_view_fill": 2,
                     "pm_view_shadow": 0.0, "pm_anchor": "none", "pm_anchor_weight": 1.0}  # fmt: skip
ENCODERS = ("small_cnn", "resnet18_gn")


@dataclass
class PointMapDiffusionConfig(PolicyConfig):
    policy: str = "pm_dp"


@dataclass(frozen=True)
class PointMapSettings:
    keypoints: str
    relative: bool
    box_lo: tuple[float, float, float]
    box_hi: tuple[float, float, float]
    clip: float
    depth: str = "sensor"
    plane_z: float = 0.0  # with depth == "plane"
    view: str = "camera"
    view_margin: float = 1.1
    view_size: int | None = None  # None: the frame's own side
    view_fill: int = 2
    anchor: str = "none"
    anchor_weight: float = 1.0
    view_shadow: float = 0.0  # training only: the share of samples whose top-down views get a virtual camera's shadows

    @property
    def uv(self) -> bool:
        return self.keypoints == "xyz+uv"

    @classmethod
    def from_config(cls, config: PolicyConfig) -> PointMapSettings:
        extra = dict(config.extra or {})
        unknown = sorted(k for k in extra if k.startswith("pm_") and k not in PM_DEFAULTS)
        if unknown:
            raise BadConfigError(f"unknown point-map settings {unknown}; known: {sorted(PM_DEFAULTS)}")
        s = {**PM_DEFAULTS, **{k: v for k, v in extra.items() if k in PM_DEFAULTS}}
        if s["pm_keypoints"] not in KEYPOINT_MODES:
            raise BadConfigError(
                f"policy.extra.pm_keypoints must be one of {', '.join(KEYPOINT_MODES)}, got {s['pm_keypoints']!r}"
            )
        if not isinstance(s["pm_relative"], bool):
            raise BadConfigError(f"policy.extra.pm_relative must be true or false, got {s['pm_relative']!r}")
        lo, hi = workspace_box(s, "pm_dp")
        clip = number(s["pm_clip"])
        if not clip > 0:
            raise BadConfigError(f"policy.extra.pm_clip must be a number > 0, got {s['pm_clip']!r}")
        if config.encoder not in ENCODERS:
            raise BadConfigError(f"pm_dp's encoder must be one of {', '.join(ENCODERS)}, got {config.encoder!r}")
        if config.calib_noise < 0:
            raise BadConfigError(f"calib_noise must be >= 0, got {config.calib_noise}")
        if config.calib_noise > 0 and config.calib_noise_schedule != "constant":
            raise BadConfigError(
                f"pm_dp takes calib_noise with the constant schedule only, got {config.calib_noise_schedule!r}"
            )
        if s["pm_depth"] not in DEPTH_SOURCES:
            raise BadConfigError(
                f"policy.extra.pm_depth must be one of {', '.join(DEPTH_SOURCES)}, got {s['pm_depth']!r}"
            )
        plane_z = lo[2] if s["pm_plane_z"] is None else number(s["pm_plane_z"])
        if not math.isfinite(plane_z):
            raise BadConfigError(
                f"policy.extra.pm_plane_z must be a number (base frame, metres), got {s['pm_plane_z']!r}"
            )
        if s["pm_view"] not in VIEWS:
            raise BadConfigError(f"policy.extra.pm_view must be one of {', '.join(VIEWS)}, got {s['pm_view']!r}")
        margin = number(s["pm_view_margin"])
        if not margin >= 1.0:
            raise BadConfigError(f"policy.extra.pm_view_margin must be a number >= 1, got {s['pm_view_margin']!r}")
        view_size = s["pm_view_size"]
        if view_size is not None and (isinstance(view_size, bool) or not isinstance(view_size, int) or view_size < 8):
            raise BadConfigError(f"policy.extra.pm_view_size must be unset or a whole number >= 8, got {view_size!r}")
        if view_size is not None and s["pm_view"] == "camera":
            raise BadConfigError("policy.extra.pm_view_size sizes the workspace and top_down views; pm_view is camera")
        if view_size is not None and config.crop is not None and config.crop > view_size:
            raise BadConfigError(f"crop {config.crop} is larger than policy.extra.pm_view_size={view_size}")
        fill = s["pm_view_fill"]
        if isinstance(fill, bool) or not isinstance(fill, int) or not 0 <= fill <= 8:
            raise BadConfigError(f"policy.extra.pm_view_fill must be a whole number in 0..8, got {fill!r}")
        shadow = number(s["pm_view_shadow"])
        if not 0.0 <= shadow <= 1.0:
            raise BadConfigError(f"policy.extra.pm_view_shadow must be a number in [0, 1], got {s['pm_view_shadow']!r}")
        if shadow > 0 and s["pm_view"] != "top_down":
            raise BadConfigError(f"policy.extra.pm_view_shadow shades the top_down view; pm_view is {s['pm_view']}")
        if s["pm_anchor"] not in ANCHORS:
            raise BadConfigError(f"policy.extra.pm_anchor must be one of {', '.join(ANCHORS)}, got {s['pm_anchor']!r}")
        anchor_weight = number(s["pm_anchor_weight"])
        if not anchor_weight >= 0:
            raise BadConfigError(f"policy.extra.pm_anchor_weight must be a number >= 0, got {s['pm_anchor_weight']!r}")
        if s["pm_anchor"] != "none" and (s["pm_relative"] or config.calib_noise > 0):
            raise BadConfigError(
                "policy.extra.pm_anchor=gripper excludes pm_relative and calib_noise (train with calib_error)"
            )
        return cls(s["pm_keypoints"], s["pm_relative"], lo, hi, clip, s["pm_depth"], plane_z, s["pm_view"], margin,
                   view_size, fill, s["pm_anchor"], anchor_weight, shadow)  # fmt: skip
