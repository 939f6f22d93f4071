"""DP3 configuration: the shared :class:`PolicyConfig` (its ``dp3_*`` fields) with the name set."""

from __future__ import annotations

from dataclasses import dataclass

from anyview.policies.base import PolicyConfig


@dataclass
class DP3Config(PolicyConfig):
    policy: str = "dp3"
