"""Range of motion and repetitions, from one orientation (part of :mod:`omotion.reports.analysis`)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from .._spill import blocks, column, median_of_blocks, release_rows
from ..conventions import EULER_SINGULAR_PITCH_DEG, NS_PER_S
from ..errors import ReportError
from ..records import Orientation
from .analysis_types import (
    AXES,
    AnalysisParams,
    AxisRange,
    Repetition,
    RepetitionResult,
    _median,
    _t_s,
    _unwrap_deg,
)

# --------------------------------------------------------------------------------------------------
# Peaks (scipy.signal.find_peaks without importing scipy.signal: ~2 s of CPU at import, see
# docs/decisions.md "Report speed")
# --------------------------------------------------------------------------------------------------


#: Samples per block of :func:`_local_maxima`.
MAXIMA_BLOCK = 1 << 16


def _local_maxima(x: np.ndarray, block: int = MAXIMA_BLOCK) -> np.ndarray:
    """Indices of the local maxima of ``x`` (a plateau: its middle, rounded down), as
    ``scipy.signal.find_peaks`` finds them: strictly higher than the samples either side of the
    plateau; a plateau touching either end of ``x`` is not a peak.

    The runs of equal values are found ``block`` samples at a time, the last run of a block (its end
    and the run after it not yet known) carried into the next: the same comparisons as on the
    whole array (:func:`_local_maxima_whole`, the test's reference), with one block's temporaries
    instead of three integer arrays of the runs (~27 B a sample of a noisy angle).
    """
    n = len(x)
    if n < 3:
        return np.zeros(0, dtype=np.intp)
    block = max(1, int(block))
    out: list[np.ndarray] = []
    pend_s = np.zeros(0, dtype=np.intp)  # the last run seen (its end not known yet): start, value
    pend_v = np.zeros(0)
    prev_v = np.array([np.nan])  # the value of the run before it (NaN: none; never a peak)
    for lo in range(0, n, block):
        hi = min(n, lo + block)
        i0 = max(lo, 1)
        st = np.flatnonzero(x[i0:hi] != x[i0 - 1 : hi - 1]) + i0  # runs starting in the block
        if lo == 0:
            st = np.concatenate(([0], st))
        if not len(st):
            continue
        starts = np.concatenate((pend_s, st)).astype(np.intp)
        v = np.concatenate((pend_v, np.asarray(x[st], dtype=float)))
        before = np.concatenate((prev_v, v[:-1]))
        peak = (v[:-1] > before[:-1]) & (v[:-1] > v[1:])  # every run but the last: its end is known
        ends = starts[1:] - 1
        out.append((starts[:-1][peak] + ends[peak]) // 2)
        pend_s, pend_v, prev_v = starts[-1:], v[-1:], before[-1:]
    return np.concatenate(out).astype(np.intp) if out else np.zeros(0, dtype=np.intp)


def _select_by_distance(peaks: np.ndarray, heights: np.ndarray, distance: int) -> np.ndarray:
    """Keep-mask of ``peaks``: the highest first, each removing the lower ones closer than
    ``distance`` samples (scipy's ``_select_by_peak_distance``, the same order of ties).
    """
    n = len(peaks)
    keep = [True] * n
    if distance <= 1 or n < 2:
        return np.ones(n, dtype=bool)
    pos = peaks.tolist()
    for j in np.argsort(heights)[::-1].tolist():
        if not keep[j]:
            continue
        p = pos[j]
        k = j - 1
        while k >= 0 and p - pos[k] < distance:
            keep[k] = False
            k -= 1
        k = j + 1
        while k < n and pos[k] - p < distance:
            keep[k] = False
            k += 1
    return np.asarray(keep, dtype=bool)


def _nearest_higher(heights: list[float], reverse: bool) -> list[int]:
    """For each entry, the index of the nearest entry before it (after it with ``reverse``) that is
    strictly higher, or -1 (a monotonic stack, O(n)).
    """
    n = len(heights)
    out = [-1] * n
    stack: list[int] = []
    order = range(n - 1, -1, -1) if reverse else range(n)
    for i in order:
        h = heights[i]
        while stack and heights[stack[-1]] <= h:
            stack.pop()
        if stack:
            out[i] = stack[-1]
        stack.append(i)
    return out


#: Local minima per block of :class:`_RangeMin`.
RANGE_MIN_BLOCK = 64


class _RangeMin:
    """Minimum of ``x`` over index ranges [a, b]: the minimum of a range is at one of its ends or at
    a weak local minimum strictly inside, so only those are searched (``pos``, their values ``v``),
    in blocks of :data:`RANGE_MIN_BLOCK`: each block's prefix and suffix minima and a sparse table
    over the blocks' minima. A range within one block is scanned (at most a block's values). About
    two values held per local minimum (a sparse table over all of them held one per level: ~20 at
    24 h, ~40 B a sample of a noisy angle); a minimum is exact, so the same results.
    """

    def __init__(self, x: np.ndarray) -> None:
        n = len(x)
        self.x = x
        # the weak local minima strictly inside, found a block at a time (no (N,) masks)
        found = [np.zeros(0, dtype=np.intp)]
        for lo in range(1, n - 1, MAXIMA_BLOCK):
            hi = min(n - 1, lo + MAXIMA_BLOCK)
            b = x[lo:hi]
            found.append(np.flatnonzero((b <= x[lo - 1 : hi - 1]) & (b <= x[lo + 1 : hi + 1])) + lo)
        self.pos = np.concatenate(found).astype(np.intp)
        del found
        self.v = v = x[self.pos]
        m, w = len(v), RANGE_MIN_BLOCK
        blocks = -(-m // w)
        table = np.full(blocks * w, np.inf)
        table[:m] = v
        table = table.reshape(blocks, w)
        self.prefix = np.minimum.accumulate(table, axis=1).ravel()[:m]
        self.suffix = np.minimum.accumulate(table[:, ::-1], axis=1)[:, ::-1].ravel()[:m]
        levels = [table.min(axis=1)] if blocks else []
        while levels and 2 ** len(levels) <= blocks:
            prev, step = levels[-1], 2 ** (len(levels) - 1)
            levels.append(np.minimum(prev[:-step], prev[step:]))
        self.levels = levels

    def _inside(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """min(v[lo:hi]) of each pair (hi > lo)."""
        w = RANGE_MIN_BLOCK
        first, last = lo // w, (hi - 1) // w
        out = np.empty(len(lo))
        same = first == last
        if same.any():  # within one block: its at most w values, w vectorised steps
            a, b = lo[same], hi[same] - 1
            acc = self.v[a].copy()
            for j in range(1, w):
                np.minimum(acc, self.v[np.minimum(a + j, b)], out=acc)
            out[same] = acc
        apart = ~same
        if apart.any():
            a, b, fa, fb = lo[apart], hi[apart] - 1, first[apart], last[apart]
            r = np.minimum(self.suffix[a], self.prefix[b])
            mid = fb > fa + 1  # whole blocks between: the sparse table over the blocks' minima
            if mid.any():
                c, d = fa[mid] + 1, fb[mid]  # blocks [c, d)
                k = np.floor(np.log2(d - c)).astype(int)
                between = np.empty(len(c))
                for lev in np.unique(k):
                    sel = k == lev
                    tab = self.levels[lev]
                    between[sel] = np.minimum(tab[c[sel]], tab[d[sel] - 2**lev])
                r[mid] = np.minimum(r[mid], between)
            out[apart] = r
        return out

    def __call__(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        out = np.minimum(self.x[a], self.x[b])
        lo = np.searchsorted(self.pos, a, side="right")  # local minima strictly inside (a, b)
        hi = np.searchsorted(self.pos, b, side="left")
        has = hi > lo
        if not has.any() or not len(self.pos):
            return out
        out[has] = np.minimum(out[has], self._inside(lo[has], hi[has]))
        return out


def find_peaks(x: np.ndarray, *, prominence: float, distance: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Peaks of ``x`` with at least ``prominence`` and ``distance`` samples apart: the peaks and
    prominences ``scipy.signal.find_peaks(x, prominence=prominence, distance=distance)`` returns
    (the test checks it on random, quantised and plateau signals), vectorised with numpy.

    Parameters
    ----------
    x : (N,) float
        Finite samples.
    prominence : float
        Smallest prominence kept (same unit as ``x``).
    distance : int
        Smallest distance between peaks, samples (the higher peak wins).

    Returns
    -------
    peaks : (K,) intp
        Indices, increasing.
    prominences : (K,) float
    """
    x = np.asarray(x, dtype=float)
    if distance < 1:
        raise ReportError("peak distance must be at least one sample", expected=">= 1", found=str(distance))
    cand = _local_maxima(x)  # every local maximum: the walls that bound a peak's prominence
    peaks = cand[_select_by_distance(cand, x[cand], int(math.ceil(distance)))]
    if not len(peaks):
        return peaks, np.zeros(0)
    # the prominence of a peak of height h: h minus the higher of the lowest points between it and
    # the nearest higher sample on either side (or the end of x). The nearest higher sample lies on
    # the slope of the nearest higher local maximum, and the samples between that maximum and the
    # sample are all higher than h, so the lowest point up to that maximum is the same.
    hc = x[cand].tolist()
    left_of = _nearest_higher(hc, reverse=False)
    right_of = _nearest_higher(hc, reverse=True)
    idx = np.searchsorted(cand, peaks)
    left = np.array([left_of[i] for i in idx.tolist()], dtype=np.intp)
    right = np.array([right_of[i] for i in idx.tolist()], dtype=np.intp)
    a = np.where(left >= 0, cand[np.maximum(left, 0)], 0)
    b = np.where(right >= 0, cand[np.maximum(right, 0)], len(x) - 1)
    rmin = _RangeMin(x)
    prom = x[peaks] - np.maximum(rmin(a, peaks), rmin(peaks, b))
    ok = prom >= prominence
    return peaks[ok], prom[ok]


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
    # one angle at a time as float64, read block by block (a float32 record in a spilled store is
    # not copied whole, nor brought back into memory whole)
    e = orientation.euler_deg
    use = None if mask is None else np.asarray(mask, dtype=bool)
    singular = _singular(e)
    out = []
    for i, axis in enumerate(AXES):
        if axis == "yaw" and not orientation.heading_available:
            continue
        a = column(e, i)
        if axis != "pitch":
            a[singular] = np.nan
        if use is not None:
            a[~use] = np.nan
        u = _unwrap_deg(a, own=True)
        del a
        if not np.isfinite(u).any():
            continue
        imin, imax = _first_extreme(u, largest=False), _first_extreme(u, largest=True)
        lo, hi = float(u[imin]), float(u[imax])
        del u
        t_min, t_max = _t_at(orientation.time_ns, imin), _t_at(orientation.time_ns, imax)
        out.append(AxisRange(axis, lo, hi, hi - lo, t_min, t_max))
    return tuple(out)


def axis_angle_deg(orientation: Orientation, axis: str) -> np.ndarray:
    """One Euler angle of an estimate, degrees (N,), unwrapped across ±180°; roll and yaw NaN where
    |pitch| > 89° (singular). The signal that ROM and repetitions are taken from.
    """
    i = AXES.index(axis)
    e = orientation.euler_deg  # one angle at a time as float64, read block by block
    a = column(e, i)
    if axis != "pitch":
        a[_singular(e)] = np.nan
    return _unwrap_deg(a, own=True)


def _singular(euler_deg: np.ndarray) -> np.ndarray:
    """(N,) bool: |pitch| > :data:`~omotion.conventions.EULER_SINGULAR_PITCH_DEG` (roll and yaw
    undefined there), from the pitch column read block by block (no (N,) float64 made).
    """
    out = np.empty(len(euler_deg), dtype=bool)
    for lo, hi in blocks(euler_deg):
        out[lo:hi] = np.abs(np.asarray(euler_deg[lo:hi, 1], dtype=float)) > EULER_SINGULAR_PITCH_DEG
    return out


def _first_extreme(u: np.ndarray, *, largest: bool, block: int = 1 << 16) -> int:
    """``int(np.nanargmax(u))`` (``largest``) or ``int(np.nanargmin(u))`` of an (N,) float array
    with a value that is not NaN, ``block`` values at a time (np.nanargmin's copy of ``u`` made per
    block only): the first sample of the extreme, as the whole array's.
    """
    best, at = None, -1
    for lo in range(0, len(u), max(1, int(block))):
        b = u[lo : lo + block]
        if np.isnan(b).all():
            continue
        j = int(np.nanargmax(b) if largest else np.nanargmin(b))
        if best is None or (b[j] > best if largest else b[j] < best):
            best, at = b[j], lo + j
    return at


def _t_at(time_ns: np.ndarray, i: int) -> float:
    """Sample ``i``'s time, seconds since the first sample: ``_t_s(time_ns)[i]`` (the same division of
    the same integer) without the (N,) array.
    """
    return float((time_ns[i] - time_ns[0]) / NS_PER_S)


def main_axis(rom: Sequence[AxisRange]) -> str:
    """The axis with the largest range of motion (the movement's main axis)."""
    if not rom:
        raise ReportError(
            "no axis has a range of motion", expected="at least one finite angle", found="all NaN"
        )
    return max(rom, key=lambda r: r.range_deg).axis


class _Times:
    """The sample times of :func:`find_repetitions`, seconds since the first sample: the given
    (N,) array, or computed from ``time_ns`` where needed (the same numbers as
    ``(time_ns - time_ns[0]) / NS_PER_S``, element by element, without holding the (N,) array).
    """

    def __init__(self, t_s: np.ndarray | None, time_ns: np.ndarray | None) -> None:
        self.t = None if t_s is None else np.asarray(t_s, dtype=float)
        self.ns = time_ns
        self.shape = self.t.shape if self.t is not None else (len(time_ns),)
        self.ndim = 1 if self.t is None else self.t.ndim

    def __len__(self) -> int:
        return self.shape[0]

    def at(self, i: int) -> float:
        return float(self.t[i]) if self.t is not None else _t_at(self.ns, i)

    def whole(self) -> np.ndarray:
        return self.t if self.t is not None else _t_s(self.ns)

    def median_period(self, block: int = 1 << 16) -> float:
        """``np.median(np.diff(t))`` (the differences of the times made block by block, their median
        found without the (N - 1,) array: :func:`omotion._spill.median_of_blocks`).
        """
        n = len(self)
        if self.t is not None:
            return float(np.median(np.diff(self.t)))
        t0 = self.ns[0]

        def diffs(lo: int, hi: int) -> np.ndarray:  # differences lo .. hi - 1
            tb = (self.ns[lo : hi + 1] - t0) / NS_PER_S
            release_rows(self.ns, lo, hi)  # a spilled recording's times: out of memory again
            return tb[1:] - tb[:-1]

        return median_of_blocks(diffs, n - 1, block)


def find_repetitions(
    t_s: np.ndarray | None,
    angle_deg: np.ndarray,
    *,
    axis: str = "angle",
    rate_dps: np.ndarray | None = None,
    params: AnalysisParams | None = None,
    time_ns: np.ndarray | None = None,
    rate_of: Callable[[int, int], np.ndarray] | None = None,
) -> RepetitionResult:
    """Repetitions of a movement on one axis and the peak angular rate in each.

    Peaks are excursions away from the rest position (the side of the median with the larger
    excursion), found with :func:`find_peaks` (the result of :func:`scipy.signal.find_peaks`),
    prominence ≥ max(``min_prominence_deg``, ``rel_prominence`` × range) and peaks at least
    ``min_rep_period_s`` apart. A repetition spans from
    the lowest point before its peak to the lowest point after it (bounded by the neighbouring peaks).

    Parameters
    ----------
    t_s : (N,) float, or None with ``time_ns``
        Time, s.
    angle_deg : (N,) float
        The angle on the movement axis, degrees (unwrapped; NaN allowed and interpolated over).
    axis : str
        Name of the axis (for the record).
    rate_dps : (N,) float, optional
        Angular rate magnitude, deg/s (e.g. the norm of the bias-corrected gyroscope). When absent the
        rate is the absolute time derivative of ``angle_deg``.
    params : AnalysisParams, optional
    time_ns : (N,) int64, optional
        The sample times, ns, instead of ``t_s`` (``t_s = (time_ns - time_ns[0]) / 1e9``, computed
        where needed: the same result without an (N,) float64 time held).
    rate_of : callable (lo, hi) → (hi - lo,) deg/s, optional
        The angular rate of samples ``lo .. hi - 1`` instead of ``rate_dps`` (read for each
        repetition's samples only: :func:`omotion.reports.analysis.gyro_rate_of`; the same numbers
        when it gives the rows of the whole rate).

    Returns
    -------
    RepetitionResult
    """
    p = params or AnalysisParams()
    times = _Times(t_s, time_ns if t_s is None else None)
    x = np.asarray(angle_deg, dtype=float)
    if times.shape != x.shape or times.ndim != 1:
        raise ReportError(
            "time and angle must be 1-D arrays of one length",
            where="find_repetitions",
            expected="(N,) and (N,)",
            found=f"{times.shape} and {x.shape}",
        )
    ok = np.isfinite(x)
    if ok.sum() < 3:
        return RepetitionResult(axis, 1, math.nan, (), "none")
    if not ok.all():
        t = times.whole()
        x = np.interp(t, t[ok], x[ok])
        del t
    del ok
    rate = None
    if rate_of is not None:
        rate_source = "gyroscope"
    elif rate_dps is None:
        rate = np.abs(np.gradient(x, times.whole()))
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
    period = times.median_period() if len(times) > 1 else 1.0  # (its temporaries before y's)
    med = _median(x)  # (np.median's value without its copy of x)
    direction = 1 if (np.max(x) - med) >= (med - np.min(x)) else -1
    rng = float(np.max(x) - np.min(x))
    prominence = max(p.min_prominence_deg, p.rel_prominence * rng)
    distance = max(1, int(round(p.min_rep_period_s / period)))
    # y = -x negated in place when the direction is -1 (no second (N,) float64), and negated back
    # after (a sign flip twice: the caller's angle bit for bit); 1 * x is x, value for value
    flip = direction == -1 and x.flags.writeable
    y = np.negative(x, out=x) if flip else (x if direction == 1 else -x)
    try:
        peaks, prominences = find_peaks(y, prominence=prominence, distance=distance)
        reps = []
        for k, pk in enumerate(peaks):
            lo = peaks[k - 1] if k > 0 else 0
            hi = peaks[k + 1] if k + 1 < len(peaks) else len(y) - 1
            start = lo + int(np.argmin(y[lo : pk + 1]))
            end = pk + int(np.argmin(y[pk : hi + 1]))
            if end < start:
                peak_rate = math.nan
            elif rate_of is not None:
                peak_rate = float(np.nanmax(np.abs(rate_of(int(start), int(end) + 1))))
            else:
                peak_rate = float(np.nanmax(rate[start : end + 1]))
            reps.append(
                Repetition(
                    k + 1, times.at(start), times.at(int(pk)), times.at(end), float(prominences[k]), peak_rate
                )
            )
    finally:
        if flip:
            np.negative(x, out=x)
    return RepetitionResult(axis, direction, float(prominence), tuple(reps), rate_source)
