"""Policy registry: one name per policy, built from a :class:`PolicyConfig` and a normaliser."""

from __future__ import annotations

from anyview.data.dataset import Normalizer
from anyview.errors import UnknownNameError
from anyview.policies.act.modeling import ACTPolicy
from anyview.policies.base import Policy, PolicyConfig
from anyview.policies.bct.modeling import BCTransformerPolicy
from anyview.policies.cal_dp.modeling import CalibrationDiffusionPolicy
from anyview.policies.calib_est.modeling import CalibrationEstimator
from anyview.policies.dp.modeling import DiffusionPolicy
from anyview.policies.dp3.modeling import DP3Policy
from anyview.policies.pm_dp.modeling import PointMapDiffusionPolicy
from anyview.policies.stn.modeling import STNBCTPolicy, STNDiffusionPolicy

# The diffusion / flow family (DP's network, with or without the calibration twin) and the
# SPEC §7 baselines. BC-T and ACT predict deterministically (their generator is unused).
DIFFUSION_POLICIES = ("dp", "cal_dp", "fp", "cal_fp")
BASELINES = {"bct": BCTransformerPolicy, "act": ACTPolicy, "dp3": DP3Policy}
# ManiWhere's spatial transformer on DP / BC-T (paper A.5): baselines too, listed apart because
# they train only on stores with canonical-view frames (`anyview generate --canonical-view`).
STN_POLICIES = {"stn_dp": STNDiffusionPolicy, "stn_bct": STNBCTPolicy}
# DP seeing in the robot's frame: RGB + each pixel's base-frame point from depth, intrinsics and
# the told calibration, read by view-invariant XYZ keypoints (one stage, the diffusion objective).
POINT_MAP_POLICIES = {"pm_dp": PointMapDiffusionPolicy}
# Trained by `anyview train` like a policy, but it estimates the calibration (issue 10) and is
# given to `anyview eval --estimator`, not evaluated as a policy.
ESTIMATORS = {"calib_est": CalibrationEstimator}
POLICIES = (*DIFFUSION_POLICIES, *POINT_MAP_POLICIES, *BASELINES, *STN_POLICIES)
TRAINABLE = (*POLICIES, *ESTIMATORS)


def make_policy(config: PolicyConfig, normalizer: Normalizer | None) -> Policy:
    if config.policy in ("dp", "fp"):
        return DiffusionPolicy(config, normalizer)
    if config.policy in ("cal_dp", "cal_fp"):
        return CalibrationDiffusionPolicy(config, normalizer)
    if config.policy in POINT_MAP_POLICIES:
        return POINT_MAP_POLICIES[config.policy](config, normalizer)
    if config.policy in BASELINES:
        return BASELINES[config.policy](config, normalizer)
    if config.policy in STN_POLICIES:
        return STN_POLICIES[config.policy](config, normalizer)
    if config.policy in ESTIMATORS:
        return ESTIMATORS[config.policy](config, normalizer)
    raise UnknownNameError("policy", config.policy, TRAINABLE)


__all__ = [
    "BASELINES",
    "DIFFUSION_POLICIES",
    "ESTIMATORS",
    "POINT_MAP_POLICIES",
    "POLICIES",
    "STN_POLICIES",
    "TRAINABLE",
    "ACTPolicy",
    "BCTransformerPolicy",
    "CalibrationDiffusionPolicy",
    "DP3Policy",
    "DiffusionPolicy",
    "PointMapDiffusionPolicy",
    "Policy",
    "PolicyConfig",
    "STNBCTPolicy",
    "STNDiffusionPolicy",
    "make_policy",
]
