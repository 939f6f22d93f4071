from anyview.policies.cal_dp.configuration import CalibrationDiffusionConfig, CalibrationFlowConfig
from anyview.policies.cal_dp.modeling import CalibrationDiffusionPolicy

__all__ = ["CalibrationDiffusionConfig", "CalibrationDiffusionPolicy", "CalibrationFlowConfig"]
