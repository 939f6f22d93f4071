"""BC-T configuration: the shared :class:`PolicyConfig` (its ``bct_*`` fields) with the name set."""

from __future__ import annotations

from dataclasses import dataclass

from anyview.policies.base import PolicyConfig


@dataclass
class BCTransformerConfig(PolicyConfig):
    policy: str = "bct"
