"""Rest detection, gyroscope bias and the accelerometer check."""

from __future__ import annotations

import numpy as np

from ..conventions import NS_PER_S, STANDARD_GRAVITY
from ..moving_average import uniform_filter1d
from ..records import Recording
from ..spans import runs
from .metrics import AccCheck, GyroCheck
from .params import GateThresholds, RestParams


def _moving_std(x: np.ndarray, w: int) -> np.ndarray:
    """Centred moving standard deviation over ``w`` samples, per column, (N, 3) (the whole-array form;
    :func:`detect_rest` computes the same numbers one column at a time, :func:`_quiet_columns`).
    """
    x = x - np.nanmean(x, axis=0)
    m = uniform_filter1d(x, w, axis=0, mode="nearest")
    m2 = uniform_filter1d(x * x, w, axis=0, mode="nearest")
    return np.sqrt(np.maximum(m2 - m * m, 0.0))


def _quiet_columns(
    x: np.ndarray, finite: np.ndarray, w: int, std_max: float, rate: np.ndarray | None = None
) -> np.ndarray:
    """``(_moving_std(g, w) < std_max).all(axis=1)`` for ``g = where(finite, x, 0)``, one column at a
    time: the same arithmetic (the column means as ``nanmean(g, axis=0)`` sums them, row after row;
    ``uniform_filter1d`` filters each column as its own line either way), so the same booleans, with
    (N,) float64 temporaries instead of (N, 3) ones (~48 B a sample at the peak instead of ~170:
    1.45 GB at 24 h, 100 Hz). With ``rate`` ((N,) float64, zeros), adds the square of each column's
    moving mean of ``g`` to it (``norm(uniform_filter1d(g), axis=1)**2`` before the root).
    """
    n = len(x)
    # nanmean(g, axis=0) of g without NaN: the rows summed in order (numpy's reduction along axis 0),
    # the non-finite rows as zeros (skipped: x + 0.0 is x)
    mean = np.add.reduce(x, axis=0, where=finite[:, None], initial=0.0) / n
    quiet = np.ones(n, dtype=bool)
    for j in range(x.shape[1]):
        g = np.where(finite, x[:, j], 0.0)
        if rate is not None:
            f = uniform_filter1d(g, w, mode="nearest")
            rate += f * f
            del f
        g -= mean[j]
        m = uniform_filter1d(g, w, mode="nearest")
        np.multiply(g, g, out=g)
        m2 = uniform_filter1d(g, w, mode="nearest")
        del g
        m2 -= m * m
        np.maximum(m2, 0.0, out=m2)
        np.sqrt(m2, out=m2)
        quiet &= m2 < std_max
    return quiet


Spans = tuple[tuple[float, float], ...]


def detect_rest(recording: Recording, params: RestParams | None = None) -> tuple[np.ndarray, Spans]:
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
    gyr = np.asarray(recording.gyr, dtype=float)
    acc = np.asarray(recording.acc, dtype=float)
    finite = np.isfinite(gyr).all(axis=1) & np.isfinite(acc).all(axis=1)
    # column by column (_quiet_columns): the whole-array form's numbers with a third of its memory
    rate_sq = np.zeros(n)
    quiet = _quiet_columns(gyr, finite, w, p.gyr_std_max_rad_s, rate=rate_sq)
    quiet &= _quiet_columns(acc, finite, w, p.acc_std_max_m_s2)
    quiet &= np.sqrt(rate_sq, out=rate_sq) < p.gyr_mean_max_rad_s
    del rate_sq
    quiet &= finite
    # a window touching a non-finite sample is not quiet
    if not finite.all():
        quiet &= uniform_filter1d((~finite).astype(float), w, mode="nearest") == 0
    starts, stops = runs(quiet)
    t = (recording.time_ns - recording.time_ns[0]) / NS_PER_S
    mask = np.zeros(n, dtype=bool)
    spans = []
    half = w // 2
    for s, e in zip(starts, stops, strict=True):
        # a sample is quiet when its centred window is: the half window at each end of a run may
        # reach into the motion's slow start or end, so it is left out (except at the recording's ends)
        s = s + half if s > 0 else s
        e = e - half if e < n else e
        if e - s >= 2 and t[e - 1] - t[s] >= p.min_duration_s:
            mask[s:e] = True
            spans.append((round(float(t[s]), 4), round(float(t[e - 1]), 4)))
    return mask, tuple(spans)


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
    g = np.asarray(recording.gyr, dtype=float)
    bias = g[mask].mean(axis=0)
    noise = g[mask].std(axis=0).tolist()
    spread = None
    starts, stops = runs(mask)
    if len(starts) > 1:
        seg = np.array([g[s:e].mean(axis=0) for s, e in zip(starts, stops, strict=True)])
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
    n = np.linalg.norm(np.asarray(recording.acc, dtype=float)[rest_mask], axis=1)
    err = 100.0 * (float(n.mean()) - STANDARD_GRAVITY) / STANDARD_GRAVITY
    return AccCheck(
        rest_samples=rest,
        tolerance_pct=th.acc_norm_tol_pct,
        flagged=bool(abs(err) > th.acc_norm_tol_pct),
        norm_mean_m_s2=float(n.mean()),
        norm_std_m_s2=float(n.std()),
        norm_error_pct=err,
    )
