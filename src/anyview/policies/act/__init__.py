from anyview.policies.act.configuration import ACTConfig
from anyview.policies.act.modeling import ACTPolicy

__all__ = ["ACTConfig", "ACTPolicy"]
