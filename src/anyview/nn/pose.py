"""Batched torch versions of the pose maths the networks need (the numpy originals, with their
tests, are in :mod:`anyview.geometry`; these are checked against them in tests/test_geometry.py)."""

from __future__ import annotations

import torch
from torch import Tensor

from anyview.geometry import quat_to_mat_torch as quat_to_mat

__all__ = ["calib_to_pose", "quat_to_mat", "rot6d_to_mat"]


def calib_to_pose(calib: Tensor) -> Tensor:
    """``T_cam_from_base`` [..., 4, 4] of calibration vectors [..., 7] (anyview.geometry's layout)."""
    t = torch.zeros(*calib.shape[:-1], 4, 4, dtype=calib.dtype, device=calib.device)
    t[..., :3, :3] = quat_to_mat(calib[..., 3:])
    t[..., :3, 3] = calib[..., :3]
    t[..., 3, 3] = 1.0
    return t


def rot6d_to_mat(x: Tensor) -> Tensor:
    """Rotation matrices [..., 3, 3] from 6-D vectors [..., 6] (two columns, Gram-Schmidt;
    Zhou et al. 2019): continuous, unlike quaternions, so easy to regress."""
    a, b = x[..., :3], x[..., 3:]
    c1 = a / a.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    b = b - (c1 * b).sum(-1, keepdim=True) * c1
    c2 = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    c3 = torch.linalg.cross(c1, c2, dim=-1)
    return torch.stack([c1, c2, c3], dim=-1)
