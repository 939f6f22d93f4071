"""Cal. DP / Cal. FP configuration: the shared :class:`PolicyConfig` with the policy name set."""

from __future__ import annotations

from dataclasses import dataclass

from anyview.policies.base import PolicyConfig


@dataclass
class CalibrationDiffusionConfig(PolicyConfig):
    policy: str = "cal_dp"


@dataclass
class CalibrationFlowConfig(PolicyConfig):
    policy: str = "cal_fp"
