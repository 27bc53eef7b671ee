"""The gate's three verdicts, rest detection and gyroscope bias, the accelerometer check, calibrate/apply,
and the record's round trip through JSON and MCAP metadata.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from calsim import make_sweep

from omotion.calibration import (
    CalibrationParams,
    ConsistencyParams,
    GateThresholds,
    MagFitParams,
    RestParams,
    StoreParams,
    apply,
    calibrate,
    evaluate_gate,
    fit_magnetometer,
    load_calibration,
    load_params,
    params_from_dict,
    save_calibration,
)
from omotion.calibration.params import AccFitParams
from omotion.errors import CalibrationError, ConfigError, OutputExistsError
from omotion.records import Calibration, MagCalibration

PARAMS = CalibrationParams()  # built-in defaults: the tests do not depend on configs/calibration.toml


def _mag(**metrics):
    base = dict(residual_ut=0.5, norm_std_pct=1.0, coverage_pct=80.0, dip_std_deg=1.0)
    base.update(metrics)
    return MagCalibration(
        method="ellipsoid", offset_ut=np.zeros(3), fitting=np.eye(3), field_ut=48.0, metrics=base
    )


def test_gate_verdicts_from_metrics():
    assert evaluate_gate(_mag()).verdict == "pass"
    assert evaluate_gate(_mag()).reasons == ()
    g = evaluate_gate(_mag(residual_ut=1.4, norm_std_pct=2.9))
    assert g.verdict == "warn"
    assert any(r.startswith("warn: residual 1.40 µT") for r in g.reasons)
    assert any("field-norm std 2.9 % of B" in r for r in g.reasons)
    g = evaluate_gate(_mag(coverage_pct=21.0))
    assert g.verdict == "fail"
    assert g.reasons == (
        "fail: coverage 21 % (pass >= 50 %): rotate the sensor through more orientations, or pass --sweep",
    )
    assert evaluate_gate(_mag(coverage_pct=40.0)).verdict == "warn"
    assert evaluate_gate(_mag(norm_std_pct=3.6)).verdict == "fail"
    assert evaluate_gate(_mag(residual_ut=2.5)).verdict == "fail"
    assert evaluate_gate(_mag(dip_std_deg=7.0)).verdict == "warn"
    assert evaluate_gate(_mag()).thresholds["residual_ut"] == 1.0


def test_gate_thresholds_come_from_the_config(tmp_path):
    p = tmp_path / "cal.toml"
    p.write_text("[gate]\nresidual_ut = 0.4\nresidual_ut_warn = 0.8\n", encoding="utf-8")
    params = load_params(p)
    assert params.gate.residual_ut == 0.4
    assert evaluate_gate(_mag(), params.gate).verdict == "warn"
    p.write_text("[gate]\nresidul_ut = 0.4\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"unknown key\(s\) in \[gate\]: residul_ut"):
        load_params(p)
    with pytest.raises(ConfigError, match="norm_std_pct_pass"):
        params_from_dict({"gate": {"norm_std_pct_pass": 5.0}})
    with pytest.raises(ConfigError, match="configuration file not found"):
        load_params(tmp_path / "missing.toml")


@pytest.mark.parametrize(
    ("cls", "name", "value", "expected"),
    [
        (MagFitParams, "min_samples", 5, ">= 10"),
        (MagFitParams, "min_spread_ut", 0, "> 0"),
        (MagFitParams, "min_planarity", 1.0, "in [0, 1)"),
        (MagFitParams, "max_excluded_pct", 100, "in (0, 100)"),
        (MagFitParams, "coverage_bands", 65, "in [2, 64]"),
        (MagFitParams, "field_strength_ut", float("nan"), "None or > 0"),
        (MagFitParams, "outlier_mad_k_low", 6.0, "in [1, outlier_mad_k]"),
        (MagFitParams, "max_optimizer_evaluations", 10.0, "an integer >= 10"),
        # a field with two rules: the first that fails speaks
        (ConsistencyParams, "mad_k_low", 0, "a number > 0"),
        (ConsistencyParams, "mad_k_low", 6, "<= mad_k"),
        (ConsistencyParams, "adopt_min_z", -1, "a number >= 0"),
        (StoreParams, "max_dip_dev_deg", float("inf"), "a number > 0"),
        (RestParams, "window_s", 0, "a finite number > 0"),
        (GateThresholds, "coverage_pct_pass", 101, "coverage_pct_warn <= coverage_pct_pass <= 100"),
        (AccFitParams, "min_positions", True, "an integer >= 2"),
    ],
)
def test_invalid_parameter_messages(cls, name, value, expected):
    """Each kind of rule of the calibration parameters says its rule and the value, naming the field."""
    with pytest.raises(ConfigError) as info:
        cls(**{name: value})
    assert str(info.value) == f"{cls.__name__}.{name} is invalid; expected {expected}, found {value!r}"


def test_shipped_config_matches_the_defaults():
    assert load_params() == CalibrationParams()


@pytest.mark.parametrize(("noise_ut", "verdict"), [(0.3, "pass"), (1.3, "warn"), (3.0, "fail")])
def test_gate_three_verdicts_on_fitted_sweeps(noise_ut, verdict):
    sw = make_sweep(seed=11, noise_ut=noise_ut)
    cal = calibrate(sw.recording, params=PARAMS)
    assert cal.gate.verdict == verdict, cal.gate.reasons
    if verdict != "pass":
        assert any("residual" in r for r in cal.gate.reasons)


def test_gyro_bias_from_rest_and_acc_check(clean_sweep):
    cal = calibrate(clean_sweep.recording, params=PARAMS)
    assert np.allclose(cal.gyro_bias_rad_s, clean_sweep.gyro_bias_rad_s, atol=1e-3)
    assert len(cal.rest_spans_s) == 1
    s0, s1 = cal.rest_spans_s[0]
    assert s0 == 0.0 and 2.0 < s1 <= 3.0  # the 3 s rest at the start, nothing in the motion
    assert cal.gyro_check.estimated and cal.gyro_check.segments == 1
    assert cal.acc_check.flagged is False
    assert abs(cal.acc_check.norm_error_pct) < 0.5
    assert cal.gate.verdict == "pass"
    assert cal.source == {"session": "SIM-sweep", "sha256": "ab" * 32}
    assert cal.provenance["method_requested"] == "auto"
    assert cal.provenance["magnetometer_params"]["outlier_mad_k"] == PARAMS.mag.outlier_mad_k


def test_no_rest_and_bad_accelerometer_warn():
    sw = make_sweep(seed=12, rest_s=0.0)
    cal = calibrate(sw.recording, params=PARAMS)
    assert not cal.gyro_check.estimated
    assert np.array_equal(cal.gyro_bias_rad_s, np.zeros(3))
    assert cal.gate.verdict == "warn"
    assert any("no rest segment of at least 1 s" in r for r in cal.gate.reasons)
    sw = make_sweep(seed=12, acc_scale=1.05)
    cal = calibrate(sw.recording, params=PARAMS)
    assert cal.acc_check.flagged and cal.acc_check.norm_error_pct == pytest.approx(5.0, abs=0.3)
    assert cal.gate.verdict == "warn"
    assert any(r.startswith("warn: accelerometer |a| at rest") for r in cal.gate.reasons)


def test_calibrate_with_sweep_and_apply():
    sweep = make_sweep(seed=13, session="SIM-sweep-only")
    session = make_sweep(seed=14, session="SIM-session", episodes=((30.0, 35.0, 40.0),), mag_every=2)
    cal = calibrate(session.recording, sweep=sweep.recording, params=PARAMS)
    assert cal.source["sweep"] == "SIM-sweep-only" and cal.source["session"] == "SIM-session"
    assert cal.mag.metrics.samples_used + cal.mag.metrics.samples_excluded == len(sweep.recording)
    # the session's own field under the sweep's fit shows its disturbance
    assert cal.mag.metrics.session_residual_ut > 2.0
    assert cal.mag.metrics.session_norm_mean_ut == pytest.approx(48.0, rel=0.05)
    out = apply(cal, session.recording)
    ok = np.isfinite(session.recording.mag).all(axis=1)
    assert np.array_equal(np.isfinite(out.mag).all(axis=1), ok)  # NaN rows stay NaN
    n = np.linalg.norm(out.mag[ok & ~session.disturbed], axis=1)
    assert np.abs(n - 48.0).max() < 2.0
    assert np.array_equal(out.acc, session.recording.acc)
    assert np.allclose(out.gyr, session.recording.gyr - cal.gyro_bias_rad_s)
    assert np.allclose(out.gyr[:200].mean(axis=0), 0.0, atol=1e-3)  # at rest after the bias is removed


def test_apply_refuses_a_broken_record(clean_sweep):
    cal = calibrate(clean_sweep.recording, params=PARAMS)
    bad = Calibration(mag=None, gyro_bias_rad_s=np.array([np.nan, 0, 0]), gate=cal.gate)
    with pytest.raises(CalibrationError, match="gyro_bias_rad_s is not finite"):
        apply(bad, clean_sweep.recording)


def test_json_round_trip(tmp_path, clean_sweep):
    cal = calibrate(clean_sweep.recording, params=PARAMS)
    p = save_calibration(cal, tmp_path / "calibration.json")
    json.loads(p.read_text(encoding="utf-8"))  # strict JSON (no NaN tokens)
    back = load_calibration(p)
    assert back.to_dict() == cal.to_dict()
    assert np.allclose(back.mag.fitting, cal.mag.fitting)
    assert back.mag.excluded_spans_s == cal.mag.excluded_spans_s
    with pytest.raises(OutputExistsError, match="output exists"):
        save_calibration(cal, p)
    save_calibration(cal, p, overwrite=True)


def test_load_refuses_wrong_schema_and_malformed_files(tmp_path, clean_sweep):
    cal = calibrate(clean_sweep.recording, params=PARAMS)
    d = cal.to_dict()
    p = tmp_path / "c.json"
    p.write_text(json.dumps(dict(d, schema_version=2)), encoding="utf-8")
    with pytest.raises(CalibrationError, match="unsupported calibration schema_version; expected 1, found 2"):
        load_calibration(p)
    p.write_text('{"schema_version": 1,\n "method": ', encoding="utf-8")
    with pytest.raises(CalibrationError, match=r"c.json:2:12: malformed calibration file: Expecting value"):
        load_calibration(p)
    p.write_text(json.dumps(dict(d, fitting=[[1, 0], [0, 1]])), encoding="utf-8")
    with pytest.raises(CalibrationError, match="fitting is malformed"):
        load_calibration(p)
    d2 = dict(d)
    del d2["gate"]
    p.write_text(json.dumps(d2), encoding="utf-8")
    with pytest.raises(CalibrationError, match="lacks gate"):
        load_calibration(p)
    p.write_text("[1, 2]", encoding="utf-8")
    with pytest.raises(CalibrationError, match="expected a JSON object"):
        load_calibration(p)
    with pytest.raises(CalibrationError, match="cannot read calibration file"):
        load_calibration(tmp_path / "nope.json")


def test_mcap_metadata_round_trip(tmp_path, clean_sweep):
    omcap = pytest.importorskip("omotion.mcap", reason="the MCAP layer is not available")
    cal = calibrate(clean_sweep.recording, params=PARAMS)
    path = omcap.write_session(clean_sweep.recording, tmp_path / "fused.mcap", calibration=cal)
    fused = omcap.read_fused(path)
    assert fused.calibration is not None
    assert fused.calibration.to_dict() == cal.to_dict()
    meta = omcap.read_metadata(path)
    assert "omotion.calibration" in meta


def test_fit_thresholds_via_gate_argument(clean_sweep):
    # auto judges with the given thresholds: with an impossible residual limit the sphere fails and the
    # ellipsoid is taken for its better verdict or residual either way
    cal = fit_magnetometer(clean_sweep.recording, "auto", gate=GateThresholds(residual_ut=0.1))
    assert cal.method == "ellipsoid"


def test_sweep_from_another_place_or_a_disturbed_session_warns():
    sweep = make_sweep(seed=15, session="sweep")
    elsewhere = make_sweep(seed=16, field_ut=52.0, session="elsewhere")  # same device, another field
    cal = calibrate(elsewhere.recording, sweep=sweep.recording, params=PARAMS)
    assert cal.gate.verdict == "warn"
    assert any("+8.3 % from the sweep's B" in r for r in cal.gate.reasons), cal.gate.reasons
    noisy = make_sweep(seed=17, episodes=((5.0, 40.0, 30.0),), session="disturbed")
    cal = calibrate(noisy.recording, sweep=sweep.recording, params=PARAMS)
    assert any("the session has magnetic disturbances" in r for r in cal.gate.reasons), cal.gate.reasons
    same = make_sweep(seed=18, session="same")
    assert calibrate(same.recording, sweep=sweep.recording, params=PARAMS).gate.verdict == "pass"
