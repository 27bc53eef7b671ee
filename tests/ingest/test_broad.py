"""BROAD HDF5 trials: the real files (dataset-marked) and error paths on synthetic files."""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np
import pytest

from omotion.errors import IngestError
from omotion.ingest import read_broad

DATA = Path(os.environ.get("OMOTION_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))
BROAD = DATA / "broad" / "data_hdf5"


def _trials() -> list[Path]:
    if not BROAD.is_dir():
        pytest.skip(f"BROAD data not found at {BROAD}: dataset tests skipped")
    return sorted(BROAD.glob("*.hdf5"))


@pytest.mark.dataset
def test_real_trial_matches_the_file():
    path = _trials()[0]
    rec = read_broad(path)
    with h5py.File(path, "r") as f:
        np.testing.assert_array_equal(rec.acc, f["imu_acc"][()])
        np.testing.assert_array_equal(rec.gyr, f["imu_gyr"][()])
        np.testing.assert_array_equal(rec.mag, f["imu_mag"][()])
        np.testing.assert_array_equal(rec.truth.quat, f["opt_quat"][()])
        np.testing.assert_array_equal(rec.truth.movement, f["movement"][()])
        rate = float(f.attrs["sampling_rate"])
    assert rate == pytest.approx(285.714, abs=1e-3)
    assert rec.time_ns[0] == 0 and rec.time_ns.dtype == np.int64
    assert rec.time_ns[-1] == round((len(rec) - 1) * 1e9 / rate)
    assert rec.sample_rate_hz == pytest.approx(rate, rel=1e-6)
    assert rec.truth.source == "optical"
    assert rec.info.session == path.stem and rec.info.source_format == "broad"
    assert rec.info.source_name == path.name and len(rec.info.source_sha256) == 64
    # physical sanity: ~9.81 m/s² at rest (first second), field 40–50 µT (README: undisturbed trials)
    first = slice(0, int(rate))
    assert np.linalg.norm(rec.acc[first], axis=1).mean() == pytest.approx(9.81, abs=0.3)
    if "undisturbed" in path.stem:
        assert 35 < np.linalg.norm(rec.mag, axis=1).mean() < 55
    lost = ~np.isfinite(rec.truth.quat).all(axis=1)
    if lost.any():
        (f,) = rec.qc.by_kind("truth_missing")
        assert f.count == int(lost.sum())


@pytest.mark.dataset
@pytest.mark.slow
def test_all_trials_read():
    for path in _trials():
        rec = read_broad(path)
        assert len(rec) > 40_000 and 0.3 < rec.truth.movement.mean() < 0.8, path.name


def _write(path: Path, n: int = 10, drop: str | None = None, rate=285.714, acc_shape=None) -> Path:
    with h5py.File(path, "w") as f:
        for key, w in (("imu_acc", 3), ("imu_gyr", 3), ("imu_mag", 3), ("opt_quat", 4)):
            if key != drop:
                shape = acc_shape if (key == "imu_acc" and acc_shape) else (n, w)
                f[key] = np.ones(shape)
        f["movement"] = np.ones(n, dtype=bool)
        if rate is not None:
            f.attrs["sampling_rate"] = rate
    return path


def test_synthetic_file_reads(tmp_path):
    rec = read_broad(_write(tmp_path / "t.hdf5"))
    assert len(rec) == 10 and rec.info.session == "t" and rec.qc.findings == ()


@pytest.mark.parametrize(
    "kw, msg",
    [
        (
            {"drop": "imu_gyr"},
            "t.hdf5: dataset imu_gyr missing; expected datasets imu_acc, imu_gyr, imu_mag, opt_quat",
        ),
        (
            {"acc_shape": (10, 2)},
            r"t.hdf5: dataset imu_acc has the wrong shape; expected \(N, 3\), found \(10, 2\)",
        ),
        ({"acc_shape": (9, 3)}, "dataset imu_gyr has a different length; expected 9 rows, found 10 rows"),
        ({"rate": None}, "no valid sampling_rate attribute"),
    ],
)
def test_synthetic_file_errors(tmp_path, kw, msg):
    with pytest.raises(IngestError, match=msg):
        read_broad(_write(tmp_path / "t.hdf5", **kw))


def test_not_hdf5(tmp_path):
    p = tmp_path / "x.hdf5"
    p.write_text("time_ms,acc_x\n")
    with pytest.raises(IngestError, match="x.hdf5: not an HDF5 file; expected a BROAD trial"):
        read_broad(p)
    with pytest.raises(IngestError, match="BROAD trial not found"):
        read_broad(tmp_path / "none.hdf5")
