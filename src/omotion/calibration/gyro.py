"""Rest detection, gyroscope bias and the accelerometer check."""

from __future__ import annotations

import numpy as np

from .._spill import release_rows
from ..conventions import STANDARD_GRAVITY
from ..records import Recording
from ..spans import runs
from .blocks import MovingMean, RowSum, seconds, selected_rows, selected_values, spans
from .metrics import AccCheck, GyroCheck
from .params import GateThresholds, RestParams


def _quiet(
    gyr: np.ndarray, acc: np.ndarray, w: int, p: RestParams, block: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The quiet samples and the finite ones, (N,) bool each: for ``g``, ``a`` the rows of ``gyr``,
    ``acc`` with the non-finite ones (in either) as zeros, a sample is quiet when the centred moving
    std over ``w`` samples of every column of ``g`` and ``a`` (about the column's mean) is below
    ``p.gyr_std_max_rad_s`` / ``p.acc_std_max_m_s2``, the norm of the moving mean of ``g`` below
    ``p.gyr_mean_max_rad_s``, and no sample in its window is non-finite.

    Two passes of ``block`` rows over the recording, each block's pages released behind it
    (:mod:`omotion.calibration.blocks`): the column means (the rows summed in order, as
    ``nanmean(g, axis=0)`` sums them), then the moving averages, one column at a time, with their
    running sums carried from block to block. The same numbers as the whole-array arithmetic
    (``uniform_filter1d`` of each (N,) column; ``tests/calibration/test_calibration_blocks.py``)
    with a block's temporaries instead of (N,) ones (~1.1 GB at 24 h, 100 Hz).
    """
    n = len(gyr)
    finite = np.empty(n, dtype=bool)
    sum_g, sum_a = RowSum(gyr.shape[1]), RowSum(acc.shape[1])
    for lo, hi in spans(n, block):
        g, a = np.asarray(gyr[lo:hi], dtype=float), np.asarray(acc[lo:hi], dtype=float)
        f = finite[lo:hi]
        np.logical_and(np.isfinite(g).all(axis=1), np.isfinite(a).all(axis=1), out=f)
        sum_g.add(g, f)
        sum_a.add(a, f)
        release_rows(gyr, lo, hi)
        release_rows(acc, lo, hi)
    mean_g, mean_a = sum_g.total / n, sum_a.total / n
    all_finite = bool(finite.all())
    # the moving means of g (for the rate), g - mean, (g - mean)^2, a - mean, (a - mean)^2, ~finite
    mm = [MovingMean(n, w) for _ in range(16)]
    quiet = np.empty(n, dtype=bool)
    for lo, hi in spans(n, block):
        c0, c1 = mm[0].window(lo, hi)
        fin = finite[c0:c1]
        q = fin[lo - c0 : hi - c0].copy()
        rate = np.zeros(hi - lo)
        k = 0
        sensors = ((gyr, mean_g, p.gyr_std_max_rad_s, True), (acc, mean_a, p.acc_std_max_m_s2, False))
        for x, mean, std_max, with_rate in sensors:
            chunk = np.asarray(x[c0:c1], dtype=float)
            for j in range(chunk.shape[1]):
                g = np.where(fin, chunk[:, j], 0.0)
                if with_rate:
                    f = mm[k].block(g, c0, lo, hi)
                    k += 1
                    rate += f * f
                g -= mean[j]
                m = mm[k].block(g, c0, lo, hi)
                np.multiply(g, g, out=g)
                m2 = mm[k + 1].block(g, c0, lo, hi)
                k += 2
                m2 -= m * m
                np.maximum(m2, 0.0, out=m2)
                np.sqrt(m2, out=m2)
                q &= m2 < std_max
        q &= np.sqrt(rate, out=rate) < p.gyr_mean_max_rad_s
        if not all_finite:  # a window touching a non-finite sample is not quiet
            q &= mm[15].block((~fin).astype(float), c0, lo, hi) == 0
        quiet[lo:hi] = q
        release_rows(gyr, c0, c1)
        release_rows(acc, c0, c1)
    return quiet, finite


Spans = tuple[tuple[float, float], ...]


def detect_rest(
    recording: Recording, params: RestParams | None = None, *, block: int | None = None
) -> tuple[np.ndarray, Spans]:
    """Samples at rest, from gyroscope and accelerometer variance.

    Parameters
    ----------
    recording
        ``gyr`` (N, 3) rad/s and ``acc`` (N, 3) m/s²; the window length comes from the timestamps.
    params
        :class:`RestParams` (defaults when None).

    Returns
    -------
    mask : numpy.ndarray
        (N,) bool, True in the rest runs of at least ``min_duration_s`` (each run shortened by half a
        window at both ends, where the window may reach into motion).
    spans_s : tuple
        ``(start_s, end_s)`` of those runs, seconds since the first sample.

    Notes
    -----
    The smoother has its own detector (:func:`omotion.fusion.smoother.detect_rest`), on purpose: this
    one must find *sure* rest to average a bias and ``|a|`` over (a motion sample let in biases the
    mean), so it keeps only runs of at least ``min_duration_s`` and trims half a window at both ends;
    the smoother needs a per-sample flag for its zero-rate updates and acc noise level, where a short
    pause helps, with no minimum length and thresholds on the norms. Measured on simulated sessions
    (seed 0): the two disagree on 0 % (rest), 0.1 % (figure8), 1.0 % (jog), 1.7 % (paper-protocol,
    the trimmed edges) and 20.7 % (knee-flexion: pauses shorter than 1 s) of the samples
    (docs/decisions.md, "Structure").
    """
    p = params or RestParams()
    n = len(recording)
    if n < 3:
        return np.zeros(n, dtype=bool), ()
    rate = recording.sample_rate_hz
    w = max(3, int(round(p.window_s * rate)))
    quiet = _quiet(recording.gyr, recording.acc, w, p, block)[0]
    starts, stops = runs(quiet)
    time_ns = recording.time_ns
    mask = np.zeros(n, dtype=bool)
    found = []
    half = w // 2
    for s, e in zip(starts, stops, strict=True):
        # a sample is quiet when its centred window is: the half window at each end of a run may
        # reach into the motion's slow start or end, so it is left out (except at the recording's ends)
        s = s + half if s > 0 else s
        e = e - half if e < n else e
        if e - s >= 2 and (t1 := seconds(time_ns, e - 1)) - (t0 := seconds(time_ns, s)) >= p.min_duration_s:
            mask[s:e] = True
            found.append((round(float(t0), 4), round(float(t1), 4)))
    return mask, tuple(found)


def estimate_gyro_bias(
    recording: Recording, params: RestParams | None = None, rest: tuple[np.ndarray, Spans] | None = None
) -> tuple[np.ndarray, GyroCheck]:
    """Gyroscope bias: the mean rate over the rest segments.

    Parameters
    ----------
    recording
        ``gyr`` (N, 3) rad/s, sensor frame.
    params
        :class:`RestParams` (defaults when None).
    rest
        A precomputed :func:`detect_rest` result (mask, spans), or None to detect here.

    Returns
    -------
    bias_rad_s : numpy.ndarray
        (3,) rad/s, zeros when no rest segment was found.
    check : GyroCheck
        ``estimated`` (bool), ``rest_samples``, ``segments``, ``rest_spans_s``, ``min_duration_s``,
        ``bias_std_rad_s`` (3 values, spread of the segments' means when there are several) and
        ``noise_std_rad_s`` (3 values, the rate's std at rest).
    """
    p = params or RestParams()
    mask, spans = rest if rest is not None else detect_rest(recording, p)
    check = dict(
        estimated=bool(mask.any()),
        rest_samples=int(mask.sum()),
        segments=len(spans),
        rest_spans_s=spans,
        min_duration_s=p.min_duration_s,
    )
    if not mask.any():
        return np.zeros(3), GyroCheck(**check)
    # the rest samples only, gathered block by block (the recording's pages released behind)
    g = selected_rows(recording.gyr, mask)
    bias = g.mean(axis=0)
    noise = g.std(axis=0).tolist()
    spread = None
    starts, stops = runs(mask)
    if len(starts) > 1:
        # each segment's rows, consecutive in the selection in the order of the runs
        ends = np.cumsum(stops - starts)
        seg = np.array([g[e - (b - a) : e].mean(axis=0) for a, b, e in zip(starts, stops, ends, strict=True)])
        spread = seg.std(axis=0).tolist()
    return bias, GyroCheck(**check, noise_std_rad_s=noise, bias_std_rad_s=spread)


def check_accelerometer(
    recording: Recording, rest_mask: np.ndarray, thresholds: GateThresholds | None = None
) -> AccCheck:
    """|a| at rest against standard gravity.

    Parameters
    ----------
    recording
        ``acc`` (N, 3) m/s².
    rest_mask
        (N,) bool, the rest samples (from :func:`detect_rest`).
    thresholds
        ``acc_norm_tol_pct`` is the tolerance (defaults when None).

    Returns
    -------
    AccCheck
        ``rest_samples``; when > 0 also ``norm_mean_m_s2``, ``norm_std_m_s2``, ``norm_error_pct``
        (signed, % of g) and ``flagged`` (|error| above the tolerance); ``tolerance_pct``.
    """
    th = thresholds or GateThresholds()
    rest = int(np.count_nonzero(rest_mask))
    if not rest:
        return AccCheck(rest_samples=0, tolerance_pct=th.acc_norm_tol_pct, flagged=False)
    n = selected_values(recording.acc, rest_mask, lambda rows: np.linalg.norm(rows, axis=1))
    err = 100.0 * (float(n.mean()) - STANDARD_GRAVITY) / STANDARD_GRAVITY
    return AccCheck(
        rest_samples=rest,
        tolerance_pct=th.acc_norm_tol_pct,
        flagged=bool(abs(err) > th.acc_norm_tol_pct),
        norm_mean_m_s2=float(n.mean()),
        norm_std_m_s2=float(n.std()),
        norm_error_pct=err,
    )
