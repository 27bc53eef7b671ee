"""Records: shape validation, the calibration record's JSON round trip, DataFrame conversion."""

from __future__ import annotations

import json

import numpy as np
import pytest

from omotion.records import (
    Calibration,
    GateResult,
    MagCalibration,
    QCFinding,
    QCReport,
    Recording,
    SessionInfo,
)


def _rec(n=5, mag=True):
    t = np.arange(n, dtype=np.int64) * 10_000_000 + 1_700_000_000_000_000_000
    rng = np.random.default_rng(0)
    return Recording(
        time_ns=t,
        acc=rng.normal(size=(n, 3)),
        gyr=rng.normal(size=(n, 3)),
        mag=rng.normal(size=(n, 3)) if mag else None,
        info=SessionInfo(session="S1"),
    )


def test_recording_rejects_wrong_shape():
    t = np.arange(4, dtype=np.int64)
    with pytest.raises(ValueError, match=r"Recording.gyr: expected shape \(4, 3\), found \(3, 3\)"):
        Recording(time_ns=t, acc=np.zeros((4, 3)), gyr=np.zeros((3, 3)), mag=None, info=SessionInfo("s"))


def test_recording_rate_from_timestamps_and_dataframe():
    r = _rec(11)
    assert r.sample_rate_hz == pytest.approx(100.0)
    assert r.duration_s == pytest.approx(0.1)
    df = r.to_dataframe()
    assert list(df.columns[:3]) == ["acc_x", "acc_y", "acc_z"]
    assert df.shape == (11, 9)
    assert str(df.index.tz) == "UTC"
    assert not _rec(3, mag=False).has_mag


def test_calibration_json_round_trip():
    mag = MagCalibration(
        method="ellipsoid",
        offset_ut=np.array([12.1, -40.3, 7.7]),
        fitting=np.array([[1.01, 0.02, 0.0], [0.02, 0.98, 0.01], [0.0, 0.01, 1.0]]),
        field_ut=46.8,
        metrics={"residual_ut": 0.7, "samples_used": 41230},
        excluded_spans_s=((1.0, 2.5),),
    )
    cal = Calibration(
        mag=mag,
        gyro_bias_rad_s=np.array([0.001, -0.002, 0.0004]),
        gate=GateResult("warn", ("norm std 2.4 %",), {"residual_ut": 1.0}),
        source={"session": "S012-knee-01", "sha256": "ab" * 32},
    )
    text = cal.to_json()
    d = json.loads(text)
    assert d["schema_version"] == 1 and d["method"] == "ellipsoid"
    assert d["gate"]["verdict"] == "warn"
    back = Calibration.from_json(text)
    np.testing.assert_array_equal(back.mag.offset_ut, mag.offset_ut)
    np.testing.assert_array_equal(back.mag.fitting, mag.fitting)
    assert back.mag.excluded_spans_s == ((1.0, 2.5),)
    assert back.gate == cal.gate
    raw = np.array([[20.0, -30.0, 10.0]])
    np.testing.assert_allclose(back.mag.apply(raw), (raw - mag.offset_ut) @ mag.fitting.T)


def test_qc_round_trip():
    qc = QCReport(
        rows_read=10,
        rows_kept=8,
        findings=(
            QCFinding("skipped_row", "warning", "non-numeric field", count=2, lines=(14, 15)),
            QCFinding("gap", "info", "gap of 0.05 s", sample_range=(3, 4)),
        ),
    )
    back = QCReport.from_dict(json.loads(json.dumps(qc.to_dict())))
    assert back == qc
    assert back.rows_skipped == 2
    assert [f.kind for f in back.by_kind("gap")] == ["gap"]
