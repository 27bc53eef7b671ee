"""Single-sensor anatomical angles: shank and thigh inclination against the chain's truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omotion.anatomy import SEGMENT_CONVENTIONS, calibrate_segment, segment_angles
from omotion.anatomy.inclination import _angles
from omotion.conventions import quat_from_rotvec, quat_mul
from omotion.errors import CalibrationError, CalibrationGateError
from omotion.fusion import fuse

_UPRIGHT = quat_from_rotvec(np.array([np.pi / 2, 0.0, 0.0]))


def test_hand_cases_of_the_sagittal_signs():
    # the segment turned +30° about its own z (distal end forward)
    q = quat_mul(_UPRIGHT, quat_from_rotvec(np.array([0.0, 0.0, np.deg2rad(30.0)])))[None]
    assert np.rad2deg(_angles(q, SEGMENT_CONVENTIONS["thigh"].sign))[0] == pytest.approx([30.0, 0.0])
    assert np.rad2deg(_angles(q, SEGMENT_CONVENTIONS["shank"].sign))[0] == pytest.approx([-30.0, 0.0])
    # +10° about x: the top tilts to the right
    q = quat_mul(_UPRIGHT, quat_from_rotvec(np.array([np.deg2rad(10.0), 0.0, 0.0])))[None]
    assert np.rad2deg(_angles(q, 1.0))[0] == pytest.approx([0.0, 10.0])


@pytest.mark.parametrize("segment", ["thigh", "shank"])
def test_inclination_without_magnetometer_matches_truth(leg, segment):
    r = leg.recordings[segment]
    cal = calibrate_segment(r, segment)
    o = fuse(dataclasses.replace(r, mag=None), None, "ekf")
    a = segment_angles(o, cal)
    truth = np.rad2deg(_angles(leg.segment_quat[segment], SEGMENT_CONVENTIONS[segment].sign))
    rmse = np.sqrt(np.mean((a.angles_deg - truth) ** 2, axis=0))
    assert rmse[0] < 3.0, rmse
    assert rmse[1] < 4.0, rmse
    assert np.ptp(truth[:, 0]) > 60.0  # the angle did move
    assert a.names[0] == SEGMENT_CONVENTIONS[segment].sagittal
    assert a.sigma_deg is not None and np.isfinite(a.sigma_deg).all()


def test_refusals(leg):
    r = leg.recordings["shank"]
    with pytest.raises(CalibrationError, match="unknown segment"):
        calibrate_segment(r, "tail")
    with pytest.raises(CalibrationGateError, match="too little motion"):
        calibrate_segment(r, "shank", still_s=(0.0, 3.5), swings_s=(0.5, 3.5))
    with pytest.raises(CalibrationGateError, match="no still pose"):
        calibrate_segment(r, "shank", still_s=(0.0, 1.0))
