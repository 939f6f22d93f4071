"""Policy registry: one name per policy, built from a :class:`PolicyConfig` and a normaliser."""

from __future__ import annotations

from anyview.data.dataset import Normalizer
from anyview.errors import UnknownNameError
from anyview.policies.base import Policy, PolicyConfig
from anyview.policies.cal_dp.modeling import CalibrationDiffusionPolicy
from anyview.policies.dp.modeling import DiffusionPolicy

POLICIES = ("dp", "cal_dp", "fp", "cal_fp")


def make_policy(config: PolicyConfig, normalizer: Normalizer | None) -> Policy:
    if config.policy in ("dp", "fp"):
        return DiffusionPolicy(config, normalizer)
    if config.policy in ("cal_dp", "cal_fp"):
        return CalibrationDiffusionPolicy(config, normalizer)
    raise UnknownNameError("policy", config.policy, POLICIES)


__all__ = ["POLICIES", "CalibrationDiffusionPolicy", "DiffusionPolicy", "Policy", "PolicyConfig", "make_policy"]
