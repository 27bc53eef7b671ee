"""Accelerometer multi-position calibration: known truth, planar positions, a reference fit, errors."""

from __future__ import annotations

import numpy as np
import pytest

from omotion.calibration.accelerometer import correction_matrix, fit_accelerometer, static_positions
from omotion.calibration.params import AccFitParams
from omotion.conventions import STANDARD_GRAVITY
from omotion.errors import CalibrationError
from omotion.records import AccCalibration

G = STANDARD_GRAVITY


def sensor(seed: int):
    """A sensor with the simulator's typical errors: T (3, 3) scale 1 %, cross-axis 0.3°; b 0.05 m/s²."""
    rng = np.random.default_rng(seed)
    T = np.eye(3) + np.diag(rng.normal(0, 0.01, 3))
    T += np.triu(rng.normal(0, 0.005, (3, 3)), 1) + np.tril(rng.normal(0, 0.005, (3, 3)), -1)
    b = rng.normal(0, 0.05, 3)
    return T, b


def positions(T, b, directions, noise=0.002, seed=0):
    rng = np.random.default_rng(seed)
    u = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    return (G * u) @ T.T + b + rng.normal(0, noise, (len(u), 3))


def symmetric_factor(T):
    """The symmetric positive U with U = Q · T⁻¹ for a rotation Q (polar decomposition of T⁻¹)."""
    w, v = np.linalg.eigh(np.linalg.inv(T).T @ np.linalg.inv(T))
    return v @ np.diag(np.sqrt(w)) @ v.T


def test_known_sensor_errors_are_recovered_from_spread_positions():
    T, b = sensor(1)
    rng = np.random.default_rng(2)
    a = positions(T, b, rng.normal(size=(24, 3)))
    cal = fit_accelerometer(a)
    assert isinstance(cal, AccCalibration)
    np.testing.assert_allclose(cal.bias_m_s2, b, atol=3e-3)
    np.testing.assert_allclose(cal.matrix, symmetric_factor(T), atol=1e-3)
    m = cal.metrics
    assert m["positions"] == 24 and m["spread"] > 0.5
    assert len(m["estimated"]) == 9  # every parameter determined by the data
    assert m["norm_rms_after_m_s2"] < 0.005 < 0.05 < m["norm_rms_before_m_s2"]
    # the calibrated positions have the norm of gravity; their directions are the true ones up to
    # the one rotation no accelerometer-only method can see (module docstring)
    c = cal.apply(a)
    np.testing.assert_allclose(np.linalg.norm(c, axis=1), G, atol=0.01)


def test_planar_positions_leave_the_unseen_axis_at_its_prior():
    # the paper's protocol: pitch holds about the sensor's y axis only: gravity never has a y part,
    # so bias_y and scale_y cannot be determined
    T, b = sensor(3)
    pitch = np.deg2rad([0, 30, 60, 70, 80, 85, 89, -30, -60])
    d = np.stack([-np.sin(pitch), np.zeros_like(pitch), np.cos(pitch)], axis=1)
    cal = fit_accelerometer(positions(T, b, d))
    est = cal.metrics["estimated"]
    assert "bias_x" in est and "bias_z" in est
    assert "bias_y" not in est and "scale_y" not in est
    assert cal.metrics["spread"] < 0.01
    # what is seen is recovered; the unseen bias stays near its prior (0) instead of absorbing noise
    assert abs(cal.bias_m_s2[0] - b[0]) < 0.02 and abs(cal.bias_m_s2[2] - b[2]) < 0.02
    assert abs(cal.bias_m_s2[1]) < 0.01
    # the pitch of the calibrated positions varies with the true pitch far less than the raw one
    # (up to a constant: the rotation about y no accelerometer-only fit can see); measured 0.09°
    # against 0.85°
    a0 = positions(T, b, d, noise=0)
    raw_err = np.degrees(np.arctan2(a0[:, 0], a0[:, 2]) - np.arctan2(d[:, 0], d[:, 2]))
    c = cal.apply(a0)
    cal_err = np.degrees(np.arctan2(c[:, 0], c[:, 2]) - np.arctan2(d[:, 0], d[:, 2]))
    raw_max = np.abs(raw_err - raw_err.mean()).max()
    assert np.abs(cal_err - cal_err.mean()).max() < 0.15 * raw_max and raw_max > 0.5


def test_matches_a_generic_minimiser_of_the_same_objective():
    # reference: without cross-axis terms and with negligible priors the fit minimises
    # Σ (|diag(d)(a_i − b)| − g)², here written out for scipy's BFGS in (d, b) directly
    from scipy.optimize import minimize

    rng = np.random.default_rng(5)
    T = np.diag(1.0 + rng.normal(0, 0.01, 3))
    b = rng.normal(0, 0.05, 3)
    a = positions(T, b, rng.normal(size=(30, 3)), noise=1e-3)

    def cost(x):
        r = np.sqrt((((a - x[3:]) * x[:3]) ** 2).sum(axis=1)) - G
        return float(r @ r)

    ref = minimize(cost, np.r_[np.ones(3), np.zeros(3)], method="BFGS", options={"gtol": 1e-12}).x
    p = AccFitParams(
        misalignment_prior_rad=1e-9, bias_prior_m_s2=100.0, scale_prior=10.0, position_noise_m_s2=1e-3
    )
    cal = fit_accelerometer(a, p)
    np.testing.assert_allclose(cal.bias_m_s2, ref[3:], atol=1e-5)
    np.testing.assert_allclose(np.diag(cal.matrix), ref[:3], atol=1e-6)
    np.testing.assert_allclose(cal.matrix - np.diag(np.diag(cal.matrix)), 0.0, atol=1e-8)
    np.testing.assert_allclose(cal.bias_m_s2, b, atol=2e-3)  # and both near the truth


def test_errors_say_what_was_expected():
    with pytest.raises(CalibrationError, match="too few static positions") as e:
        fit_accelerometer(np.array([[0.0, 0.0, G], [G, 0.0, 0.0]]))
    assert "at least" in str(e.value)
    with pytest.raises(CalibrationError, match="unusable static positions"):
        fit_accelerometer(np.array([[0.0, 0.0, G], [G, 0.0, 0.0], [0.0, np.nan, G], [0.0, G, 0.0]]))
    with pytest.raises(CalibrationError, match=r"\(M, 3\)"):
        fit_accelerometer(np.zeros((5, 2)))


def test_correction_matrix_layout():
    U = correction_matrix(np.array([0, 0, 0, 0.01, 0.02, 0.03, 0.1, 0.2, 0.3]))
    np.testing.assert_allclose(U, [[1.01, 0.1, 0.2], [0.1, 1.02, 0.3], [0.2, 0.3, 1.03]])


def test_static_positions_from_rest_segments():
    from omotion.records import Recording, SessionInfo

    n = 1000
    t = (np.arange(n) * 1e7).astype(np.int64)  # 100 Hz
    acc = np.zeros((n, 3))
    acc[:300] = [0, 0, G]
    acc[300:700] = [G, 0, 0]
    acc[700:] = [0, G, 0]
    rest = np.zeros(n, dtype=bool)
    rest[10:290] = True  # 2.8 s
    rest[310:690] = True  # 3.8 s
    rest[710:760] = True  # 0.5 s: too short
    rec = Recording(info=SessionInfo(session="s"), time_ns=t, acc=acc, gyr=np.zeros((n, 3)), mag=None)
    pos, cnt, spans = static_positions(rec, rest, min_duration_s=1.0)
    np.testing.assert_allclose(pos, [[0, 0, G], [G, 0, 0]])
    assert cnt.tolist() == [280, 380] and spans == [[0.1, 2.89], [3.1, 6.89]]


# --------------------------------------------------------------------------------------------------
# in the calibration stage, on the product simulator's paper protocol (typical sensor errors)
# --------------------------------------------------------------------------------------------------


def _protocol_and_sweep():
    from omotion import simulation as simulator

    rec = simulator.simulate("paper-protocol", seed=2, device_seed=7)
    sweep = simulator.simulate("figure8", seed=3, device_seed=7)
    return rec, sweep


def test_calibrate_fits_the_accelerometer_and_apply_and_fusion_use_it():
    from omotion.calibration import apply, calibrate
    from omotion.calibration.gyro import detect_rest
    from omotion.fusion.api import prepare_inputs

    rec, sweep = _protocol_and_sweep()
    cal = calibrate(rec, sweep=sweep)
    assert cal.acc is not None
    m = cal.acc.metrics
    # the 7 holds (the slow turns between the last ones pass the rest detector: split by direction)
    # and the sweep's two rests
    assert m["positions"] == 9
    assert {"scale_x", "scale_z"} <= set(m["estimated"]) and "scale_y" not in m["estimated"]
    assert cal.acc_check.calibration.startswith("fitted from 9 static positions")
    assert abs(cal.acc_check.calibrated_norm_error_pct) < 0.2 < abs(cal.acc_check.norm_error_pct)
    # apply() and the fusion inputs correct the accelerometer the same way
    a = apply(cal, rec).acc
    np.testing.assert_allclose(a, cal.acc.apply(rec.acc))
    np.testing.assert_allclose(prepare_inputs(rec, cal).acc, a)
    rest = detect_rest(rec)[0]
    g_raw = np.linalg.norm(rec.acc[rest], axis=1)
    g_cal = np.linalg.norm(a[rest], axis=1)
    assert abs(g_cal.mean() - G) < 0.2 * abs(g_raw.mean() - G)


def test_calibration_record_round_trip_and_older_files(tmp_path):
    from omotion.calibration import calibrate, load_calibration, save_calibration
    from omotion.records import Calibration

    rec, sweep = _protocol_and_sweep()
    cal = calibrate(rec, sweep=sweep)
    back = load_calibration(save_calibration(cal, tmp_path / "c.json"))
    np.testing.assert_array_equal(back.acc.bias_m_s2, cal.acc.bias_m_s2)
    np.testing.assert_array_equal(back.acc.matrix, cal.acc.matrix)
    assert back.acc.metrics == cal.acc.metrics
    d = cal.to_dict()
    del d["acc"]  # a file written before the accelerometer calibration existed
    assert Calibration.from_dict(d).acc is None


def test_too_few_static_positions_is_reported_not_fitted():
    from omotion import simulation as simulator
    from omotion.calibration import calibrate

    rec = simulator.simulate("figure8", seed=3)  # rests only at both ends, in one orientation
    cal = calibrate(rec)
    assert cal.acc is None
    assert cal.acc_check.calibration.startswith("not fitted: 2 static position(s), at least 4 needed")


def test_static_positions_split_a_slow_turn_inside_one_rest_segment():
    from omotion.records import Recording, SessionInfo

    n = 600
    t = (np.arange(n) * 1e7).astype(np.int64)
    ang = np.deg2rad(np.concatenate([np.zeros(200), np.linspace(0, 10, 200), np.full(200, 10.0)]))
    acc = G * np.stack([-np.sin(ang), np.zeros(n), np.cos(ang)], axis=1)
    rec = Recording(info=SessionInfo(session="s"), time_ns=t, acc=acc, gyr=np.zeros((n, 3)), mag=None)
    pos, _, spans = static_positions(rec, np.ones(n, dtype=bool), min_duration_s=1.0, max_change_deg=1.0)
    # the first hold and the last one are positions of their own; the turn is cut into short pieces
    # (under 1 s, dropped) or positions within 1° each
    u = pos / np.linalg.norm(pos, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.clip(u[0] @ [0, 0, 1], -1, 1))) < 0.6
    last = np.array([-np.sin(np.deg2rad(10)), 0, np.cos(np.deg2rad(10))])
    assert np.degrees(np.arccos(np.clip(u[-1] @ last, -1, 1))) < 0.6
    assert spans[0][0] == 0.0 and spans[-1][1] == 5.99


def test_cli_summary_shows_the_accelerometer_fit(tmp_path):
    import json

    from click.testing import CliRunner

    from omotion import mcap as omcap
    from omotion.cli.main import cli

    rec, sweep = _protocol_and_sweep()
    s = omcap.write_session(rec, tmp_path / "s.mcap")
    w = omcap.write_session(sweep, tmp_path / "w.mcap")
    out = tmp_path / "c.json"
    r = CliRunner().invoke(cli, ["calibrate", str(s), "--sweep", str(w), "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "acc calibration bias [" in r.output and "9 static positions" in r.output
    assert "determined by the data: scale_x, scale_z" in r.output
    assert json.loads(out.read_text(encoding="utf-8"))["acc"]["metrics"]["positions"] == 9


def test_report_summary_states_the_accelerometer_calibration():
    from omotion import simulation as simulator
    from omotion.calibration import calibrate
    from omotion.reports.analysis import summarize_calibration

    rec, sweep = _protocol_and_sweep()
    s = summarize_calibration(calibrate(rec, sweep=sweep))
    assert s.accelerometer.startswith("bias [") and "from 9 static positions" in s.accelerometer
    assert "determined by the data: scale_x" in s.accelerometer
    s = summarize_calibration(calibrate(simulator.simulate("figure8", seed=3)))
    assert s.accelerometer.startswith("not fitted: 2 static position(s)")


def test_six_static_poses_make_the_smoother_more_accurate_on_a_biased_sensor():
    # known truth: a sensor with a 0.15 m/s² accelerometer bias (no cross-axis terms); the fit from the
    # simulator's six static poses (each axis up and down) removes most of the orientation error the
    # bias causes (measured, seed 0: inclination 1.95° -> 0.18°, heading 3.27° -> 0.07°)
    import dataclasses

    from omotion import simulation as simulator
    from omotion.calibration import calibrate
    from omotion.calibration.gyro import detect_rest
    from omotion.conventions import orientation_errors_deg
    from omotion.fusion.api import prepare_inputs, run_filter
    from omotion.simulation import SensorModel

    sensor = dataclasses.replace(SensorModel.typical(), acc_bias_mps2=0.15, misalignment_rad=0.0)
    rec = simulator.simulate("paper-protocol", seed=0, device_seed=100, sensor=sensor)
    sweep = simulator.simulate("figure8", seed=1, device_seed=100, sensor=sensor)
    poses = simulator.simulate("static", seed=2, device_seed=100, sensor=sensor)
    six = fit_accelerometer(static_positions(poses, detect_rest(poses)[0])[0])
    np.testing.assert_allclose(six.bias_m_s2, poses.truth.params["acc_bias_mps2"], atol=0.005)
    cal = calibrate(rec, sweep=sweep)

    def rmse(c):
        e = orientation_errors_deg(run_filter("smoother", prepare_inputs(rec, c)).quat, rec.truth.quat)
        return {k: float(np.sqrt(np.mean(e[k] ** 2))) for k in ("inclination", "heading")}

    raw = rmse(dataclasses.replace(cal, acc=None))
    fixed = rmse(dataclasses.replace(cal, acc=six))
    assert fixed["inclination"] < 0.3 * raw["inclination"], (raw, fixed)
    assert fixed["heading"] < 0.3 * raw["heading"], (raw, fixed)


def test_apply_refuses_an_unusable_accelerometer_calibration():
    import dataclasses

    from omotion.calibration import apply, calibrate

    rec, sweep = _protocol_and_sweep()
    cal = calibrate(rec, sweep=sweep)
    bad = dataclasses.replace(cal, acc=dataclasses.replace(cal.acc, matrix=np.full((3, 3), np.nan)))
    with pytest.raises(CalibrationError, match="acc.matrix is not finite") as e:
        apply(bad, rec)
    assert "expected finite values" in str(e.value)
