"""Fast paths of the report pipeline against their slow references."""

from __future__ import annotations

import numpy as np

from omotion.conventions import quat_to_euler
from omotion.reports.analysis import error_series, error_table


def test_error_table_with_precomputed_series_is_the_same(session):
    rec, oris, _ = session
    truth_e = np.rad2deg(quat_to_euler(np.asarray(rec.truth.quat, float)))
    for o in oris.values():
        plain = error_table(o, rec.truth)
        reused = error_table(o, rec.truth, series=error_series(o, rec.truth), truth_euler_deg=truth_e)
        assert plain.n_samples == reused.n_samples
        for a, b in zip(plain.rows, reused.rows, strict=True):
            assert a.quantity == b.quantity
            got = [b.rmse_deg, b.mean_abs_deg, b.max_deg]
            np.testing.assert_allclose(got, [a.rmse_deg, a.mean_abs_deg, a.max_deg], rtol=1e-12, atol=1e-12)


def test_envelope_matches_the_reference():
    from omotion.reports.figures import envelope, envelope_reference

    rng = np.random.default_rng(11)
    for n in (3001, 10_000, 36_007):
        t = np.cumsum(rng.uniform(0.005, 0.015, n))
        y1 = np.cumsum(rng.normal(size=n))
        y2 = rng.normal(size=n)
        y2[rng.random(n) < 0.05] = np.nan
        y2[100:2000] = np.nan  # whole buckets without data
        y2[2500] = np.inf
        y2[2600] = -np.inf
        y3 = np.round(rng.normal(size=n))  # ties: the first occurrence decides the order
        fast = envelope(t, y1, y2, y3, max_buckets=700)
        slow = envelope_reference(t, y1, y2, y3, max_buckets=700)
        assert len(fast) == len(slow) == 4
        for f, s in zip(fast, slow, strict=True):
            np.testing.assert_array_equal(f, s)


def test_wrap_deg_matches_modulo_including_wrap_points():
    from omotion.reports.analysis_types import _wrap_deg

    rng = np.random.default_rng(5)
    x = rng.uniform(-2000, 2000, 20_000)
    edges = np.array([180.0, -180.0, 540.0, -540.0, 0.0, 360.0, np.nan])
    near = np.concatenate([np.nextafter(edges[:-1], np.inf), np.nextafter(edges[:-1], -np.inf)])
    x = np.concatenate([x, edges, near])
    got = _wrap_deg(x)
    ref = (x + 180.0) % 360.0 - 180.0
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    ok = ~np.isnan(ref)
    assert np.all(got[ok] >= -180.0) and np.all(got[ok] <= 180.0)
    # the same angle (at a wrap point ±180° may come out either side, for the modulo too) ...
    d = got[ok] - ref[ok]
    np.testing.assert_allclose(d - 360.0 * np.round(d / 360.0), 0.0, rtol=0, atol=1e-9)
    # ... and the same magnitude, which is what the error statistics use
    np.testing.assert_allclose(np.abs(got[ok]), np.abs(ref[ok]), rtol=0, atol=1e-9)
    interior = ok & (np.abs(ref) < 179.9)
    np.testing.assert_allclose(got[interior], ref[interior], rtol=0, atol=1e-9)
