"""Calibration stage: magnetometer hard/soft iron (OFFSET, FITTING) with quality gates, gyroscope bias
from rest segments, accelerometer check.

``M = FITTING · (m − OFFSET)`` (µT); see :mod:`omotion.calibration.magnetometer` for the model, its
relation to the paper's eq. 1 and 4, and the methods.
"""

from .._lazy import lazy_attributes

# Loaded on first use (PEP 562), so that reading a calibration (``calibration.io``) or checking one
# (``calibration.validate``) does not import the fitting code and scipy.optimize (~1 s of CPU): a
# report needs the former only. ``from omotion.calibration import calibrate`` works as before.
_LAZY = {
    "apply": ".core",
    "calibrate": ".core",
    "evaluate_gate": ".gate",
    "check_accelerometer": ".gyro",
    "detect_rest": ".gyro",
    "estimate_gyro_bias": ".gyro",
    "calibration_from_text": ".io",
    "load_calibration": ".io",
    "save_calibration": ".io",
    "fit_magnetometer": ".magnetometer",
    "mag_samples": ".magnetometer",
    "AccCheck": ".metrics",
    "GyroCheck": ".metrics",
    "MagMetrics": ".metrics",
    "dip_angles_deg": ".metrics",
    "sphere_coverage_pct": ".metrics",
    "METHODS": ".params",
    "CalibrationParams": ".params",
    "ConsistencyParams": ".params",
    "GateThresholds": ".params",
    "MagFitParams": ".params",
    "RestParams": ".params",
    "StoreParams": ".params",
    "load_params": ".params",
    "params_from_dict": ".params",
}

__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals)


__all__ = [
    "METHODS",
    "AccCheck",
    "CalibrationParams",
    "ConsistencyParams",
    "GateThresholds",
    "GyroCheck",
    "MagFitParams",
    "MagMetrics",
    "RestParams",
    "StoreParams",
    "apply",
    "calibrate",
    "calibration_from_text",
    "check_accelerometer",
    "detect_rest",
    "dip_angles_deg",
    "estimate_gyro_bias",
    "evaluate_gate",
    "fit_magnetometer",
    "load_calibration",
    "load_params",
    "mag_samples",
    "params_from_dict",
    "save_calibration",
    "sphere_coverage_pct",
]
