"""The raw reader's whole-file columns in bounded memory (issue 15 item 1): a column filled block by
block in place (:class:`_Column`), the kept rows' file lines as runs of consecutive lines
(:class:`_Lines`), and the time steps of a column worked through in pieces with the values of the
whole-array code (:class:`_Steps`: medians, thresholds, searches). Used by
:class:`omotion.ingest.raw_assemble.RawAssembler`; split from that module along this concern (what
is kept of a whole file, and how), the assembly's rules stay there.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np


class _Column:
    """A column filled block by block in place (no list of blocks concatenated at the end, which held
    it twice): sized by :meth:`reserve` (pages never written are never resident), grown by half when
    a block overflows it. The first block is kept as it is until a second one comes (the whole-table
    path copies nothing).
    """

    def __init__(self, dtype: Any) -> None:
        self.a = np.zeros(0, dtype=dtype)
        self.n = 0
        self.cap = 0
        self.first: np.ndarray | None = None

    def reserve(self, rows: int) -> None:
        self.cap = max(self.cap, int(rows))

    def put(self, x: np.ndarray) -> None:
        k = len(x)
        if self.a.dtype == np.int32 and k and int(x.max()) > np.iinfo(np.int32).max:
            self.a = self.a.astype(np.int64)
            if self.first is not None:
                self.first = self.first.astype(np.int64)
        if self.n == 0 and self.first is None and not len(self.a):
            self.first = x  # kept as given (cast later, if a second block comes)
            self.n = k
            return
        if self.first is not None:
            first, self.first = self.first, None
            self.a = np.empty(max(self.n + k, self.cap), dtype=self.a.dtype)
            self.a[: self.n] = first
        if self.n + k > len(self.a):
            grown = np.empty(max(self.n + k, self.cap, len(self.a) + len(self.a) // 2), dtype=self.a.dtype)
            grown[: self.n] = self.a[: self.n]
            self.a = grown
        self.a[self.n : self.n + k] = x
        self.n += k

    def values(self) -> np.ndarray:
        if self.first is not None:
            return self.first
        return self.a[: self.n]


class _Lines:
    """The kept rows' file lines, block by block, as runs of consecutive lines (row ``i`` of a run
    starting at row ``r`` with line ``l`` is on line ``l + i - r``): 16 bytes a run, not 4-8 a row
    (a clean export is one run; each skipped, blank or comment line starts another). When runs would
    cost more than the rows (a line skipped every few rows), the lines are kept whole (int64).
    Indexed like the whole array (an int or an array of row indices); :meth:`values` gives it.
    """

    def __init__(self) -> None:
        self.n = 0
        self.starts: list[np.ndarray] = []  # rows where a run starts
        self.bases: list[np.ndarray] = []  # line - row in that run
        self.runs = 0
        self.last: int | None = None  # line - row of the last run
        self.whole: _Column | None = None

    def put(self, x: np.ndarray) -> None:
        k = len(x)
        if not k:
            return
        if self.whole is not None:
            self.whole.put(np.asarray(x, dtype=np.int64))
            self.n += k
            return
        d = np.asarray(x, dtype=np.int64) - np.arange(self.n, self.n + k, dtype=np.int64)
        new = np.flatnonzero(d[1:] != d[:-1]) + 1
        if self.last is None or int(d[0]) != self.last:
            new = np.concatenate([[0], new])
        if len(new):
            self.starts.append(new + self.n)
            self.bases.append(d[new])
            self.runs += len(new)
        self.last = int(d[-1])
        self.n += k
        if self.runs > max(self.n // 4, 1024):  # runs dearer than the rows: keep them whole
            whole = _Column(np.int64)
            whole.put(self.values())
            self.whole, self.starts, self.bases = whole, [], []

    def _flat(self) -> tuple[np.ndarray, np.ndarray]:
        if len(self.starts) > 1:
            self.starts, self.bases = [np.concatenate(self.starts)], [np.concatenate(self.bases)]
        if not self.starts:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        return self.starts[0], self.bases[0]

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, idx: Any) -> Any:
        if self.whole is not None:
            return self.whole.values()[idx]
        starts, bases = self._flat()
        i = np.asarray(idx, dtype=np.int64)
        if i.size and (i.min() < 0 or i.max() >= self.n):
            raise IndexError(f"row {int(i.min() if i.min() < 0 else i.max())} of {self.n}")
        out = bases[np.searchsorted(starts, i, side="right") - 1] + i
        return out if out.ndim else out[()]

    def values(self) -> np.ndarray:
        """The (N,) int64 lines, whole."""
        if self.whole is not None:
            return self.whole.values()
        return self[np.arange(self.n)]


#: Time steps per piece of the end-of-file passes (:class:`_Steps`, 8 MB): the steps of a day at 100 Hz
#: made whole were 69 MB, and each median copied them once more (docs/decisions.md, "Ingest CPU and
#: memory").
STEP_PIECE = 1 << 20
#: Bins of one counting pass of :meth:`_Steps.kth` (a 64-bit range is narrowed to one value in <= 4).
_KTH_BINS = 1 << 16


class _Steps:
    """The time steps ``np.diff(t)`` of a time column (N,) int64, or of its rows ``rows`` (N,) bool
    only, made a piece of :data:`STEP_PIECE` at a time: medians, thresholds and searches over them
    with the values of the whole-array code (tests/ingest/test_raw_steps.py) in bounded memory.
    """

    def __init__(self, t: np.ndarray, rows: np.ndarray | None = None, piece: int | None = None) -> None:
        # the module's STEP_PIECE read at the call, not bound at the definition (tests set it)
        self.t, self.rows, self.piece = t, rows, max(int(STEP_PIECE if piece is None else piece), 1)
        self.n = max(len(t) - 1, 0) if rows is None else max(int(np.count_nonzero(rows)) - 1, 0)

    def __len__(self) -> int:
        return self.n

    def pieces(self) -> Iterator[tuple[int, np.ndarray]]:
        """(index of the first step, the steps) of each piece, in order."""
        t, rows, k = self.t, self.rows, self.piece
        if rows is None:
            for a in range(0, self.n, k):
                yield a, np.diff(t[a : min(a + k, self.n) + 1])
            return
        at, last = 0, None  # steps so far; the time of the last row with rows[i] before this piece
        for a in range(0, len(t), k):
            tt = t[a : a + k][rows[a : a + k]]
            if last is not None:
                tt = np.concatenate([[last], tt])
            if len(tt):
                last = tt[-1]
            d = np.diff(tt)
            if len(d):
                yield at, d
                at += len(d)

    def part(self, a: int, b: int) -> np.ndarray:
        """The steps ``[a, b)`` (of the whole column only)."""
        b = min(b, self.n)
        return np.diff(self.t[a : b + 1]) if b > a else np.zeros(0, dtype=np.int64)

    def median(self) -> float:
        """``float(np.median(steps))``, exactly: whole below a piece, else the one or two middle values
        found by :meth:`kth` (np.median's mean of them).
        """
        n = self.n
        if n <= self.piece:
            return float(np.median(np.concatenate([d for _, d in self.pieces()] or [np.zeros(0)])))
        ks = [n // 2] if n % 2 else [n // 2 - 1, n // 2]
        return float(np.mean(np.array(self.kths(ks), dtype=np.int64)))

    def kths(self, ks: list[int]) -> list[int]:
        """The ``ks``-th smallest steps (0-based, a few neighbours): the values between two quantiles
        of a sample of the steps (every 64th) are counted, and when they hold the ``ks`` and are at
        most a piece, partitioned (three passes); else :meth:`kth` for each.
        """
        sample = np.sort(np.concatenate([d[::64].copy() for _, d in self.pieces()]))  # not views
        m = len(sample)
        w = 4 * int(np.sqrt(m)) + 16
        lo = int(sample[max(0, min(ks) * m // self.n - w)])
        hi = int(sample[min(m - 1, max(ks) * m // self.n + w)])
        below = inside = 0
        for _, d in self.pieces():
            below += int(np.count_nonzero(d < lo))
            inside += int(np.count_nonzero(d <= hi))
        inside -= below
        if not (below <= min(ks) and max(ks) < below + inside):
            return [self.kth(k) for k in ks]
        if lo == hi:
            return [lo for _ in ks]
        if inside > self.piece:
            return [self.kth(k) for k in ks]
        sel = np.concatenate([d[(d >= lo) & (d <= hi)] for _, d in self.pieces()])
        at = [k - below for k in ks]
        part = np.partition(sel, at)
        return [int(part[a]) for a in at]

    def kth(self, k: int) -> int:
        """The ``k``-th smallest step (0-based): counting passes narrow the range of values that holds
        it until at most a piece of steps is left in it, which is partitioned.
        """
        lo = min(int(d.min()) for _, d in self.pieces())
        hi = max(int(d.max()) for _, d in self.pieces())
        below = 0  # steps < lo
        while lo < hi:
            inside = sum(int(np.count_nonzero((d >= lo) & (d <= hi))) for _, d in self.pieces())
            if inside <= self.piece:
                sel = np.concatenate([d[(d >= lo) & (d <= hi)] for _, d in self.pieces()])
                return int(np.partition(sel, k - below)[k - below])
            width = (hi - lo) // _KTH_BINS + 1  # bins [lo + j·width, lo + (j+1)·width)
            counts = np.zeros(_KTH_BINS, dtype=np.int64)
            base, w = np.uint64(lo % (1 << 64)), np.uint64(width)
            for _, d in self.pieces():
                m = d[(d >= lo) & (d <= hi)]
                # the offset from lo as uint64: exact for any int64 range (it is below 2**64)
                counts += np.bincount(((m.view(np.uint64) - base) // w).astype(np.intp), minlength=_KTH_BINS)
            j = int(np.searchsorted(np.cumsum(counts), k - below, side="right"))
            below += int(counts[:j].sum())
            lo, hi = lo + j * width, min(hi, lo + (j + 1) * width - 1)
        return lo

    def where_above(self, x: float) -> np.ndarray:
        """``np.flatnonzero(steps > x)``."""
        out = [a + np.flatnonzero(d > x) for a, d in self.pieces()]
        return np.concatenate(out) if out else np.zeros(0, dtype=np.intp)

    def block_medians(self, size: int, nb: int) -> np.ndarray:
        """``np.median(steps[: nb·size].reshape(nb, size), axis=1)``, a piece of whole blocks at a time."""
        per = max(self.piece // size, 1) * size
        out = [
            np.median(self.part(a, min(a + per, nb * size)).reshape(-1, size), axis=1)
            for a in range(0, nb * size, per)
        ]
        return np.concatenate(out)

    def first_from(self, a: int, test: Any) -> int:
        """The first step index ``i >= a`` where ``test(lo, hi)`` (the bool of steps ``[lo, hi)``) holds;
        ``len(self)`` when none does.
        """
        for lo in range(a, self.n, self.piece):
            hit = test(lo, min(lo + self.piece, self.n))
            if hit.any():
                return lo + int(np.argmax(hit))
        return self.n
