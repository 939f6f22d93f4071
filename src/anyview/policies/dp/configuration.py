"""DP / FP configuration: the shared :class:`PolicyConfig` with the policy name set."""

from __future__ import annotations

from dataclasses import dataclass

from anyview.policies.base import PolicyConfig


@dataclass
class DiffusionConfig(PolicyConfig):
    policy: str = "dp"


@dataclass
class FlowConfig(PolicyConfig):
    policy: str = "fp"
