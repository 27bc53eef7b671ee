"""Cross-check on the product simulator (``omotion.simulation``, written independently of this
package): its figure-8 sweeps carry known hard/soft iron, gyroscope bias and disturbance episodes.
"""

from __future__ import annotations

import numpy as np
import pytest

from omotion.calibration import CalibrationParams, calibrate

simulator = pytest.importorskip("omotion.simulation", reason="the product simulator is not available")


@pytest.mark.parametrize("seed", [1, 4])
def test_figure8_with_disturbance(seed):
    rec = simulator.simulate("figure8", seed=seed, disturbances="auto")
    p = rec.truth.params
    cal = calibrate(rec, params=CalibrationParams())
    m = cal.mag
    assert m.method == "ellipsoid"
    assert np.linalg.norm(m.offset_ut - np.asarray(p["mag_offset_ut"])) < 0.2
    # FITTING is known up to scale (and rotation, removed by symmetry): compare the quadratic forms
    F = np.asarray(p["mag_fitting"])
    A_true, A = F.T @ F, m.fitting.T @ m.fitting
    assert np.abs(A / np.trace(A) - A_true / np.trace(A_true)).max() * 3 < 0.005
    # the disturbance episode is excluded
    dist = simulator.disturbance_mask(rec)
    assert dist.any()
    for ep in p["disturbances"]:
        assert any(a <= ep["start_s"] + 0.6 and b >= ep["stop_s"] - 0.6 for a, b in m.excluded_spans_s)
    assert np.allclose(cal.gyro_bias_rad_s, p["gyr_bias_mean_rad_s"], atol=5e-4)
    assert cal.gate.verdict == "pass", cal.gate.reasons


@pytest.mark.parametrize("seed", [3, 4])
def test_clean_figure8_has_no_false_disturbance(seed):
    rec = simulator.simulate("figure8", seed=seed)
    cal = calibrate(rec, params=CalibrationParams())
    assert cal.mag.metrics.samples_excluded == 0
    assert cal.mag.excluded_spans_s == ()
