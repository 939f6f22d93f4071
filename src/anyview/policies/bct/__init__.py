from anyview.policies.bct.configuration import BCTransformerConfig
from anyview.policies.bct.modeling import BCTransformerPolicy

__all__ = ["BCTransformerConfig", "BCTransformerPolicy"]
