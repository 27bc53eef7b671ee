"""Knee angles end to end on the simulated leg: calibrated, against the truth and the naive method."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omotion.anatomy import calibrate_joint, grood_suntay, joint_angles
from omotion.calibration import calibrate
from omotion.errors import CalibrationError
from omotion.fusion import fuse
from omotion.simulation import simulate


@pytest.fixture(scope="module")
def fused(leg):
    """Each sensor fused with its magnetometer calibrated on a figure-8 sweep of the same device."""
    out = []
    for name in ("thigh", "shank"):
        r = leg.recordings[name]
        sweep = simulate("figure8", seed=77, device_seed=leg.params["sensors"][name]["device_seed"])
        out.append(fuse(r, calibrate(r, sweep=sweep), "ekf"))
    return out


def rmse(a, b):
    return np.sqrt(np.mean((a - b) ** 2, axis=0))


def test_knee_flexion_within_2_degrees_with_unknown_mountings(leg, leg_cal, fused):
    ja = joint_angles(*fused, leg_cal)
    err = rmse(ja.angles_deg, leg.joint_angles_deg)
    assert err[0] <= 2.0, err  # the target
    assert err[1] < 5.0 and err[2] < 5.0, err  # small and noisy by nature: reported, loosely bounded
    # the naive method (sensor frames as segment frames) is what the calibration buys us out of
    naive = np.rad2deg(grood_suntay(fused[0].quat, fused[1].quat))
    assert rmse(naive, leg.joint_angles_deg)[0] > 5.0
    assert ja.sigma_deg is not None and ja.sigma_deg.shape == (len(ja), 3)
    assert np.all(np.isfinite(ja.sigma_deg)) and np.all(ja.sigma_deg > 0)
    assert not ja.no_mag and ja.heading_correction_deg is None
    assert set(ja.segment_quat) == {"thigh", "shank"}


def test_a_failed_calibration_and_misaligned_orientations_are_refused(leg, fused):
    th, sh = leg.recordings["thigh"], leg.recordings["shank"]
    failed = calibrate_joint(th, sh, swings_s=(4.5, 9.0), strict=False)
    assert failed.gate.verdict == "fail"
    with pytest.raises(CalibrationError, match="failed its quality gate") as e:
        joint_angles(*fused, failed)
    assert "too little motion" in str(e.value)
    good = calibrate_joint(th, sh)
    late = dataclasses.replace(fused[1], time_ns=fused[1].time_ns + 10_000_000)
    with pytest.raises(CalibrationError, match="not on one time base"):
        joint_angles(fused[0], late, good)
