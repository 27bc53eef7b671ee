"""Each bad input gives a clear CalibrationError, never a silently bad calibration."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from calsim import make_sweep

from omotion.calibration import MagFitParams, calibrate, fit_magnetometer
from omotion.errors import CalibrationError


def _with_mag(rec, mag):
    return dataclasses.replace(rec, mag=mag)


def test_no_magnetometer_channel(clean_sweep):
    rec = _with_mag(clean_sweep.recording, None)
    with pytest.raises(CalibrationError, match="'SIM-sweep': no magnetometer channel"):
        fit_magnetometer(rec)
    with pytest.raises(CalibrationError, match="no magnetometer channel"):
        calibrate(rec)


def test_all_nan_field(clean_sweep):
    rec = _with_mag(clean_sweep.recording, np.full_like(clean_sweep.recording.mag, np.nan))
    with pytest.raises(CalibrationError, match="no finite sample"):
        fit_magnetometer(rec)


def test_partial_nan_rows(clean_sweep):
    m = clean_sweep.recording.mag.copy()
    m[17, 1] = np.nan
    m[40, 2] = np.inf
    with pytest.raises(CalibrationError, match=r"NaN/inf on some axes in 2 rows \(first at sample 17\)"):
        fit_magnetometer(_with_mag(clean_sweep.recording, m))


def test_infinite_row(clean_sweep):
    m = clean_sweep.recording.mag.copy()
    m[5] = np.inf
    with pytest.raises(CalibrationError, match="sample 5: magnetometer value is infinite"):
        fit_magnetometer(_with_mag(clean_sweep.recording, m))


def test_too_few_samples():
    sw = make_sweep(n=30)
    with pytest.raises(CalibrationError, match="too few magnetometer samples.*expected >= 50.*found 30"):
        fit_magnetometer(sw.recording)


def test_constant_field(clean_sweep):
    m = np.tile([20.0, -5.0, 40.0], (len(clean_sweep.recording), 1))
    with pytest.raises(CalibrationError, match="field is constant"):
        fit_magnetometer(_with_mag(clean_sweep.recording, m))


def test_planar_rotation_only():
    sw = make_sweep(planar=True, seed=2)
    with pytest.raises(CalibrationError, match="lie in a plane.*pass --sweep"):
        fit_magnetometer(sw.recording, "ellipsoid")


def test_low_coverage_small_tilts():
    # a thick enough cap (passes the planarity check) that covers few directions
    sw = make_sweep(seed=3)
    rec = sw.recording
    # keep only the samples whose true field direction is within 35° of one direction
    m_true = (rec.mag - sw.offset_ut) @ sw.fitting.T
    u = m_true / np.linalg.norm(m_true, axis=1, keepdims=True)
    keep = u @ u[1000] > np.cos(np.deg2rad(35))
    m = np.where(keep[:, None], rec.mag, np.nan)
    with pytest.raises(CalibrationError, match="coverage .* rotate the sensor through more orientations"):
        fit_magnetometer(_with_mag(rec, m), "sphere")


def test_unknown_method(clean_sweep):
    with pytest.raises(CalibrationError, match="unknown calibration method 'elipsoid'.*auto \\| minmax"):
        fit_magnetometer(clean_sweep.recording, "elipsoid")


def test_too_many_disturbed_samples_is_refused():
    sw = make_sweep(seed=3, episodes=((20.0, 24.0, 40.0), (40.0, 41.0, 80.0)))  # about 9 % disturbed
    with pytest.raises(CalibrationError, match=r"\d+ % of the magnetometer samples look magnetically"):
        fit_magnetometer(sw.recording, "ellipsoid", params=MagFitParams(max_excluded_pct=5.0))
    fit_magnetometer(sw.recording, "ellipsoid", params=MagFitParams(max_excluded_pct=15.0))
