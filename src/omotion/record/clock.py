"""The device clock: unwrapping the 32-bit ``timestamp_us`` counter, and its mapping to UTC.

Sample times are the device's: ``time_ns = start_ns + 1000 · (counter − counter₀)`` with the
counter unwrapped exactly as ``omotion ingest`` unwraps it (a step back of less than 2**31 µs is a
step back, not a wrap), so the sample spacing carries no host jitter and the journal ingests to the
same times. ``start_ns`` is the device header's ``start_time`` or, without one, the host receive time
of the segment's first sample.

:class:`ClockFit` is an online line under (device time, host receive time) points: its offset and
drift give UTC of any sample, ``utc_ns = fit(time_ns)``, without host jitter (a ±500 ppm crystal
drifts 1.8 s an hour, far more than the jitter; the fit follows it). Only the last line of each read
is a point (the bytes before it waited in buffers, it did not), of those only the soonest received
per quarter second of device time, and the line is the lower envelope's (latency only adds).
"""

from __future__ import annotations

import bisect
import copy
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["COUNTER_MOD", "CounterUnwrap", "ClockFit", "ClockModel"]

#: The device counter wraps at 2**32 µs (71.6 minutes).
COUNTER_MOD = 2**32


class CounterUnwrap:
    """Unwraps consecutive 32-bit µs counter values into µs since the segment's first value.

    ``feed`` may be called with any number of values; the result equals the raw reader's unwrap of
    the concatenation (``cumsum`` of the steps modulo 2**32, steps of 2**31 or more taken as steps
    back).
    """

    def __init__(self) -> None:
        self.last: int | None = None
        self.total = 0  # unwrapped value of ``last``
        self.wraps = 0

    def feed(self, counter: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(unwrapped µs int64 (N,), valid (N,) bool, wrapped here (N,) bool) for ``counter`` (N,) float.

        Values that are not an integer in 0 .. 2**32-1 are invalid (their unwrapped value is 0 and
        they do not advance the counter).
        """
        t = np.asarray(counter, dtype=np.float64)
        valid = (t == np.floor(t)) & (t >= 0) & (t < COUNTER_MOD)
        out = np.zeros(len(t), dtype=np.int64)
        wrapped = np.zeros(len(t), dtype=bool)
        c = t[valid].astype(np.int64)
        if len(c) == 0:
            return out, valid, wrapped
        prev = np.concatenate([[self.last if self.last is not None else c[0]], c[:-1]])
        raw = c - prev
        d = raw % COUNTER_MOD
        d[d >= COUNTER_MOD // 2] -= COUNTER_MOD
        w = (raw < 0) & (d > 0)
        un = self.total + np.cumsum(d)
        out[valid] = un
        wrapped[np.flatnonzero(valid)[w]] = True
        self.last = int(c[-1])
        self.total = int(un[-1])
        self.wraps += int(w.sum())
        return out, valid, wrapped


@dataclass(frozen=True)
class ClockModel:
    """UTC of a device time: ``utc_ns = host_ref_ns + slope · (time_ns − device_ref_ns)``.

    ``slope``: host seconds per device second (1 − drift); ``device_clock_error_ppm``: how fast the
    device clock runs (positive: it counts more than real time); ``rms_residual_ms``: scatter of the
    receive times about the line (host latency jitter); ``points``: points fitted.
    """

    device_ref_ns: int
    host_ref_ns: float
    slope: float
    rms_residual_ms: float
    points: int

    @property
    def device_clock_error_ppm(self) -> float:
        return (1.0 / self.slope - 1.0) * 1e6 if self.slope > 0 else float("nan")

    def utc_ns(self, time_ns: np.ndarray | int) -> np.ndarray:
        """UTC epoch ns (float64 → int64 rounded) of device times ``time_ns``."""
        x = (np.asarray(time_ns, dtype=np.int64) - self.device_ref_ns).astype(np.float64)
        return np.rint(self.host_ref_ns + self.slope * x).astype(np.int64)

    def to_dict(self) -> dict[str, float | int]:
        return {
            "model": "utc_ns = host_ref_ns + slope * (time_ns - device_ref_ns)",
            "device_ref_ns": self.device_ref_ns,
            "host_ref_ns": int(round(self.host_ref_ns)),
            "slope": self.slope,
            "device_clock_error_ppm": self.device_clock_error_ppm,
            "offset_ms_at_start": (self.host_ref_ns - self.device_ref_ns) / 1e6,
            "rms_residual_ms": self.rms_residual_ms,
            "points": self.points,
        }


#: Device-time window of the clock fit: one point per window, the one received soonest.
CLOCK_WINDOW_S = 0.25


class ClockFit:
    """Online fit of host receive time against device time: the line under the lower envelope.

    Host latency only ever adds (buffers, scheduling): in each :data:`CLOCK_WINDOW_S` of device time
    only the point with the smallest receive-minus-device time is kept, and the line is the one that
    lies under every kept point and as close to them as a whole: it minimises the sum of the points'
    heights above it (the linear programme of Moon, Skelly and Towsley, "Estimation and removal of
    clock skew from network delay measurements", 1999). Its solution is the edge of the points' lower
    convex hull over their mean device time, so only the hull (a few points) and the mean are kept,
    updated as the points come (device times increase: a monotone chain). A window delayed as a
    whole (a stall of the receiving process) lies above the hull and moves the line not at all,
    where a least-squares line through the windows' minima was pulled up by it (synthetic stalls of
    0.3-1.5 s every few seconds: 40-190 ms off, this line 0.1 ms, the latency floor; tests/record/
    test_record_clock.py; docs/decisions.md). Coordinates are integer nanoseconds relative
    to the first point (the hull's orientation tests are exact); ``rms_residual_ms`` is the points'
    scatter about the line (the latency above the floor), from Welford moments.
    """

    def __init__(self, window_ns: int = int(CLOCK_WINDOW_S * 1e9)) -> None:
        self.window_ns = window_ns
        self.n = 0
        self.seen = 0
        self._x0: int | None = None
        self._y0 = 0
        self._mx = self._mr = 0.0
        self._sxx = self._sxr = self._srr = 0.0
        self._hull: list[tuple[int, int]] = []  # the lower convex hull of the folded points
        self._win: tuple[int, int, int] | None = None  # (window index, x, y) of its best point

    def add(self, device_ns: int, host_ns: int) -> None:
        """One point: a sample's device time (``time_ns``) and the host time it was received."""
        if self._x0 is None:
            self._x0, self._y0 = int(device_ns), int(host_ns)
        self.seen += 1
        x = int(device_ns) - self._x0
        y = int(host_ns) - self._y0
        w = x // self.window_ns
        if self._win is not None and w != self._win[0]:
            self._fold(self._win[1], self._win[2])
            self._win = None
        if self._win is None or y - x < self._win[2] - self._win[1]:
            self._win = (w, x, y)

    def _fold(self, x: int, y: int) -> None:
        self.n += 1
        # moments of (x, r = y - x): r is the latency plus the drift, small, so that the residual
        # about a line of slope near 1 is not lost to cancellation in float64 over a day
        fx, fr = float(x), float(y - x)
        dx = fx - self._mx
        dr = fr - self._mr
        self._mx += dx / self.n
        self._mr += dr / self.n
        self._sxx += dx * (fx - self._mx)
        self._sxr += dx * (fr - self._mr)
        self._srr += dr * (fr - self._mr)
        h = self._hull
        if h and x <= h[-1][0]:  # not after the last point (a counter reset starts a new segment)
            if y < h[-1][1] and x == h[-1][0]:
                h.pop()
            else:
                return
        while len(h) >= 2:
            (ox, oy), (ax, ay) = h[-2], h[-1]
            if (ax - ox) * (y - oy) - (ay - oy) * (x - ox) > 0:  # a left turn: convex from below
                break
            h.pop()
        h.append((x, y))

    def model(self) -> ClockModel | None:
        """The current line (slope 1 until two windows span some time); None before any point."""
        if self._x0 is None:
            return None
        fit = copy.copy(self)
        fit._hull = list(self._hull)
        if fit._win is not None:
            fit._fold(fit._win[1], fit._win[2])
        h = fit._hull
        if len(h) < 2:
            slope, (xa, ya) = 1.0, h[0]
        else:
            # the hull's edge over the mean device time (the hull spans every point's x)
            i = min(max(bisect.bisect_right([p[0] for p in h], fit._mx) - 1, 0), len(h) - 2)
            (xa, ya), (xb, yb) = h[i], h[i + 1]
            slope = (yb - ya) / (xb - xa)
        intercept = ya - slope * xa  # host time at device time x0, relative to y0
        b = (yb - ya - (xb - xa)) / (xb - xa) if len(h) >= 2 else 0.0  # slope - 1, in r = y - x
        gap = fit._mr - intercept - b * fit._mx  # the mean point's height above the line
        res = fit._srr - 2.0 * b * fit._sxr + b * b * fit._sxx + fit.n * gap * gap
        rms = math.sqrt(max(0.0, res) / fit.n) / 1e6
        return ClockModel(fit._x0, float(fit._y0 + intercept), float(slope), rms, fit.n)
