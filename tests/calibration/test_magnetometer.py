"""Recovery of known hard and soft iron, robustness to disturbances, metrics, fast path vs reference."""

from __future__ import annotations

import numpy as np
import pytest
from calsim import make_sweep, soft_iron
from scipy.optimize import least_squares

from omotion.calibration import MagFitParams, fit_magnetometer, sphere_coverage_pct
from omotion.calibration import magnetometer as mm


def _errors(cal, sw):
    off = float(np.linalg.norm(cal.offset_ut - sw.offset_ut))
    fit = float(np.linalg.norm(cal.fitting - sw.fitting) / np.linalg.norm(sw.fitting))
    return off, fit


def test_ellipsoid_recovers_known_hard_and_soft_iron(clean_sweep):
    cal = fit_magnetometer(clean_sweep.recording, "ellipsoid")
    off, fit = _errors(cal, clean_sweep)
    assert cal.method == "ellipsoid"
    assert off < 0.2  # µT
    assert fit < 0.005  # relative (Frobenius)
    assert cal.field_ut == pytest.approx(clean_sweep.field_ut, rel=0.005)
    assert np.allclose(cal.fitting, cal.fitting.T)
    assert np.linalg.det(cal.fitting) == pytest.approx(1.0, abs=1e-9)
    # the calibrated field keeps the physical strength, and the noise sets the residual (σ = 0.3 µT)
    assert cal.metrics.residual_ut == pytest.approx(0.3, abs=0.05)
    assert cal.metrics.norm_std_pct < 1.0
    assert cal.metrics.samples_excluded == 0  # no false alarm on a clean sweep


@pytest.mark.parametrize("seed", [31, 32, 33])
def test_ellipsoid_recovery_over_random_devices(seed):
    """Phone-like hard iron (up to ~400 µT, as in the Tyrex sweeps) and soft iron up to 15 %."""
    rng = np.random.default_rng(seed)
    offset = rng.uniform(-400, 400, 3)
    scales = rng.uniform(0.85, 1.15, 3)
    off = rng.uniform(-0.06, 0.06, 3)
    F = soft_iron(tuple(scales), tuple(off))
    sw = make_sweep(seed=seed, offset_ut=offset, fitting=F, field_ut=float(rng.uniform(25, 65)))
    cal = fit_magnetometer(sw.recording, "auto")
    assert cal.method == "ellipsoid"
    off_err, fit_err = _errors(cal, sw)
    assert off_err < 0.2 and fit_err < 0.005
    assert cal.field_ut == pytest.approx(sw.field_ut, rel=0.005)


@pytest.mark.parametrize("method", ["sphere", "ellipsoid", "auto"])
def test_sphere_data_recovers_offset(method):
    sw = make_sweep(seed=2, fitting=np.eye(3))
    cal = fit_magnetometer(sw.recording, method)
    off, fit = _errors(cal, sw)
    assert off < 0.2
    assert fit < 0.005
    assert cal.field_ut == pytest.approx(48.0, abs=0.1)
    if method != "ellipsoid":
        assert cal.method == "sphere"  # auto keeps the simpler model when the ellipsoid is no better
        assert np.array_equal(cal.fitting, np.eye(3))


def test_minmax_recovers_offset_on_a_full_sweep():
    # eq. 1 needs every axis' extremes: a longer sweep covering the whole sphere; tolerance 1 µT
    sw = make_sweep(n=20000, seed=3, fitting=np.eye(3))
    cal = fit_magnetometer(sw.recording, "minmax")
    assert cal.metrics.coverage_pct > 90
    assert np.linalg.norm(cal.offset_ut - sw.offset_ut) < 1.0
    assert cal.field_ut == pytest.approx(48.0, abs=0.5)


def test_minmax_uses_the_centre_of_the_range_not_the_misprinted_eq1():
    sw = make_sweep(n=20000, seed=3, fitting=np.eye(3), noise_ut=0.0)
    m = sw.recording.mag
    cal = fit_magnetometer(sw.recording, "minmax", params=MagFitParams(robust=False))
    assert np.allclose(cal.offset_ut, (m.max(axis=0) + m.min(axis=0)) / 2)
    assert not np.allclose(cal.offset_ut, m.max(axis=0) - m.min(axis=0) / 2, atol=1.0)


def test_auto_takes_the_ellipsoid_for_soft_iron(clean_sweep):
    cal = fit_magnetometer(clean_sweep.recording, "auto")
    assert cal.method == "ellipsoid"
    assert cal.metrics.auto_ellipsoid_residual_ut < 0.8 * cal.metrics.auto_sphere_residual_ut


def test_sphere_cannot_model_soft_iron(clean_sweep):
    # the looser models are wrong on data they cannot model: the test of the ellipsoid is not trivial
    cal = fit_magnetometer(clean_sweep.recording, "sphere")
    assert cal.metrics.residual_ut > 1.0


EPISODES = ((20.0, 24.0, 40.0), (40.0, 41.0, 80.0))


@pytest.mark.parametrize("method", ["ellipsoid", "auto"])
def test_disturbance_episodes_are_excluded_and_do_not_bend_the_fit(method):
    sw = make_sweep(seed=3, episodes=EPISODES)
    cal = fit_magnetometer(sw.recording, method)
    off, fit = _errors(cal, sw)
    assert off < 0.2 and fit < 0.005
    n_dist = int(sw.disturbed.sum())
    assert cal.metrics.samples_excluded >= 0.95 * n_dist
    assert cal.metrics.samples_excluded <= n_dist + 0.02 * len(sw.recording)
    spans = cal.excluded_spans_s
    for s0, s1, _ in EPISODES:  # each episode is inside one reported span (s since the start)
        assert any(a <= s0 + 0.05 and b >= s1 - 0.05 for a, b in spans), spans
    assert cal.metrics.residual_ut < 0.4


def test_without_trimming_the_disturbance_bends_the_fit():
    sw = make_sweep(seed=3, episodes=EPISODES)
    cal = fit_magnetometer(sw.recording, "ellipsoid", params=MagFitParams(robust=False))
    off, _ = _errors(cal, sw)
    assert cal.metrics.samples_excluded == 0
    assert off > 0.5


def test_sphere_robust_to_disturbance():
    sw = make_sweep(seed=4, fitting=np.eye(3), episodes=EPISODES)
    cal = fit_magnetometer(sw.recording, "sphere")
    assert np.linalg.norm(cal.offset_ut - sw.offset_ut) < 0.2


def test_reference_field_strength_scales_fitting(clean_sweep):
    cal = fit_magnetometer(clean_sweep.recording, "ellipsoid", params=MagFitParams(field_strength_ut=50.0))
    assert cal.field_ut == 50.0
    assert np.allclose(cal.fitting, clean_sweep.fitting * 50.0 / 48.0, rtol=0.005, atol=0.005)
    assert cal.metrics.norm_mean_ut == pytest.approx(50.0, abs=0.05)


def test_dip_angle_and_lower_mag_rate():
    sw = make_sweep(n=8000, seed=5, mag_every=2)  # NaN rows where the magnetometer has no sample
    cal = fit_magnetometer(sw.recording, "ellipsoid")
    assert cal.metrics.samples_used + cal.metrics.samples_excluded == 4000
    assert cal.metrics.dip_deg == pytest.approx(sw.dip_deg, abs=0.3)
    assert cal.metrics.dip_std_deg < 1.0
    assert cal.metrics.condition_number < 100


def test_subsampled_fast_path_matches_the_full_fit():
    sw = make_sweep(seed=6, episodes=EPISODES)
    full = fit_magnetometer(sw.recording, "ellipsoid")
    fast = fit_magnetometer(
        sw.recording, "ellipsoid", params=MagFitParams(robust_max_samples=1500, fit_max_samples=800)
    )
    assert fast.metrics.fit_samples == 800
    assert np.linalg.norm(fast.offset_ut - full.offset_ut) < 0.1
    assert np.abs(fast.fitting - full.fitting).max() < 0.003
    assert abs(fast.metrics.samples_excluded - full.metrics.samples_excluded) < 0.01 * len(sw.recording)
    auto = fit_magnetometer(
        sw.recording, "auto", params=MagFitParams(robust_max_samples=1500, fit_max_samples=800)
    )
    assert auto.method == "ellipsoid" and auto.metrics.auto_samples_judged == 1500
    assert np.linalg.norm(auto.offset_ut - full.offset_ut) < 0.1
    assert auto.metrics.samples_used + auto.metrics.samples_excluded == len(sw.recording)


def test_ellipsoid_matches_a_slow_reference_fit(clean_sweep):
    """Reference: a different parametrisation (lower-triangular L, centre, B) minimised by scipy on
    every sample from a naive start; the quadratic forms must agree.
    """
    m = clean_sweep.recording.mag
    cal = fit_magnetometer(clean_sweep.recording, "ellipsoid", params=MagFitParams(robust=False))
    tri = np.tril_indices(3)

    def fun(p):
        L = np.zeros((3, 3))
        L[tri] = p[3:]
        return np.linalg.norm((m - p[:3]) @ L.T, axis=1) - 1.0

    c0 = m.mean(axis=0)
    r0 = np.linalg.norm(m - c0, axis=1).mean()
    p0 = np.r_[c0, (np.eye(3) / r0)[tri]]
    ref = least_squares(fun, p0, method="trf", xtol=1e-12, ftol=1e-12)
    L = np.zeros((3, 3))
    L[tri] = ref.x[3:]
    A_ref = L.T @ L  # (m - c)ᵀ A (m - c) = 1
    W = cal.fitting / cal.field_ut
    assert np.allclose(ref.x[:3], cal.offset_ut, atol=1e-3)
    assert np.allclose(W @ W, A_ref, rtol=1e-4, atol=1e-9)


def test_ellipsoid_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 3))
    c = np.array([0.1, -0.2, 0.05])
    p = np.r_[c, 1.1, 0.9, 1.0, 0.05, -0.02, 0.03]
    _, J = mm._ellipsoid_jac(x, p[:3], mm._w_from(p[3:]))

    def f(q):
        return np.linalg.norm((x - q[:3]) @ mm._w_from(q[3:]), axis=1)

    h = 1e-6
    num = np.column_stack([(f(p + h * e) - f(p - h * e)) / (2 * h) for e in np.eye(9)])
    assert np.allclose(J, num, atol=1e-7)


def test_sphere_coverage_metric():
    rng = np.random.default_rng(1)
    u = rng.normal(size=(20000, 3))
    assert sphere_coverage_pct(u) == 100.0
    upper = u[u[:, 2] > 0]
    assert sphere_coverage_pct(upper) == pytest.approx(50.0, abs=1.0)
    circle = np.column_stack(
        [np.cos(np.linspace(0, 6.28, 500)), np.sin(np.linspace(0, 6.28, 500)), np.full(500, 0.3)]
    )
    assert sphere_coverage_pct(circle) < 15.0
    assert sphere_coverage_pct(np.zeros((4, 3))) == 0.0


def test_soft_iron_helper_is_what_the_tests_assume():
    F = soft_iron()
    assert np.allclose(F, F.T) and np.linalg.det(F) == pytest.approx(1.0)
