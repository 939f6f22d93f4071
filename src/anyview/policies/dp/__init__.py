from anyview.policies.dp.configuration import DiffusionConfig, FlowConfig
from anyview.policies.dp.modeling import DiffusionPolicy

__all__ = ["DiffusionConfig", "DiffusionPolicy", "FlowConfig"]
