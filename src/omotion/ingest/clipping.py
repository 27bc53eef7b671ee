"""Clipping below the profile's range: a sensor axis flat at its session extreme.

A device whose full-scale range is set lower than its profile says (a gyroscope at ±250 °/s where
the O-Motion profile has ±2000) never reaches the profile's limit, so the saturation check
(``|value|`` at the range limit) does not see it; but every sample beyond its real range is written
as the range itself: the axis sits **flat at its extreme** for a few samples on every fast
movement. Nothing downstream sees it either: on a simulated knee swing clipped at 90 °/s (true
peak 117 °/s) the range of motion changes by 0.5° (the filters' accelerometer correction) while
the reported peak angular rate is 90 °/s, exit 0.

The rule (:class:`Plateaus`, per axis and sign of the accelerometer and the gyroscope, streamed
block by block): the axis' extreme over the session, the samples exactly at it, and its
*plateaus* (runs of two or more consecutive samples exactly at it). An axis is clipped when its
extreme

- is held in at least :data:`MIN_PLATEAUS` plateaus and :data:`MIN_SAMPLES` samples: a smooth
  signal's maximum is reached once (at 100 Hz a 117 °/s swing changes by 0.014 °/s across its peak:
  a quantised export can repeat its peak once, not on several separate movements to the last
  digit);
- is at least :data:`FLOOR` from zero (gyroscope 30 °/s, accelerometer 1.5 g): an axis at rest
  repeats its noise's extremes (a quantised export of a still sensor), never at such values;
- is below the profile's limit (at the limit, the saturation check's finding says it).

Reported as a ``saturation`` finding of the sensor (kept, a warning; the report's saturation flag
covers the samples from the first to the last at a clipped extreme), naming the axis, the value
and the plateaus.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Plateaus (runs of >= 2 consecutive samples exactly at the extreme) that make an axis clipped.
MIN_PLATEAUS = 3

#: Samples exactly at the extreme that make an axis clipped.
MIN_SAMPLES = 10

#: The smallest |extreme| judged, SI units (gyroscope 30 °/s in rad/s; accelerometer 1.5 g in m/s²).
FLOOR = {"gyr": np.deg2rad(30.0), "acc": 1.5 * 9.80665}

#: The sensors judged (a magnetometer's range is seldom reached; a stuck one is the calibration's).
SENSORS = ("acc", "gyr")


@dataclass
class _Extreme:
    """One axis and sign (values times ``sign``: always a maximum)."""

    value: float = -np.inf
    count: int = 0
    plateaus: int = 0
    run: int = 0  # length of the run at the extreme that reached the end of the last block
    first: int = -1
    last: int = -1
    lines: list[int] = field(default_factory=list)

    def feed(
        self, top: float, a: np.ndarray, j: int, sign: int, lines: np.ndarray, n0: int, max_lines: int
    ) -> None:
        """A block ``a`` (k, 3) whose column ``j`` times ``sign`` has ``top`` as its largest value
        (the column is compared only when ``top`` reaches the extreme so far: most blocks of a
        session stay below it; the runs are found from the indices at it, O(their number)).
        """
        if top > self.value:  # a new extreme: what was counted at the old one is not at it
            self.value, self.count, self.plateaus, self.run = top, 0, 0, 0
            self.first = self.last = -1
            self.lines = []
        if top != self.value or not np.isfinite(top):  # never at it here: an open run ends before
            self._close()
            return
        idx = np.flatnonzero(a[:, j] == sign * self.value)
        self.count += len(idx)
        if self.first < 0:
            self.first = n0 + int(idx[0])
        self.last = n0 + int(idx[-1])
        room = max_lines - len(self.lines)
        if room > 0:
            self.lines.extend(int(v) for v in lines[idx[:room]])
        # the runs of consecutive indices, the first one continuing the last block's open run when
        # it starts the block
        cut = np.flatnonzero(np.diff(idx) != 1) + 1
        lengths = np.diff(np.concatenate(([0], cut, [len(idx)])))
        if idx[0] == 0:
            lengths[0] += self.run
        else:
            self._close()
        if idx[-1] == len(a) - 1:  # the last run stays open into the next block
            self.run = int(lengths[-1])
            lengths = lengths[:-1]
        else:
            self.run = 0
        self.plateaus += int(np.count_nonzero(lengths >= 2))

    def _close(self) -> None:
        if self.run >= 2:
            self.plateaus += 1
        self.run = 0


@dataclass(frozen=True)
class Clipped:
    """A sensor's clipped axes: ``axes`` (axis name, signed extreme in SI units, samples, plateaus),
    the samples from ``first`` to ``last`` (indices of the kept rows) and up to the finding's number
    of file ``lines``, ``count`` the samples at a clipped extreme.
    """

    sensor: str
    axes: tuple[tuple[str, float, int, int], ...]
    count: int
    first: int
    last: int
    lines: tuple[int, ...]


class Plateaus:
    """The extremes of the accelerometer's and the gyroscope's axes over the rows fed so far."""

    def __init__(self, max_lines: int) -> None:
        self.max_lines = max_lines
        self._x = {(s, j, sign): _Extreme() for s in SENSORS for j in range(3) for sign in (1, -1)}

    def feed(self, sensor: str, a: np.ndarray, lines: np.ndarray, n0: int) -> None:
        """A block of ``sensor``'s kept rows ``a`` (k, 3), SI units, their file ``lines`` (k,), the
        first one the ``n0``-th kept row.
        """
        if sensor not in SENSORS or not len(a):
            return
        # each column's extremes (numpy's strided reductions: ~0.7 ms for six per 32 k rows at load 9;
        # a numba kernel took half that, but its first call, loading it from numba's cache, 0.49 s in
        # a fresh process at load 12: paid by every process that ingests)
        tops = [float(a[:, j].max()) for j in range(3)]
        bottoms = [float(a[:, j].min()) for j in range(3)]
        for j in range(3):
            self._x[(sensor, j, 1)].feed(tops[j], a, j, 1, lines, n0, self.max_lines)
            self._x[(sensor, j, -1)].feed(-bottoms[j], a, j, -1, lines, n0, self.max_lines)

    def clipped(self, sensor: str, limit: float | None) -> Clipped | None:
        """``sensor``'s axes flat at an extreme below ``limit`` (its profile's range in SI units; None:
        unknown), or None (see the module docstring).
        """
        axes, count, first, last, lines = [], 0, None, None, []
        for j, name in enumerate("xyz"):
            for sign in (1, -1):
                e = self._x[(sensor, j, sign)]
                n_plateaus = e.plateaus + (1 if e.run >= 2 else 0)
                if not (e.count >= MIN_SAMPLES and n_plateaus >= MIN_PLATEAUS and e.value >= FLOOR[sensor]):
                    continue
                if limit is not None and e.value >= limit * (1 - 1e-6):
                    continue  # at the profile's limit: the saturation check's finding
                axes.append((f"{sensor}_{name}", sign * e.value, e.count, n_plateaus))
                count += e.count
                first = e.first if first is None else min(first, e.first)
                last = e.last if last is None else max(last, e.last)
                lines.extend(e.lines)
        if not axes:
            return None
        lines = sorted(set(lines))[: self.max_lines]
        return Clipped(sensor, tuple(axes), count, int(first), int(last), tuple(lines))
