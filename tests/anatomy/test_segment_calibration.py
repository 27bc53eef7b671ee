"""Sensor-to-segment calibration: the joint axis and mountings recovered, the record, the refusals."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from omotion.anatomy import (
    JointCalibration,
    SegmentCalibrationParams,
    calibrate_joint,
    estimate_joint_axis,
)
from omotion.conventions import NS_PER_S, quat_angle, quat_conj, quat_mul, quat_rotate
from omotion.errors import CalibrationError, CalibrationGateError
from omotion.records import Recording
from omotion.simulation import SensorModel
from omotion.simulation.chain import simulate_chain

Z = np.array([0.0, 0.0, 1.0])


def true_axis(session, name):
    return quat_rotate(session.mounting_quat[name], Z)  # segment z in the sensor frame


def angle_deg(a, b):
    return float(np.rad2deg(np.arccos(np.clip(a @ b, -1.0, 1.0))))


def test_axis_fit_is_exact_on_an_ideal_rigid_hinge():
    s = simulate_chain(duration_s=30.0, seed=2, sensor=SensorModel.ideal(), soft_tissue_deg=0.0)
    sw = s.mask("swings")
    fit = estimate_joint_axis(s.recordings["thigh"].gyr[sw], s.recordings["shank"].gyr[sw])
    # signs are the calibration's business: compare lines
    assert min(angle_deg(fit.j1, true_axis(s, "thigh")), angle_deg(-fit.j1, true_axis(s, "thigh"))) < 1e-4
    assert min(angle_deg(fit.j2, true_axis(s, "shank")), angle_deg(-fit.j2, true_axis(s, "shank"))) < 1e-4
    assert fit.residual_rms_rad_s < 1e-8


def test_calibration_recovers_axes_signs_and_mountings(leg, leg_cal):
    cal = leg_cal
    assert cal.gate.verdict == "pass", cal.gate.reasons
    assert cal.swings >= 5
    assert cal.still_s[0] == 0.0 and cal.still_s[1] >= 3.0
    for name, seg in (("thigh", cal.proximal), ("shank", cal.distal)):
        # the sign too: z points to the subject's right
        assert angle_deg(seg.joint_axis, true_axis(leg, name)) < 4.0, name
        err = np.rad2deg(quat_angle(quat_mul(quat_conj(seg.segment_to_sensor), leg.mounting_quat[name])))
        assert err < 4.0, (name, err)
        # the mounting was up to 30° off: the calibration is what makes it small
        assert np.rad2deg(quat_angle(leg.mounting_quat[name])) > 10.0
        assert np.all(seg.sigma_deg > 0)


def test_left_leg_calibrates_with_z_to_the_right_too():
    s = simulate_chain(duration_s=40.0, seed=3, side="left")
    cal = calibrate_joint(s.recordings["thigh"], s.recordings["shank"], side="left")
    assert angle_deg(cal.proximal.joint_axis, true_axis(s, "thigh")) < 4.0
    assert angle_deg(cal.distal.joint_axis, true_axis(s, "shank")) < 4.0


def test_record_round_trips_through_json(leg_cal):
    d = json.loads(json.dumps(leg_cal.to_dict()))
    back = JointCalibration.from_dict(d)
    assert back.to_dict() == leg_cal.to_dict()
    np.testing.assert_array_equal(back.distal.segment_to_sensor, leg_cal.distal.segment_to_sensor)
    bad = json.loads(json.dumps(leg_cal.to_dict()))
    bad["proximal"]["segment_to_sensor_wxyz"] = [1.0, 1.0, 0.0, 0.0]
    with pytest.raises(CalibrationError, match="not a unit quaternion"):
        JointCalibration.from_dict(bad)
    bad = json.loads(json.dumps(leg_cal.to_dict()))
    bad["extra_key"] = 1
    with pytest.raises(CalibrationError, match="extra_key"):
        JointCalibration.from_dict(bad)


def _cut(r: Recording, start_s: float) -> Recording:
    keep = r.t_s >= start_s
    return dataclasses.replace(
        r, time_ns=r.time_ns[keep], acc=r.acc[keep], gyr=r.gyr[keep], mag=r.mag[keep], truth=None
    )


def test_refuses_without_a_still_pose(leg):
    start = leg.phase("swings").start_s + 0.2
    with pytest.raises(CalibrationGateError, match="no still pose") as e:
        calibrate_joint(_cut(leg.recordings["thigh"], start), _cut(leg.recordings["shank"], start))
    assert "stand still" in str(e.value)


def test_refuses_too_few_swings():
    s = simulate_chain(duration_s=30.0, seed=4, n_swings=3)
    with pytest.raises(CalibrationGateError, match="too little motion: 3 flexion–extension swing") as e:
        calibrate_joint(s.recordings["thigh"], s.recordings["shank"])
    assert "need ≥ 5" in str(e.value)
    # not strict: the record with its failed verdict, for a report
    cal = calibrate_joint(s.recordings["thigh"], s.recordings["shank"], strict=False)
    assert cal.gate.verdict == "fail" and cal.swings == 3


def test_refuses_when_nothing_moves(leg):
    stop = leg.phase("still").stop_s
    keep = leg.t_s <= stop
    cut = [
        dataclasses.replace(
            r, time_ns=r.time_ns[keep], acc=r.acc[keep], gyr=r.gyr[keep], mag=r.mag[keep], truth=None
        )
        for r in (leg.recordings["thigh"], leg.recordings["shank"])
    ]
    with pytest.raises(CalibrationGateError, match="too little motion"):
        calibrate_joint(*cut, still_s=(0.0, 3.5), swings_s=(3.5, stop))


def test_refuses_sensors_that_are_not_on_one_hinge(leg):
    other = simulate_chain(
        duration_s=leg.params["duration_s"], seed=11
    )  # another leg's shank, another session's motion
    sh = dataclasses.replace(other.recordings["shank"], time_ns=leg.recordings["thigh"].time_ns)
    with pytest.raises(CalibrationGateError, match="inconsistent between the two sensors"):
        calibrate_joint(leg.recordings["thigh"], sh)


def test_refuses_an_ill_determined_axis(leg):
    # one swing's worth of data: the axis' 1σ is above the gate's limit
    sw = leg.phase("swings")
    p = SegmentCalibrationParams(swings_min=1, axis_sigma_deg_fail=0.3, axis_sigma_deg_warn=0.1)
    with pytest.raises(CalibrationGateError, match="axis ill-determined"):
        calibrate_joint(
            leg.recordings["thigh"],
            leg.recordings["shank"],
            swings_s=(sw.start_s, sw.start_s + 2.0),
            params=p,
        )


def test_bad_arguments_are_refused(leg):
    th, sh = leg.recordings["thigh"], leg.recordings["shank"]
    with pytest.raises(CalibrationError, match="unknown joint"):
        calibrate_joint(th, sh, joint="ankle")
    with pytest.raises(CalibrationError, match="invalid side"):
        calibrate_joint(th, sh, side="middle")
    shifted = dataclasses.replace(sh, time_ns=sh.time_ns + NS_PER_S // 100)
    with pytest.raises(CalibrationError, match="not on one time base"):
        calibrate_joint(th, shifted)
    with pytest.raises(CalibrationError, match="still_min_s"):
        SegmentCalibrationParams(still_min_s=-1.0)
    with pytest.raises(CalibrationError, match="typo_s"):
        SegmentCalibrationParams.from_dict({"typo_s": 1.0})
