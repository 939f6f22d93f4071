"""Calibration estimator (issue 10): the camera calibration from RGB-D and the robot's state."""

from anyview.policies.calib_est.modeling import CalibrationEstimator, RunningCalibration, calib_errors

__all__ = ["CalibrationEstimator", "RunningCalibration", "calib_errors"]
