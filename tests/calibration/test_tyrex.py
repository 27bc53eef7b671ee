"""The real smartphone sweeps of ../shared/data/tyrex_magcal (raw magnetometers with ~300–600 µT offsets)."""

from __future__ import annotations

import numpy as np
import pytest

from omotion.calibration import fit_magnetometer
from omotion.errors import IngestError
from omotion.ingest.tyrex import read_tyrex_magcal

pytestmark = pytest.mark.dataset

FOLDERS = [
    "android/calib_mag_Nexus5_d1",
    "android/calib_mag_Nexus5_d2",
    "ios/calib_mag_iPhone4S_d2",
    "ios/calib_mag_iPhone5_d3",
]


def _norm_std_pct(m):
    n = np.linalg.norm(m, axis=1)
    return 100.0 * n.std() / n.mean()


@pytest.fixture(scope="module")
def loaded(tyrex_dir):
    out = {}
    for f in FOLDERS:
        if not (tyrex_dir / f).is_dir():
            pytest.skip(f"{f} not found under {tyrex_dir}: dataset tests skipped")
        out[f] = read_tyrex_magcal(tyrex_dir / f)
    return out


@pytest.mark.parametrize("folder", FOLDERS)
def test_reader_units_and_alignment(loaded, folder):
    rec, os_t, os_m = loaded[folder]
    assert rec.mag.shape == rec.acc.shape == rec.gyr.shape == (len(rec), 3)
    assert np.all(np.diff(rec.time_ns) > 0) and np.all(np.diff(os_t) > 0)
    # acc in m/s² with +g up on both platforms: |a| ≈ g, and the dip angle is positive (northern
    # hemisphere, Grenoble ≈ 61°) once calibrated
    assert np.median(np.linalg.norm(rec.acc, axis=1)) == pytest.approx(9.81, abs=0.4)
    raw = np.linalg.norm(rec.mag, axis=1).mean()
    assert raw > 250  # the raw, uncalibrated field (large hard iron)
    assert np.linalg.norm(os_m, axis=1).mean() == pytest.approx(46, abs=4)
    cal = fit_magnetometer(rec, "ellipsoid")
    assert cal.metrics.dip_deg == pytest.approx(60.5, abs=3.0)
    if "ios" in folder:  # identical consecutive values were dropped
        assert not (np.diff(rec.mag, axis=0) == 0).all(axis=1).any()


@pytest.mark.parametrize("folder", ["android/calib_mag_Nexus5_d1", "android/calib_mag_Nexus5_d2"])
def test_nexus5_ellipsoid_beats_the_os_stream(loaded, folder):
    rec, _, os_m = loaded[folder]
    cal = fit_magnetometer(rec, "ellipsoid")
    assert cal.metrics.norm_std_pct <= 2.0
    assert cal.metrics.norm_std_pct < _norm_std_pct(os_m)
    assert cal.metrics.residual_ut < 1.0
    assert cal.metrics.coverage_pct > 80


def test_iphone5_ellipsoid_within_2_pct(loaded):
    rec, _, _ = loaded["ios/calib_mag_iPhone5_d3"]
    cal = fit_magnetometer(rec, "ellipsoid")
    assert cal.metrics.norm_std_pct <= 2.0
    # the ellipsoid is worth it here: the sphere cannot model this phone's soft iron
    assert cal.metrics.norm_std_pct < 0.7 * fit_magnetometer(rec, "sphere").metrics.norm_std_pct


@pytest.mark.xfail(
    strict=True,
    reason="the iOS calibrated stream's norm varies by only 0.1 µT (0.2 %), "
    "below the raw sensor's own sample-to-sample noise (about 0.76 µT): iOS filters it; "
    "no per-sample calibration of the raw samples can reach it",
)
def test_iphone5_ellipsoid_below_the_os_stream(loaded):
    rec, _, os_m = loaded["ios/calib_mag_iPhone5_d3"]
    assert fit_magnetometer(rec, "ellipsoid").metrics.norm_std_pct < _norm_std_pct(os_m)


def test_iphone4s_ellipsoid_below_the_os_stream(loaded):
    rec, _, os_m = loaded["ios/calib_mag_iPhone4S_d2"]
    assert fit_magnetometer(rec, "ellipsoid").metrics.norm_std_pct < _norm_std_pct(os_m)


def test_reader_errors(tmp_path, tyrex_dir):
    with pytest.raises(IngestError, match="folder not found"):
        read_tyrex_magcal(tmp_path / "nope")
    with pytest.raises(IngestError, match="not a Tyrex calib_mag folder"):
        read_tyrex_magcal(tmp_path)
    (tmp_path / "record.properties").write_text("[Time]\nStartTime = 0\n", encoding="utf-8")
    with pytest.raises(IngestError, match="magnetometer.txt: file missing"):
        read_tyrex_magcal(tmp_path)


def test_cli_on_a_tyrex_folder(tmp_path, tyrex_dir):
    from click.testing import CliRunner

    from omotion.cli.main import cli

    folder = tyrex_dir / "android/calib_mag_Nexus5_d1"
    if not folder.is_dir():
        pytest.skip(f"{folder} not found: dataset tests skipped")
    out = tmp_path / "c.json"
    r = CliRunner().invoke(cli, ["calibrate", str(folder), "-o", str(out), "--method", "ellipsoid"])
    assert r.exit_code == 0, r.output
    assert "calibration of calib_mag_Nexus5_d1: WARN" in r.output  # no rest segment in a sweep: bias unknown
    assert "no rest segment" in r.output
    import json

    d = json.loads(out.read_text(encoding="utf-8"))
    assert d["method"] == "ellipsoid" and d["metrics"]["residual_ut"] < 1.0
