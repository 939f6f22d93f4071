from anyview.policies.stn.configuration import STNBCTConfig, STNDiffusionConfig, STNSettings
from anyview.policies.stn.modeling import SpatialTransformer, STNBackbone, STNBCTPolicy, STNDiffusionPolicy

__all__ = [
    "STNBCTConfig",
    "STNBCTPolicy",
    "STNBackbone",
    "STNDiffusionConfig",
    "STNDiffusionPolicy",
    "STNSettings",
    "SpatialTransformer",
]
