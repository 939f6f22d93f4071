"""ACT configuration: the shared :class:`PolicyConfig` (its ``act_*`` fields) with the name set."""

from __future__ import annotations

from dataclasses import dataclass

from anyview.policies.base import PolicyConfig


@dataclass
class ACTConfig(PolicyConfig):
    policy: str = "act"
