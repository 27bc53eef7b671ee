"""``omotion.fusion.fuse``: calibration handling, bad inputs and their messages, parameters."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omotion.calibration import apply
from omotion.calibration.validate import allow_other_device
from omotion.conventions import orientation_errors_deg, quat_from_euler
from omotion.errors import CalibrationError, FusionError
from omotion.fusion import api, fuse
from omotion.fusion.base import FilterSpec, registry
from omotion.records import AccCalibration, Calibration, GateResult, MagCalibration

from .conftest import rotation_about, static

FILTERS = sorted(registry())


def _cal(offset=(0.0, 0.0, 0.0), fitting=None, serial="OM9-TEST", bias=(0.0, 0.0, 0.0)):
    mag = MagCalibration(
        method="test",
        offset_ut=np.asarray(offset, dtype=float),
        fitting=np.eye(3) if fitting is None else np.asarray(fitting),
        field_ut=48.0,
    )
    return Calibration(
        mag=mag,
        gyro_bias_rad_s=np.asarray(bias, dtype=float),
        gate=GateResult("pass"),
        source={"session": "cal-session"},
        device={"serial": serial},
    )


def test_calibration_is_applied_to_the_magnetometer():
    rec = rotation_about(2, 1.0, acc_noise=0.01, gyr_noise=0.001, mag_noise=0.2, seed=1)
    h = np.array([25.0, -12.0, 40.0])
    S = np.array([[1.05, 0.02, 0.0], [0.02, 0.97, 0.01], [0.0, 0.01, 1.02]])
    distorted = dataclasses.replace(rec, mag=rec.mag @ S.T + h)
    cal = _cal(offset=h, fitting=np.linalg.inv(S))
    clean = fuse(rec, None, "paper")
    fixed = fuse(distorted, cal, "paper")
    raw = fuse(distorted, None, "paper")
    np.testing.assert_allclose(fixed.quat, clean.quat, atol=1e-9)
    assert orientation_errors_deg(raw.quat, rec.truth.quat)["heading"].mean() > 10.0  # uncalibrated: wrong


def test_calibration_from_another_device_is_refused():
    rec = static([1.0, 0, 0, 0], n=100)
    with pytest.raises(
        CalibrationError, match=r"another device.*cal-session.*serial OM9-TEST.*serial OM9-99999"
    ):
        fuse(rec, _cal(serial="OM9-99999"), "paper")
    # a calibration without a serial cannot be checked against a recording with one: refused too
    with pytest.raises(CalibrationError, match=r"another device.*found serial \(none"):
        fuse(rec, _cal(serial=""), "paper")
    # an explicit override recorded in the calibration (omotion fuse --allow-other-device) passes
    for serial in ("OM9-99999", ""):
        fuse(rec, allow_other_device(_cal(serial=serial), rec, "test"), "paper")
    # ... but only for the recording it was made for
    other = dataclasses.replace(rec, info=dataclasses.replace(rec.info, serial="OM9-OTHER"))
    with pytest.raises(CalibrationError, match="another device"):
        fuse(other, allow_other_device(_cal(serial="OM9-99999"), rec, "test"), "paper")
    # both without a serial (formats without one, e.g. BROAD) passes
    nameless = dataclasses.replace(rec, info=dataclasses.replace(rec.info, serial=""))
    fuse(nameless, _cal(serial=""), "paper")


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (dict(bias=(0.0, float("nan"), 0.0)), "gyro_bias_rad_s is not finite"),
        (dict(bias=(1e308, 0.0, 0.0)), "gyro_bias_rad_s is out of the physical range"),
        (dict(bias=(0.0, 0.0)), "gyro_bias_rad_s has the wrong shape"),
        (dict(fitting=np.diag([1.0, 1.0, 0.0])), "fitting is singular"),
        (dict(fitting=np.diag([1.0, 1.0, -1.0])), "fitting is a reflection"),
        (dict(fitting=np.eye(3) * 1e-300), "fitting scale is out of the physical range"),
        (dict(offset=(1e308, 0.0, 0.0)), "offset_ut is out of the physical range"),
    ],
)
def test_prepare_inputs_refuses_a_malformed_calibration_as_apply_does(change, field):
    """One owner: prepare_inputs goes through calibration.apply, so what apply refuses it refuses
    (before, a malformed gyroscope bias was silently skipped here).
    """
    rec = static([1.0, 0, 0, 0], n=100)
    cal = _cal(**change)
    with pytest.raises(CalibrationError, match=field):
        apply(cal, rec)
    with pytest.raises(CalibrationError, match=field):
        api.prepare_inputs(rec, cal)


def test_prepare_inputs_equals_apply_for_a_valid_calibration():
    rec = rotation_about(2, 1.0, acc_noise=0.01, gyr_noise=0.001, mag_noise=0.2, seed=3)
    S = np.array([[1.05, 0.02, 0.0], [0.02, 0.97, 0.01], [0.0, 0.01, 1.02]])
    cal = dataclasses.replace(
        _cal(offset=(25.0, -12.0, 40.0), fitting=S, bias=(0.01, -0.02, 0.003)),
        acc=AccCalibration(np.array([0.05, -0.02, 0.1]), np.diag([1.01, 0.99, 1.0])),
    )
    inp = api.prepare_inputs(rec, cal)
    ref = apply(cal, rec)
    assert np.array_equal(inp.gyr, ref.gyr) and np.array_equal(inp.acc, ref.acc)
    assert np.array_equal(inp.mag, ref.mag)
    assert inp.mag_field_ut == 48.0


def test_non_finite_acc_or_gyr_sample_is_an_error_with_its_index():
    rec = static([1.0, 0, 0, 0], n=100)
    acc = rec.acc.copy()
    acc[37, 1] = np.nan
    with pytest.raises(
        FusionError, match=r"sample 37 \(t = 0.370 s\): non-finite acc sample.*found \[0\. +nan"
    ):
        fuse(dataclasses.replace(rec, acc=acc), None, "paper")
    gyr = rec.gyr.copy()
    gyr[5] = np.inf
    with pytest.raises(FusionError, match=r"sample 5 .*non-finite gyr sample"):
        fuse(dataclasses.replace(rec, gyr=gyr), None, "ecompass")


def test_timestamps_must_increase():
    rec = static([1.0, 0, 0, 0], n=50)
    t = rec.time_ns.copy()
    t[20] = t[19]
    with pytest.raises(FusionError, match=r"sample 20: timestamps not strictly increasing"):
        fuse(dataclasses.replace(rec, time_ns=t), None, "paper")


@pytest.mark.parametrize("name", FILTERS)
def test_magnetometer_nan_rows_are_no_sample_not_an_error(name):
    rec = rotation_about(
        2, 1.2, acc_noise=0.01, gyr_noise=0.001, mag_noise=0.2, seed=2, start=quat_from_euler(0.1, 0.2, 0.3)
    )
    mag = rec.mag.copy()
    keep = np.zeros(len(rec), dtype=bool)
    keep[::4] = True  # a magnetometer at a quarter of the rate
    mag[~keep] = np.nan
    o = fuse(dataclasses.replace(rec, mag=mag), None, name)
    assert o.heading_available and np.isfinite(o.quat).all()
    e = orientation_errors_deg(o.quat, rec.truth.quat)["total"]
    assert e[-50:].mean() < 2.5, f"{name}: {e[-50:].mean():.2f} deg"


def test_all_nan_magnetometer_is_no_magnetometer():
    rec = static(quat_from_euler(0.1, 0.0, 1.0), n=200)
    o = fuse(dataclasses.replace(rec, mag=np.full_like(rec.mag, np.nan)), None, "paper")
    assert not o.heading_available and np.isnan(o.euler_deg[:, 2]).all() and np.isnan(o.sigma_deg[:, 2]).all()
    np.testing.assert_allclose(o.euler_deg[-1, :2], [np.rad2deg(0.1), 0.0], atol=0.05)


def test_filter_that_needs_a_magnetometer_says_so(monkeypatch):
    spec = registry()["ecompass"]
    monkeypatch.setattr(api, "get_filter", lambda name: dataclasses.replace(spec, name=name, needs_mag=True))
    rec = dataclasses.replace(static([1.0, 0, 0, 0], n=50), mag=None)
    with pytest.raises(FusionError, match="needs a magnetometer"):
        fuse(rec, None, "ecompass")


def test_several_filters_and_params():
    rec = rotation_about(0, 0.5, acc_noise=0.01, gyr_noise=0.001, mag_noise=0.2, seed=3)
    out = fuse(rec, None, ["paper", "madgwick"], params={"madgwick": {"gain": 0.1}})
    assert set(out) == {"paper", "madgwick"} and out["madgwick"].params["gain"] == 0.1
    assert out["paper"].params["tilt_noise_deg"] == api.filter_params("paper").tilt_noise_deg
    o = fuse(rec, None, "paper", params={"tilt_noise_deg": 3.0})
    assert o.params["tilt_noise_deg"] == 3.0
    with pytest.raises(FusionError, match="unknown parameter.*tilt_nois"):
        fuse(rec, None, "paper", params={"tilt_nois": 3.0})
    with pytest.raises(FusionError, match="ambiguous"):
        fuse(rec, None, ["paper", "madgwick"], params={"gain": 0.1})
    with pytest.raises(FusionError, match="not run: vqf"):
        fuse(rec, None, ["paper"], params={"vqf": {}})
    with pytest.raises(FusionError, match="unknown filter.*one of"):
        fuse(rec, None, "kalman9000")


def test_config_files_give_the_documented_defaults():
    # configs/fusion/<name>.toml exist for every filter of this stage and load into valid params
    for name in (
        "paper",
        "ecompass",
        "madgwick",
        "mahony",
        "complementary",
        "vqf",
        "vqf-offline",
        "imufusion",
    ):
        p = api.filter_params(name)
        assert dataclasses.is_dataclass(p)
    assert api.filter_params("paper") == type(api.filter_params("paper"))()


def test_default_filter_prefers_the_smoother():
    assert api.default_filter() == ("smoother" if "smoother" in registry() else "paper")


def test_params_for_unregistered_spec_types_rejected():
    with pytest.raises(FusionError, match="params must be a mapping"):
        fuse(static([1.0, 0, 0, 0], n=20), None, "paper", params=[1, 2])  # type: ignore[arg-type]
    assert isinstance(registry()["paper"], FilterSpec)


def test_missing_optional_library_gives_the_install_hint(monkeypatch):
    import importlib

    from omotion.fusion import adapters

    real = importlib.import_module

    def fake(name, *a, **k):
        if name in ("vqf", "imufusion"):
            raise ImportError(f"No module named {name!r}")
        return real(name, *a, **k)

    monkeypatch.setattr(adapters.importlib, "import_module", fake)
    rec = static([1.0, 0, 0, 0], n=50)
    for name in ("vqf", "vqf-offline", "imufusion"):
        with pytest.raises(FusionError, match=r"pip install omotion\[compare\]"):
            fuse(rec, None, name)
