"""Heading without a magnetometer: the hinge keeps the knee angle from drifting over 10 minutes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omotion.anatomy import calibrate_joint, grood_suntay, joint_angles, segment_orientation
from omotion.fusion import fuse
from omotion.simulation.chain import simulate_chain


@pytest.fixture(scope="module")
def long_leg():
    # 10 minutes at 50 Hz (the drift is a matter of time; at 25 Hz the 6-D filter's own errors in
    # walking reach 3°): gyro bias 0.5°/s and its random walk, never calibrated
    s = simulate_chain(duration_s=600.0, sample_rate_hz=50.0, seed=5)
    cal = calibrate_joint(s.recordings["thigh"], s.recordings["shank"])
    o = [fuse(dataclasses.replace(s.recordings[n], mag=None), None, "ekf") for n in ("thigh", "shank")]
    return s, cal, o


def rmse(a, b):
    return np.sqrt(np.mean((a - b) ** 2, axis=0))


def test_knee_flexion_does_not_drift_without_magnetometer(long_leg):
    s, cal, (o1, o2) = long_leg
    assert not o1.heading_available and not o2.heading_available
    ja = joint_angles(o1, o2, cal, no_mag=True)
    err = rmse(ja.angles_deg, s.joint_angles_deg)
    assert err[0] <= 3.0, err  # the target for --no-mag over 10 minutes
    last = s.t_s > s.t_s[-1] - 120.0
    assert rmse(ja.angles_deg[last, 0], s.joint_angles_deg[last, 0]) <= 3.0
    # the correction's 1σ is finite while the axis is horizontal, and it feeds the angles' σ
    assert ja.sigma_deg is not None and np.median(ja.sigma_deg[:, 0]) < 6.0
    assert ja.heading_correction_deg is not None


def test_without_the_hinge_constraint_the_6d_headings_disagree(long_leg):
    # the same orientations taken at their word: the two filters' headings are unrelated
    s, cal, (o1, o2) = long_leg
    qp = segment_orientation(o1.quat, cal.proximal)
    qd = segment_orientation(o2.quat, cal.distal)
    ang = np.rad2deg(grood_suntay(qp, qd, side="right", flexion_sign=-1.0))
    assert rmse(ang, s.joint_angles_deg).max() > 10.0
