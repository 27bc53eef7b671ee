"""detect_rest column by column and block by block (issue 15 item 1): the same booleans as its
whole-array form.

The references are the whole-array arithmetic detect_rest had before (``_moving_std`` on the (N, 3)
arrays, ``np.linalg.norm`` of the moving mean) and its column-by-column form of session 8
(``_quiet_columns``, kept here as the slow reference of the blocked ``gyro._quiet``): equal bit for
bit, not to a tolerance, on simulated sessions with rest, motion and non-finite rows.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.ndimage import uniform_filter1d

from omotion.calibration import gyro
from omotion.calibration.params import RestParams


def _moving_std(x: np.ndarray, w: int) -> np.ndarray:
    """Centred moving standard deviation over ``w`` samples, per column, (N, 3) (the whole-array form)."""
    x = x - np.nanmean(x, axis=0)
    m = uniform_filter1d(x, w, axis=0, mode="nearest")
    m2 = uniform_filter1d(x * x, w, axis=0, mode="nearest")
    return np.sqrt(np.maximum(m2 - m * m, 0.0))


def _quiet_columns(
    x: np.ndarray, finite: np.ndarray, w: int, std_max: float, rate: np.ndarray | None = None
) -> np.ndarray:
    """``(_moving_std(g, w) < std_max).all(axis=1)`` for ``g = where(finite, x, 0)``, one column at a
    time with (N,) temporaries (detect_rest of session 8, before the blocks); with ``rate``, adds the
    square of each column's moving mean of ``g`` to it.
    """
    n = len(x)
    mean = np.add.reduce(x, axis=0, where=finite[:, None], initial=0.0) / n
    quiet = np.ones(n, dtype=bool)
    for j in range(x.shape[1]):
        g = np.where(finite, x[:, j], 0.0)
        if rate is not None:
            f = uniform_filter1d(g, w, mode="nearest")
            rate += f * f
        g -= mean[j]
        m = uniform_filter1d(g, w, mode="nearest")
        np.multiply(g, g, out=g)
        m2 = uniform_filter1d(g, w, mode="nearest")
        m2 -= m * m
        np.maximum(m2, 0.0, out=m2)
        np.sqrt(m2, out=m2)
        quiet &= m2 < std_max
    return quiet


def _quiet_whole(gyr: np.ndarray, acc: np.ndarray, finite: np.ndarray, w: int, p: RestParams) -> np.ndarray:
    """The quiet samples as detect_rest computed them on (N, 3) arrays (before issue 15)."""
    g = np.where(finite[:, None], gyr, 0.0)
    a = np.where(finite[:, None], acc, 0.0)
    rate_mean = np.linalg.norm(uniform_filter1d(g, w, axis=0, mode="nearest"), axis=1)
    return (
        (_moving_std(g, w) < p.gyr_std_max_rad_s).all(axis=1)
        & (_moving_std(a, w) < p.acc_std_max_m_s2).all(axis=1)
        & (rate_mean < p.gyr_mean_max_rad_s)
        & finite
    )


def _moving_std_columns(x: np.ndarray, finite: np.ndarray, w: int) -> np.ndarray:
    """The per-column arithmetic of _quiet_columns, giving the numbers instead of the booleans."""
    mean = np.add.reduce(x, axis=0, where=finite[:, None], initial=0.0) / len(x)
    out = np.empty_like(x)
    for j in range(3):
        g = np.where(finite, x[:, j], 0.0) - mean[j]
        m = uniform_filter1d(g, w, mode="nearest")
        m2 = uniform_filter1d(g * g, w, mode="nearest")
        out[:, j] = np.sqrt(np.maximum(m2 - m * m, 0.0))
    return out


@pytest.mark.parametrize("motion", ["paper-protocol", "knee-flexion", "figure8"])
def test_quiet_columns_equal_the_whole_array_form(motion):
    from omotion import simulation as simulator

    rec = simulator.simulate(motion, seed=3, device_seed=7)
    p = RestParams()
    gyr, acc = np.array(rec.gyr, float), np.array(rec.acc, float)
    # non-finite rows (a fault ingest reports, but detect_rest must not count them as rest)
    gyr[100:103, 1] = np.nan
    acc[len(acc) // 2, 2] = np.inf
    finite = np.isfinite(gyr).all(axis=1) & np.isfinite(acc).all(axis=1)
    w = max(3, int(round(p.window_s * rec.sample_rate_hz)))
    ref = _quiet_whole(gyr, acc, finite, w, p)
    rate_sq = np.zeros(len(gyr))
    got = _quiet_columns(gyr, finite, w, p.gyr_std_max_rad_s, rate=rate_sq)
    got &= _quiet_columns(acc, finite, w, p.acc_std_max_m_s2)
    got &= np.sqrt(rate_sq) < p.gyr_mean_max_rad_s
    got &= finite
    assert ref.any() and not ref.all(), "the session should have both rest and motion"
    np.testing.assert_array_equal(got, ref)
    # the blocked form (with its window test on the non-finite rows, as detect_rest had it after)
    ref &= uniform_filter1d((~finite).astype(float), w, mode="nearest") == 0
    for block in (7, 1000, len(gyr)):
        quiet, fin = gyro._quiet(gyr, acc, w, p, block)
        np.testing.assert_array_equal(fin, finite)
        np.testing.assert_array_equal(quiet, ref)
    # the numbers themselves, not only the booleans: bit for bit
    for x in (gyr, acc):
        whole = _moving_std(np.where(finite[:, None], x, 0.0), w)
        assert np.array_equal(_moving_std_columns(x, finite, w), whole)
    g = np.where(finite[:, None], gyr, 0.0)
    assert np.array_equal(
        np.sqrt(rate_sq), np.linalg.norm(uniform_filter1d(g, w, axis=0, mode="nearest"), axis=1)
    )


def test_detect_rest_mask_and_spans_unchanged_with_a_non_finite_row():
    from omotion import simulation as simulator

    rec = simulator.simulate("paper-protocol", seed=2, device_seed=7)
    gyr = np.array(rec.gyr, float)
    gyr[500, 0] = np.nan
    rec = dataclasses.replace(rec, gyr=gyr)
    p = RestParams()
    mask, spans = gyro.detect_rest(rec, p)
    finite = np.isfinite(gyr).all(axis=1) & np.isfinite(rec.acc).all(axis=1)
    w = max(3, int(round(p.window_s * rec.sample_rate_hz)))
    quiet = _quiet_whole(gyr, np.asarray(rec.acc, float), finite, w, p)
    quiet &= uniform_filter1d((~finite).astype(float), w, mode="nearest") == 0
    assert len(spans) >= 5 and not mask[500]
    # every rest sample is quiet by the whole-array form, and every span starts and ends on quiet samples
    assert quiet[mask].all()
    t = (rec.time_ns - rec.time_ns[0]) / 1e9
    for s, e in spans:
        i, j = int(np.searchsorted(t, s)), int(np.searchsorted(t, e))
        assert quiet[i] and quiet[j] and mask[i : j + 1].all()
