from anyview.policies.dp3.configuration import DP3Config
from anyview.policies.dp3.modeling import DP3Policy

__all__ = ["DP3Config", "DP3Policy"]
