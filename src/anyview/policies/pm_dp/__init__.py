from anyview.policies.pm_dp.configuration import PointMapDiffusionConfig, PointMapSettings
from anyview.policies.pm_dp.modeling import PointMapDiffusionPolicy

__all__ = ["PointMapDiffusionConfig", "PointMapDiffusionPolicy", "PointMapSettings"]
