"""Range of motion and repetitions, from one orientation (part of :mod:`omotion.reports.analysis`)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.signal import find_peaks

from ..conventions import EULER_SINGULAR_PITCH_DEG
from ..errors import ReportError
from ..records import Orientation
from .analysis_types import (
    AXES,
    AnalysisParams,
    AxisRange,
    Repetition,
    RepetitionResult,
    _t_s,
    _unwrap_deg,
)

# --------------------------------------------------------------------------------------------------
# Range of motion and repetitions
# --------------------------------------------------------------------------------------------------


def range_of_motion(orientation: Orientation, *, mask: np.ndarray | None = None) -> tuple[AxisRange, ...]:
    """Min, max and range of roll, pitch, yaw of one orientation estimate.

    Parameters
    ----------
    orientation : Orientation
        ``euler_deg`` (N, 3) roll, pitch, yaw in degrees. Angles are unwrapped across ±180° before the
        range is taken, so a turn through 180° is not a 360° range. Yaw is skipped when the filter has no
        heading; roll and yaw are skipped where |pitch| > 89° (singular).
    mask : (N,) bool, optional
        Samples to use (default all).

    Returns
    -------
    tuple of AxisRange
        One per available axis, in the order roll, pitch, yaw.
    """
    e = np.asarray(orientation.euler_deg, dtype=float)
    t = _t_s(orientation.time_ns)
    use = np.ones(len(e), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    singular = np.abs(e[:, 1]) > EULER_SINGULAR_PITCH_DEG
    out = []
    for i, axis in enumerate(AXES):
        if axis == "yaw" and not orientation.heading_available:
            continue
        a = e[:, i].copy()
        if axis != "pitch":
            a[singular] = np.nan
        a[~use] = np.nan
        u = _unwrap_deg(a)
        if not np.isfinite(u).any():
            continue
        imin, imax = int(np.nanargmin(u)), int(np.nanargmax(u))
        out.append(
            AxisRange(
                axis, float(u[imin]), float(u[imax]), float(u[imax] - u[imin]), float(t[imin]), float(t[imax])
            )
        )
    return tuple(out)


def axis_angle_deg(orientation: Orientation, axis: str) -> np.ndarray:
    """One Euler angle of an estimate, degrees (N,), unwrapped across ±180°; roll and yaw NaN where
    |pitch| > 89° (singular). The signal that ROM and repetitions are taken from.
    """
    i = AXES.index(axis)
    a = np.asarray(orientation.euler_deg, dtype=float)[:, i].copy()
    if axis != "pitch":
        a[np.abs(np.asarray(orientation.euler_deg, dtype=float)[:, 1]) > EULER_SINGULAR_PITCH_DEG] = np.nan
    return _unwrap_deg(a)


def main_axis(rom: Sequence[AxisRange]) -> str:
    """The axis with the largest range of motion (the movement's main axis)."""
    if not rom:
        raise ReportError(
            "no axis has a range of motion", expected="at least one finite angle", found="all NaN"
        )
    return max(rom, key=lambda r: r.range_deg).axis


def find_repetitions(
    t_s: np.ndarray,
    angle_deg: np.ndarray,
    *,
    axis: str = "angle",
    rate_dps: np.ndarray | None = None,
    params: AnalysisParams | None = None,
) -> RepetitionResult:
    """Repetitions of a movement on one axis and the peak angular rate in each.

    Peaks are excursions away from the rest position (the side of the median with the larger
    excursion), found with :func:`scipy.signal.find_peaks`, prominence ≥ max(``min_prominence_deg``,
    ``rel_prominence`` × range) and peaks at least ``min_rep_period_s`` apart. A repetition spans from
    the lowest point before its peak to the lowest point after it (bounded by the neighbouring peaks).

    Parameters
    ----------
    t_s : (N,) float
        Time, s.
    angle_deg : (N,) float
        The angle on the movement axis, degrees (unwrapped; NaN allowed and interpolated over).
    axis : str
        Name of the axis (for the record).
    rate_dps : (N,) float, optional
        Angular rate magnitude, deg/s (e.g. the norm of the bias-corrected gyroscope). When absent the
        rate is the absolute time derivative of ``angle_deg``.
    params : AnalysisParams, optional

    Returns
    -------
    RepetitionResult
    """
    p = params or AnalysisParams()
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(angle_deg, dtype=float)
    if t.shape != x.shape or t.ndim != 1:
        raise ReportError(
            "time and angle must be 1-D arrays of one length",
            where="find_repetitions",
            expected="(N,) and (N,)",
            found=f"{t.shape} and {x.shape}",
        )
    ok = np.isfinite(x)
    if ok.sum() < 3:
        return RepetitionResult(axis, 1, math.nan, (), "none")
    if not ok.all():
        x = np.interp(t, t[ok], x[ok])
    if rate_dps is None:
        rate = np.abs(np.gradient(x, t))
        rate_source = "angle"
    else:
        rate = np.abs(np.asarray(rate_dps, dtype=float))
        if rate.shape != x.shape:
            raise ReportError(
                "angular rate must have one value per sample",
                where="find_repetitions",
                expected=str(x.shape),
                found=str(rate.shape),
            )
        rate_source = "gyroscope"
    med = float(np.median(x))
    direction = 1 if (np.max(x) - med) >= (med - np.min(x)) else -1
    y = direction * x
    rng = float(np.max(x) - np.min(x))
    prominence = max(p.min_prominence_deg, p.rel_prominence * rng)
    period = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    distance = max(1, int(round(p.min_rep_period_s / period)))
    peaks, props = find_peaks(y, prominence=prominence, distance=distance)
    reps = []
    for k, pk in enumerate(peaks):
        lo = peaks[k - 1] if k > 0 else 0
        hi = peaks[k + 1] if k + 1 < len(peaks) else len(y) - 1
        start = lo + int(np.argmin(y[lo : pk + 1]))
        end = pk + int(np.argmin(y[pk : hi + 1]))
        peak_rate = float(np.nanmax(rate[start : end + 1])) if end >= start else math.nan
        reps.append(
            Repetition(
                k + 1, float(t[start]), float(t[pk]), float(t[end]), float(props["prominences"][k]), peak_rate
            )
        )
    return RepetitionResult(axis, direction, float(prominence), tuple(reps), rate_source)
