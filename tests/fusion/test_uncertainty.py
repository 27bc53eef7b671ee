"""The σ rule (omotion.fusion.uncertainty): estimates untouched, the bench's coverage, the fit.

Known truth: simulated sessions (the product simulator) and synthetic trials whose errors are drawn
from a known covariance. Coverage is always the bench's (:mod:`omotion.fusion.metrics`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omotion.errors import FusionError
from omotion.fusion import smoother as S
from omotion.fusion import uncertainty as U
from omotion.fusion.api import prepare_inputs, run_filter
from omotion.fusion.metrics import coverage_2sigma_pct
from omotion.fusion.uncertainty import RULE_OFF
from omotion.records import Orientation


def _simulate(*args, **kw):
    """The product simulator."""
    from omotion.simulation import simulate

    return simulate(*args, **kw)


def _noise_and_bias_sensor():
    from omotion.conventions import DEG
    from omotion.simulation import SensorModel

    return SensorModel(
        acc_noise_mps2=0.02,
        gyr_noise_rad_s=0.0012,
        mag_noise_ut=0.4,
        gyr_bias_rad_s=0.5 * DEG,
        gyr_bias_walk_rad_s2=2e-5,
        name="noise and bias",
    )


@pytest.fixture(scope="module")
def session():
    # a calibrated device (noise and gyro bias left, no hard/soft iron or scale error), with the
    # simulator's magnetic disturbance episodes
    rec = _simulate(
        "arm-raise", duration_s=40.0, seed=21, sensor=_noise_and_bias_sensor(), disturbances="auto"
    )
    return rec, prepare_inputs(rec, None)


def test_rule_changes_the_uncertainty_only(session):
    rec, inp = session
    off = run_filter("smoother", inp, RULE_OFF)
    on = run_filter("smoother", inp, {"sigma_residual_gain": 0.2})  # defaults + the residual term
    np.testing.assert_array_equal(on.quat, off.quat)
    np.testing.assert_array_equal(on.euler_deg, off.euler_deg)
    np.testing.assert_array_equal(on.gyro_bias_rad_s, off.gyro_bias_rad_s)
    for k in off.flags:
        np.testing.assert_array_equal(on.flags[k], off.flags[k])
    # …and the uncertainty did change, as the rule says: tilt and heading rescaled apart, plus ρ
    p = S.sigma_model(S.SmootherParams(sigma_residual_gain=0.2))
    r = U.heading_residual_rad(off.quat, inp.mag, off.diagnostics["mag_used"])
    rho2 = U.residual_level_rad2(r, inp.sample_rate_hz, p)
    assert rho2.max() > 0.0
    np.testing.assert_allclose(on.cov_rad2, U.calibrated_cov(off.cov_rad2, rho2, p), rtol=1e-12, atol=0)
    np.testing.assert_allclose(on.sigma_deg, S.euler_sigma_deg(on.quat, on.cov_rad2), rtol=1e-9)
    assert not np.allclose(on.sigma_deg, off.sigma_deg)


def test_identity_rule_keeps_the_filter_covariance(session):
    _, inp = session
    off = run_filter("smoother", inp, RULE_OFF)
    same = U.apply_sigma_model(off, inp.mag, inp.sample_rate_hz, U.SigmaModelParams())
    assert same is off


def test_calibrated_cov_formula():
    rng = np.random.default_rng(3)
    a = rng.standard_normal((4, 3, 3))
    c = a @ np.transpose(a, (0, 2, 1))
    rho2 = np.array([0.0, 1e-4, 4e-4, 9e-4])
    p = U.SigmaModelParams(heading_scale=0.5, tilt_scale=2.0, residual_gain=0.3)
    got = U.calibrated_cov(c, rho2, p)
    d = np.diag([2.0, 2.0, 0.5])
    want = d @ c @ d
    want[:, 2, 2] += 0.09 * rho2
    np.testing.assert_allclose(got, want, rtol=1e-14)
    assert (np.linalg.eigvalsh(got) > 0).all()


def test_coverage_is_the_bench_coverage(session):
    rec, inp = session
    off = run_filter("smoother", inp, RULE_OFF)
    p = U.SigmaModelParams(heading_scale=0.3, tilt_scale=2.0, residual_gain=0.2)
    trial = U.sigma_trial("sim", off, rec.truth.quat, rec.truth.movement, inp.mag, inp.sample_rate_hz, p)
    on = U.apply_sigma_model(off, inp.mag, inp.sample_rate_hz, p)
    bench = coverage_2sigma_pct(on, rec.truth.quat, rec.truth.movement)
    assert U.coverage_pct(trial, p) == pytest.approx(bench, abs=1e-9)
    comp = U.orientation_component_coverage_pct(on, rec.truth.quat, rec.truth.movement)
    assert comp == pytest.approx(U.component_coverage_pct(trial, p), abs=1e-9)
    no_cov = dataclasses.replace(on, cov_rad2=None)
    assert U.orientation_component_coverage_pct(no_cov, rec.truth.quat) is None
    assert 0.0 < bench < 100.0  # a case where the definition matters


def test_invalid_rule_parameters_say_what_was_expected():
    with pytest.raises(FusionError, match=r"SigmaModelParams.tilt_scale: invalid parameter; expected > 0"):
        U.SigmaModelParams(tilt_scale=0.0)
    with pytest.raises(
        FusionError, match=r"SigmaModelParams.residual_gain: invalid parameter; expected >= 0"
    ):
        U.SigmaModelParams(residual_gain=-1.0)
    with pytest.raises(FusionError, match=r"SmootherParams.sigma_heading_scale: invalid parameter"):
        S.SmootherParams(sigma_heading_scale=float("nan"))


def _synthetic_trial(name: str, rng, n: int, k_tilt: float, k_heading: float) -> U.SigmaTrial:
    """Errors drawn from N(0, diag(k_t² tilt, k_t² tilt, k_h² heading)) with varying variances."""
    tilt = (np.deg2rad(rng.uniform(0.2, 1.0, n))) ** 2
    head = (np.deg2rad(rng.uniform(0.5, 3.0, n))) ** 2
    e = np.stack(
        [
            k_tilt * np.sqrt(tilt / 2) * rng.standard_normal(n),
            k_tilt * np.sqrt(tilt / 2) * rng.standard_normal(n),
            k_heading * np.sqrt(head) * rng.standard_normal(n),
        ],
        axis=1,
    )
    tot = np.rad2deg(np.linalg.norm(e, axis=1))  # small angles: the error components add as a vector
    return U.SigmaTrial(
        name=name,
        total_error_deg=tot,
        heading_error_deg=np.rad2deg(np.abs(e[:, 2])),
        inclination_error_deg=np.rad2deg(np.linalg.norm(e[:, :2], axis=1)),
        tilt_var_rad2=tilt,
        heading_var_rad2=head,
        rho2_rad2=np.zeros(n),
        rmse_deg=float(np.sqrt(np.mean(tot**2))),
    )


def test_fit_and_leave_one_trial_out_on_known_truth():
    # six trials whose true error is 2x the tilt σ and 0.5x the heading σ the filter reports: the
    # rule fitted on five recovers both factors (each on its own component's coverage) and puts the
    # sixth inside the band, each time; one broken trial (error 10x) is the one the trimmed loss ignores
    rng = np.random.default_rng(7)
    trials = [_synthetic_trial(f"t{i}", rng, 4000, 2.0, 0.5) for i in range(6)]
    trials.append(_synthetic_trial("broken", rng, 4000, 10.0, 10.0))
    base = U.SigmaModelParams()
    res = U.leave_one_trial_out(trials, base)
    for row in res.rows[:6]:
        assert 91.0 <= row.heading_coverage_pct <= 98.0, row
        assert 91.0 <= row.inclination_coverage_pct <= 98.0, row
        assert row.params.heading_scale == pytest.approx(0.5, abs=0.1)
        assert row.params.tilt_scale == pytest.approx(2.0, abs=0.3)
    assert res.rows[6].coverage_pct < 50.0
    # the total bound 2·sqrt(trace) of a calibrated two-component error holds more than 95 %
    assert all(row.coverage_pct > 95.0 for row in res.rows[:6])
    # with the filter's σ as reported (identity) the heading is far above the band, the tilt below it
    h, i = U.component_coverage_pct(trials[0], base)
    assert h > 99.5 and i < 70.0
    with pytest.raises(FusionError, match="needs two trials or more"):
        U.leave_one_trial_out(trials[:1], base)


@pytest.mark.parametrize("motion", ["fast-rotation", "arm-raise"])
@pytest.mark.parametrize("seed", [3, 4])
def test_rule_on_simulated_sessions_not_used_to_choose_it(motion, seed):
    # the product simulator, a calibrated device: measured 92.1-99.9 % with the rule (the old rule,
    # sigma_scale alone: 62-89 %). Known limits, not asserted here (docs/decisions.md): knee-flexion
    # 62-64 % (a sustained centripetal acceleration the tilt pass does not model), slow-rotation 84-86 %
    rec = _simulate(motion, duration_s=90.0, seed=seed, sensor=_noise_and_bias_sensor())
    inp = prepare_inputs(rec, None)
    on = run_filter("smoother", inp)
    old = run_filter("smoother", inp, RULE_OFF)
    cov = coverage_2sigma_pct(on, rec.truth.quat, rec.truth.movement)
    assert 90.0 <= cov <= 100.0
    assert cov > coverage_2sigma_pct(old, rec.truth.quat, rec.truth.movement) + 3.0
    two_sigma = 2.0 * np.degrees(np.sqrt(np.trace(on.cov_rad2, axis1=1, axis2=2)))
    assert np.median(two_sigma[rec.truth.movement]) < 6.0  # not honest by being uselessly wide


def test_rule_on_independent_generator_sessions():
    # the test generator of test_smoother (no unmodelled sensor error): never used to choose the
    # rule; measured 100 % on all nine sessions, as the old rule (the filter's σ is wide there)
    from tests.fusion.test_smoother import simulate

    for seed in (11, 12, 13):
        for kw in ({}, {"rate_rad_s": 0.3}, {"lin_acc_ms2": 2.0}):
            inp, q, moving, _ = simulate(seed=seed, duration_s=60.0, **kw)
            o = S.run_smoother(inp, S.SmootherParams())
            assert coverage_2sigma_pct(o, q, moving) >= 90.0, (seed, kw)
            two_sigma = 2.0 * np.degrees(np.sqrt(np.trace(o.cov_rad2, axis1=1, axis2=2)))
            assert np.median(two_sigma[moving]) < 6.0


def test_nis_diagnostics_are_per_sample(session):
    _, inp = session
    o = run_filter("smoother", inp)
    n = len(o)
    for key in ("acc_nis", "mag_nis"):
        v = o.diagnostics[key]
        assert v.shape == (n,)
        ok = np.isfinite(v)
        assert ok.mean() > 0.5 and (v[ok] >= 0).all()


def test_sample_epoch_maps_each_sample_to_its_update():
    # epochs of 4 samples over 10 samples: updates at samples 0, 4, 8, 9
    np.testing.assert_array_equal(S.sample_epoch(10, 4), [0, 1, 1, 1, 1, 2, 2, 2, 2, 3])
    assert S.K.n_epochs(10, 4) == 4


def test_orientation_without_covariance_is_refused():
    o = Orientation(
        filter="x", time_ns=np.arange(3), quat=np.tile([1.0, 0, 0, 0], (3, 1)), euler_deg=np.zeros((3, 3))
    )
    with pytest.raises(FusionError, match="reports no covariance"):
        U.sigma_trial("x", o, np.tile([1.0, 0, 0, 0], (3, 1)), None, None, 100.0, U.SigmaModelParams())


# ------------------------------------------------------------------------------------------------
# the per-session terms (floor, heading correction, tilt rate): measured, off by default
# ------------------------------------------------------------------------------------------------


def test_per_session_terms_formula():
    rng = np.random.default_rng(5)
    a = rng.standard_normal((4, 3, 3))
    c = a @ np.transpose(a, (0, 2, 1))
    kappa2 = np.array([0.0, 1e-4, 4e-4, 9e-4])
    rate2 = np.array([0.0, 1.0, 4.0, 25.0])
    p = U.SigmaModelParams(
        heading_scale=0.5, tilt_scale=2.0, floor_deg=0.2, correction_gain=1.5, tilt_rate_s=0.002
    )
    got = U.calibrated_cov(c, None, p, kappa2, rate2)
    d = np.diag([2.0, 2.0, 0.5])
    want = d @ c @ d
    b2 = np.deg2rad(0.2) ** 2
    want[:, 2, 2] += b2 + 2.25 * kappa2
    want[:, 0, 0] += 0.5 * (b2 + 4e-6 * rate2)
    want[:, 1, 1] += 0.5 * (b2 + 4e-6 * rate2)
    np.testing.assert_allclose(got, want, rtol=1e-14)
    # with the terms at 0 the two-scale rule, bit for bit
    q = dataclasses.replace(p, floor_deg=0.0, correction_gain=0.0, tilt_rate_s=0.0)
    np.testing.assert_array_equal(U.calibrated_cov(c, None, q), d @ c @ d)
    with pytest.raises(FusionError, match="has no input; expected rate2_rad2_s2"):
        U.calibrated_cov(c, None, p, kappa2, None)


def test_per_session_terms_change_the_uncertainty_only(session):
    """On: the estimates are those of the rule off (bit for bit) and the covariance is the formula's,
    from the run's own diagnostic and gyroscope; the rate term refuses to run without a gyroscope.
    """
    rec, inp = session
    off = run_filter("smoother", inp, RULE_OFF)
    terms = {"sigma_floor_deg": 0.2, "sigma_correction_gain": 1.5, "sigma_tilt_rate_s": 0.002}
    on = run_filter("smoother", inp, terms)
    np.testing.assert_array_equal(on.quat, off.quat)
    np.testing.assert_array_equal(on.euler_deg, off.euler_deg)
    p = S.sigma_model(S.SmootherParams(**terms))
    corr = off.diagnostics["heading_correction_rad"]
    kappa2 = U.correction_level_rad2(corr, len(off), inp.sample_rate_hz, p)
    rate2 = U.horizontal_rate2(off.quat, inp.gyr, off.gyro_bias_rad_s, inp.sample_rate_hz, p)
    assert kappa2.max() > 0.0 and rate2.max() > 0.0
    want = U.calibrated_cov(off.cov_rad2, None, p, kappa2, rate2)
    np.testing.assert_allclose(on.cov_rad2, want, rtol=1e-12, atol=0)
    with pytest.raises(FusionError, match="rate term needs the gyroscope"):
        U.apply_sigma_model(off, inp.mag, inp.sample_rate_hz, p)
    # the defaults leave the terms off: the record is the two-scale rule's, bit for bit
    dflt = run_filter("smoother", inp)
    two = U.calibrated_cov(off.cov_rad2, None, S.sigma_model(S.SmootherParams()))
    np.testing.assert_array_equal(dflt.cov_rad2, two)


def test_heading_correction_is_what_the_backward_pass_changed(session):
    """The diagnostic is the rotation about up between the smoothed and the forward estimate (the
    ``ekf`` filter: the same forward passes without the backward one), at every epoch.
    """
    _, inp = session
    sm = run_filter("smoother", inp, RULE_OFF)
    fw = run_filter("ekf", inp, RULE_OFF)
    corr = sm.diagnostics["heading_correction_rad"]
    assert corr.shape == (len(sm),)
    k = S.K.epoch_samples(len(sm), int(round(0.1 * inp.sample_rate_hz)))
    want = U.heading_difference_rad(sm.quat[k], fw.quat[k])
    # the composition puts each heading on another tilt: equal to a few hundredths of a degree
    assert np.percentile(np.abs(np.rad2deg(corr[k] - want)), 99) < 0.05
    assert np.rad2deg(np.abs(corr)).max() > 0.1  # the backward pass did change the heading
    assert "heading_correction_rad" not in fw.diagnostics  # no backward pass, no correction


def _synthetic_heading_trial(name: str, rng, n: int, c: float, g: float, level_deg: float) -> U.SigmaTrial:
    """Heading errors drawn from N(0, c² σ_f² + g² κ²), κ at a per-trial level; tilt exactly known."""
    head = np.deg2rad(rng.uniform(0.5, 1.5, n)) ** 2
    kappa2 = np.deg2rad(level_deg * rng.uniform(0.5, 1.5, n)) ** 2
    tilt = np.deg2rad(rng.uniform(0.2, 1.0, n)) ** 2
    eh = np.sqrt(c * c * head + g * g * kappa2) * rng.standard_normal(n)
    et = np.sqrt(tilt / 2)[:, None] * rng.standard_normal((n, 2))
    tot = np.rad2deg(np.sqrt(eh**2 + (et**2).sum(axis=1)))
    return U.SigmaTrial(
        name=name,
        total_error_deg=tot,
        heading_error_deg=np.rad2deg(np.abs(eh)),
        inclination_error_deg=np.rad2deg(np.linalg.norm(et, axis=1)),
        tilt_var_rad2=tilt,
        heading_var_rad2=head,
        rho2_rad2=np.zeros(n),
        rmse_deg=float(np.sqrt(np.mean(tot**2))),
        kappa2_rad2=kappa2,
    )


def test_per_session_heading_term_recovered_on_known_truth():
    """Six trials whose heading error follows a per-session level κ (0.05-0.8° across trials) beside
    a filter σ 3x too wide (true factors 0.3 and 1.5): with the two scales alone the held-out trials
    of high level fall below the band and those of low level sit at 100 %; the correction term
    brings all within 80-98 % and most into the band, its gain recovered in every fold. The scale is
    not asserted: the band loss is flat inside 91-97 % and the grid's first zero-loss point (the
    smallest scale) wins, so the fit leans to the band's lower side (docs/decisions.md).
    """
    rng = np.random.default_rng(11)
    levels = [0.05, 0.1, 0.2, 0.3, 0.5, 0.8]
    trials = [_synthetic_heading_trial(f"t{i}", rng, 3000, 0.3, 1.5, lv) for i, lv in enumerate(levels)]
    base = U.SigmaModelParams()
    per = U.leave_one_trial_out(trials, base, U.SigmaGrids(rate=(0.0,), floor=(0.0,)))
    cov = [r.heading_coverage_pct for r in per.rows]
    assert all(80.0 <= c <= 98.0 for c in cov), cov
    assert sum(90.0 <= c <= 98.0 for c in cov) >= 4, cov
    assert all(r.params.correction_gain == pytest.approx(1.5, abs=0.25) for r in per.rows)
    old = U.leave_one_trial_out(trials, base)  # the default grids: the two scales alone
    old_cov = [r.heading_coverage_pct for r in old.rows]
    assert sum(c < 85.0 for c in old_cov) >= 2 and sum(c > 99.5 for c in old_cov) >= 2, old_cov
    assert all(r.params.correction_gain == 0.0 for r in old.rows)


@pytest.mark.dataset
def test_broad_leave_one_trial_out():
    # the 14 shared BROAD trials, each scored with the rule fitted on the other 13 (docs/decisions.md,
    # "issue 12 item 3"); measured: total ≥ 97.0 % on every trial but 27, heading ≥ 89.1 %,
    # inclination ≥ 86.4 %. Trial 27 (a phone's magnet fixed to the sensor) is the one excluded.
    import os
    from pathlib import Path

    from omotion.ingest.broad import read_broad

    root = Path(
        os.environ.get("OMOTION_DATA") or Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
    )
    files = sorted((root / "broad" / "data_hdf5").glob("*.hdf5"))
    if len(files) < 2:
        pytest.skip(f"BROAD trials not found under {root}: dataset tests skipped")
    base = S.sigma_model(S.SmootherParams())
    trials = []
    for f in files:
        rec = read_broad(f)
        inp = prepare_inputs(rec, None)
        o = run_filter("smoother", inp, RULE_OFF)
        trials.append(
            U.sigma_trial(f.stem, o, rec.truth.quat, rec.truth.movement, inp.mag, inp.sample_rate_hz, base)
        )
    res = U.leave_one_trial_out(trials, base)
    for row in res.rows:
        if row.trial.startswith("27_"):
            continue
        assert row.coverage_pct >= 90.0, row
        assert row.heading_coverage_pct >= 85.0 and row.inclination_coverage_pct >= 85.0, row
    # the defaults are what the rule fits on all trials
    assert res.all_trials.params.heading_scale == pytest.approx(base.heading_scale)
    assert res.all_trials.params.tilt_scale == pytest.approx(base.tilt_scale)
    # the per-session heading term (measured, not adopted: on the simulator's arm-raise sessions it
    # takes the heading coverage from 100 % to 9-39 %, docs/decisions.md): LOTO puts the heading
    # coverage in 90-98 % on 10 of the 13 trials but 27 (the two scales alone: 1), the total >= 97 %
    per = U.leave_one_trial_out(trials, base, U.SigmaGrids(rate=(0.0,), floor=(0.0,)))
    rows = [r for r in per.rows if not r.trial.startswith("27_")]
    assert sum(90.0 <= r.heading_coverage_pct <= 98.0 for r in rows) >= 8
    two = [r for r in res.rows if not r.trial.startswith("27_")]
    assert sum(90.0 <= r.heading_coverage_pct <= 98.0 for r in two) <= 2
    assert min(r.coverage_pct for r in rows) >= 95.0
