"""A calibration estimator: the camera's pose in the robot base frame from one RGB-D frame and
the robot's own state (issue 10: Cal. DP without an external calibration).

The robot is its own calibration target: the network sees where the gripper is in the image
(RGB-D, through spatial-softmax keypoints) and where it is in the base frame (the state), plus
the intrinsics, and regresses the camera centre ``c`` in the base frame and the rotation
``R_cam_from_base`` as a 6-D vector (continuous, unlike a quaternion). ``t = -R c`` then gives the
SPEC §3 calibration. Regressing the centre rather than ``t`` decouples position from rotation:
``t`` mixes both and its errors would couple. The loss is MSE on ``c`` (metres) plus MSE on the
rotation matrix (unitless, ~ angle² for small errors).

It trains through ``anyview train --policy calib_est`` (the same loop, checkpoints, DDP and
resume as the policies: its "loss" needs only what every training batch holds) on stores with
ground-truth calibrations, and no random crop: a crop moves the principal point, which the pose
would have to absorb. At evaluation :class:`RunningCalibration` averages the per-frame estimates
over an episode (the camera does not move within one), so the estimate sharpens as frames come.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from anyview import geometry as geo
from anyview.data.dataset import Normalizer
from anyview.errors import BadConfigError
from anyview.nn.encoders import RgbdEncoder, SmallCNN, StateMLP
from anyview.nn.pose import quat_to_mat, rot6d_to_mat
from anyview.policies.base import Policy, PolicyConfig

DEFAULTS = {"est_width": 48, "est_keypoints": 48, "est_hidden": 256, "est_rot_weight": 1.0}


def settings(config: PolicyConfig) -> dict:
    extra = dict(config.extra or {})
    unknown = sorted(k for k in extra if k.startswith("est_") and k not in DEFAULTS)
    if unknown:
        raise BadConfigError(f"unknown calibration-estimator settings {unknown}; known: {sorted(DEFAULTS)}")
    return {**DEFAULTS, **{k: v for k, v in extra.items() if k in DEFAULTS}}


class CalibrationEstimator(Policy):
    def __init__(self, config: PolicyConfig, normalizer: Normalizer | None = None) -> None:
        super().__init__()
        self.config = config
        self.normalizer = normalizer
        s = settings(config)
        if config.crop is not None:
            raise BadConfigError("calib_est takes no random crop: a crop moves the principal point the pose depends on")
        self.rot_weight = float(s["est_rot_weight"])
        cnn = SmallCNN(4, int(s["est_hidden"]), width=int(s["est_width"]), n_keypoints=int(s["est_keypoints"]))
        self.rgbd = RgbdEncoder(cnn)
        self.state_mlp = StateMLP(config.state_dim, 64, 64)
        h = int(s["est_hidden"])
        self.head = nn.Sequential(
            nn.Linear(cnn.out_dim + 64 + 4, h), nn.Mish(), nn.Linear(h, h), nn.Mish(), nn.Linear(h, 9)
        )

    def forward(self, obs: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """Camera centre in the base frame [B, 3] and ``R_cam_from_base`` [B, 3, 3] from the newest frame."""
        rgb, depth, state = obs["rgb"][:, -1], obs["depth"][:, -1], obs["state"][:, -1].float()
        size = float(rgb.shape[-1])
        intr = obs["intrinsics"].float() / size  # pixels scale with the image; fractions do not
        feat = torch.cat([self.rgbd(rgb, depth), self.state_mlp(state), intr], dim=-1)
        out = self.head(feat)
        return out[:, :3], rot6d_to_mat(out[:, 3:])

    def compute_loss(self, batch: dict[str, Tensor], generator: torch.Generator | None = None) -> Tensor:
        calib = batch["calib"].float()
        r_true = quat_to_mat(calib[:, 3:])
        c_true = -(r_true.transpose(-1, -2) @ calib[:, :3, None])[..., 0]  # c = -R^T t
        c, r = self(batch)
        return F.mse_loss(c, c_true) + self.rot_weight * F.mse_loss(r, r_true)

    @torch.no_grad()
    def estimate(self, obs: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        return self(obs)

    def predict_action(self, obs, generator=None):
        raise BadConfigError("calib_est estimates calibrations, not actions: give it to `anyview eval --estimator`")

    def trainable_parameters(self) -> list[nn.Parameter]:
        return list(self.parameters())


def to_calib(centre: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """SPEC §3 calibration vector of a camera centre (base frame) and ``R_cam_from_base``."""
    return geo.pose_to_calib(geo.make_pose(rot, -rot @ centre))


def project_rotation(m: np.ndarray) -> np.ndarray:
    """The rotation nearest to ``m`` (Frobenius): the mean of rotations, made a rotation again."""
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


class RunningCalibration:
    """The mean of an episode's per-frame estimates (centre: arithmetic mean; rotation: the
    projected mean of the matrices), reset at every episode."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.n = 0
        self.c_sum = np.zeros(3)
        self.r_sum = np.zeros((3, 3))

    def add(self, centre: np.ndarray, rot: np.ndarray) -> np.ndarray:
        self.n += 1
        self.c_sum += centre
        self.r_sum += rot
        return to_calib(self.c_sum / self.n, project_rotation(self.r_sum / self.n))


def calib_errors(est: np.ndarray, true: np.ndarray) -> dict[str, float]:
    """Camera-centre error (mm), rotation error (degrees) and the RMS per-component error of the
    7-vector (comparable with the Gaussian noise sigma of `anyview eval --calib-noise`)."""
    te, tt = geo.calib_to_pose(est), geo.calib_to_pose(true)
    ce = geo.pose_inv(te)[:3, 3] - geo.pose_inv(tt)[:3, 3]
    rel = te[:3, :3] @ tt[:3, :3].T
    ang = np.degrees(np.arccos(np.clip((np.trace(rel) - 1) / 2, -1.0, 1.0)))
    q = np.asarray(est, float).copy()
    if np.dot(q[3:], true[3:]) < 0:  # q and -q are the same rotation
        q[3:] = -q[3:]
    return {"centre_mm": float(1000 * np.linalg.norm(ce)), "rot_deg": float(ang),
            "rms_component": float(np.sqrt(np.mean((q - np.asarray(true, float)) ** 2)))}  # fmt: skip
