"""STN + DP / STN + BC-T configuration: the shared :class:`PolicyConfig` with the name set.

The STN's own settings live in ``PolicyConfig.extra`` (the shared config stays as it is), e.g.
``anyview train --policy stn_dp ... policy.extra.stn_align_weight=0.5``:

- ``stn_align_weight`` (1.0): weight of the feature-alignment MSE added to the policy loss;
- ``stn_hidden`` (32): channels / width of the localisation network.
"""

from __future__ import annotations

from dataclasses import dataclass

from anyview.errors import BadConfigError
from anyview.policies.base import PolicyConfig

STN_DEFAULTS = {"stn_align_weight": 1.0, "stn_hidden": 32}


@dataclass
class STNDiffusionConfig(PolicyConfig):
    policy: str = "stn_dp"


@dataclass
class STNBCTConfig(PolicyConfig):
    policy: str = "stn_bct"


@dataclass(frozen=True)
class STNSettings:
    align_weight: float
    hidden: int

    @classmethod
    def from_config(cls, config: PolicyConfig) -> STNSettings:
        from anyview.data.background import check_config

        check_config(config)  # refuses background removal: the canonical target would stay unmasked
        extra = dict(config.extra or {})
        unknown = sorted(k for k in extra if k.startswith("stn_") and k not in STN_DEFAULTS)
        if unknown:
            raise BadConfigError(f"unknown STN settings {unknown}; known: {sorted(STN_DEFAULTS)}")
        s = {**STN_DEFAULTS, **{k: v for k, v in extra.items() if k in STN_DEFAULTS}}
        try:
            weight, hidden = float(s["stn_align_weight"]), int(s["stn_hidden"])
        except (TypeError, ValueError):
            raise BadConfigError(f"stn_align_weight must be a number and stn_hidden an integer, got {s}") from None
        if weight < 0:
            raise BadConfigError(f"stn_align_weight must be >= 0, got {weight}")
        if hidden < 1:
            raise BadConfigError(f"stn_hidden must be >= 1, got {hidden}")
        return cls(weight, hidden)
