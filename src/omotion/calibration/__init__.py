"""Calibration stage: magnetometer hard/soft iron (OFFSET, FITTING) with quality gates, gyroscope bias
from rest segments, accelerometer check.

``M = FITTING · (m − OFFSET)`` (µT); see :mod:`omotion.calibration.magnetometer` for the model, its
relation to the paper's eq. 1 and 4, and the methods.
"""

from .core import apply, calibrate
from .gate import evaluate_gate
from .gyro import check_accelerometer, detect_rest, estimate_gyro_bias
from .io import calibration_from_text, load_calibration, save_calibration
from .magnetometer import fit_magnetometer, mag_samples
from .metrics import AccCheck, GyroCheck, MagMetrics, dip_angles_deg, sphere_coverage_pct
from .params import (
    METHODS,
    CalibrationParams,
    ConsistencyParams,
    GateThresholds,
    MagFitParams,
    RestParams,
    StoreParams,
    load_params,
    params_from_dict,
)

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
