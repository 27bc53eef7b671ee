"""The gyro-consistent fit, adopt-only-if-better, and a fast failure (issue 12, item 1)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from calsim import make_sweep

from omotion.calibration import CalibrationParams, calibrate, fit_magnetometer
from omotion.calibration.consistency import gyro_orientation, world_field
from omotion.conventions import quat_angle, quat_conj, quat_mul
from omotion.records import Calibration
from omotion.spans import in_spans

# a dipole 30 cm beyond the point of the sensor's circular path nearest to it (moment 1.4 A·m²): a few
# µT over a third of the path, too little for the norm trimming to see, enough to pull the plain fit
DIPOLE = ((0.6, 0.0, 0.0), (0.0, 1.0, 1.0))


@pytest.fixture(scope="module")
def dipole_sweep():
    return make_sweep(seed=1, n=9000, dipole=DIPOLE, disturbed_above_ut=0.5)


def test_gyro_orientation_keeps_a_uniform_field_fixed():
    """Without noise, hard or soft iron, the field seen through the integrated gyroscope is one fixed
    vector over the whole minute (the simulated rate is the exact body increment of each step), and an
    offset error makes it turn with the sensor: what the consistency check measures.
    """
    sw = make_sweep(seed=3, gyr_noise=0.0, noise_ut=0.0, offset_ut=(0.0, 0.0, 0.0), fitting=np.eye(3))
    rec = sw.recording
    q = gyro_orientation(rec.time_ns, rec.gyr, sw.gyro_bias_rad_s)
    w = world_field(q, rec.mag)
    assert np.abs(w - w[0]).max() < 1e-6 * sw.field_ut
    assert float(np.median(quat_angle(quat_mul(quat_conj(q[:-100]), q[100:])))) > 0.3  # it does turn
    w_off = world_field(q, rec.mag - np.array([1.0, 0.0, 0.0]))  # a 1 µT offset error
    assert np.abs(w_off - w_off[0]).max() > 1.5


def test_spatial_dipole_plain_fit_goes_wrong_consistent_fit_does_not(dipole_sweep):
    sw = dipole_sweep
    plain = fit_magnetometer(sw.recording, "auto")
    assert plain.metrics.samples_excluded == 0  # the norm trimming does not see the magnet
    cal = calibrate(sw.recording, params=CalibrationParams())
    m = cal.mag
    err_plain = float(np.linalg.norm(plain.offset_ut - sw.offset_ut))
    err_cons = float(np.linalg.norm(m.offset_ut - sw.offset_ut))
    assert err_plain > 0.25  # µT
    assert err_cons < 0.12
    assert np.linalg.norm(plain.fitting - sw.fitting) > 4 * np.linalg.norm(m.fitting - sw.fitting)
    assert cal.mag_choice["chosen"] == "fitted"
    # excluded as episodes, reported as spans, and they are where the magnet is
    assert m.metrics.inconsistent_episodes >= 1 and m.excluded_spans_s
    ex = in_spans(sw.recording.t_s, m.excluded_spans_s)
    assert ex[sw.disturbed].mean() > 2 * ex[~sw.disturbed].mean()


def test_calibration_that_cannot_improve_keeps_identity():
    """An already calibrated field (no hard or soft iron): the fitted candidate is not adopted."""
    sw = make_sweep(seed=5, offset_ut=(0.0, 0.0, 0.0), fitting=np.eye(3))
    cal = calibrate(sw.recording, params=CalibrationParams())
    ch = cal.mag_choice
    assert ch["chosen"] == "identity", ch["reason"]
    assert ch["reason"].startswith("not adopted")
    assert cal.mag.method == "identity"
    assert np.array_equal(cal.mag.offset_ut, np.zeros(3)) and np.array_equal(cal.mag.fitting, np.eye(3))
    assert ch["candidate"] is not None and ch["direction_gain_deg"] < 1.0
    assert cal.gate.verdict == "pass"
    # the record round-trips, and an older file without the new fields still loads
    back = Calibration.from_json(cal.to_json())
    assert back.mag_choice["chosen"] == "identity"
    old = json.loads(cal.to_json())
    old.pop("mag_choice")
    old.pop("stored")
    assert Calibration.from_dict(old).mag_choice == {}


def test_real_hard_iron_is_adopted_with_its_numbers():
    sw = make_sweep(seed=6)
    cal = calibrate(sw.recording, params=CalibrationParams())
    assert cal.mag_choice["chosen"] == "fitted", cal.mag_choice["reason"]
    assert cal.mag_choice["direction_gain_deg"] > 10.0
    assert np.linalg.norm(cal.mag.offset_ut - sw.offset_ut) < 0.2


def test_failed_gate_skips_the_slow_path():
    """A cap of the sphere (coverage below the ellipsoid's minimum): auto does not run the ellipsoid's
    trimming loop, and the optimizer evaluations stay few (it used to be thousands: 80-110 s).
    """
    sw = make_sweep(seed=7, n=9000, fitting=np.eye(3))
    rec = sw.recording
    true_dir = (rec.mag - sw.offset_ut) / sw.field_ut
    mag = rec.mag.copy()
    mag[true_dir[:, 2] < 0.35] = np.nan  # only the directions of one cap
    capped = dataclasses.replace(rec, mag=mag)
    cal = fit_magnetometer(capped, "auto")
    assert cal.metrics.coverage_pct < 50.0
    assert cal.metrics.auto_ellipsoid_skipped == 1
    assert cal.metrics.optimizer_evaluations <= 50
    full = calibrate(capped, params=CalibrationParams())
    assert full.mag.metrics.optimizer_evaluations <= 100
