"""The calibration's passes over a long recording, block by block (issue 15 item 1).

The run's recording of a long session lives in a memory-mapped temporary file
(:mod:`omotion._spill`): every page a stage reads is counted in the process's memory until it is
released. The calibration reads the session in blocks of :data:`BLOCK_ROWS` rows and releases each
block's pages behind it (:func:`omotion._spill.release_rows`; a no-op for arrays in memory), and
keeps per-sample temporaries to one block, so that at 24 h, 100 Hz its own peak is the selected
samples and a few (N,) arrays, not the recording (622 MB) and its whole-array temporaries.

The numbers are those of the whole-array code, bit for bit
(``tests/calibration/test_calibration_blocks.py`` keeps that code as the reference): the moving
averages carry their running sum from block to block (:class:`MovingMean`, the arithmetic of
:func:`omotion.moving_average.uniform_filter1d`), the sums over rows carry their accumulator
(:class:`RowSum`), and the reductions whose order would change (``np.mean`` of a 1-D array is a
pairwise sum) stay whole over the selected samples (:func:`selected_rows`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

from .._spill import release_rows, row_spans
from ..conventions import NS_PER_S
from .metrics import norm3

#: rows of the recording read at a time (2**17: 3 MB of an (N, 3) float64 array; a block's
#: temporaries are ~10 such columns)
BLOCK_ROWS = 1 << 17


def spans(n: int, block: int | None = None) -> Iterator[tuple[int, int]]:
    """``(lo, hi)`` of the blocks of ``n`` rows, ``block`` rows each (None: :data:`BLOCK_ROWS`, read at
    the call; the last block shorter).
    """
    yield from row_spans(n, BLOCK_ROWS if block is None else block)


def release(*arrays: np.ndarray | None) -> None:
    """The pages of every row of ``arrays`` out of the process (spilled arrays only)."""
    for a in arrays:
        release_rows(a)


def seconds(time_ns: np.ndarray, i: int) -> np.float64:
    """``((time_ns - time_ns[0]) / NS_PER_S)[i]`` without the (N,) array: the same int64 difference
    and float64 division, for one sample.
    """
    return (time_ns[i] - time_ns[0]) / NS_PER_S


def selected_rows(a: np.ndarray, mask: np.ndarray, block: int | None = None) -> np.ndarray:
    """``np.asarray(a, dtype=float)[mask]``, gathered block by block with each block's pages
    released behind it (the same values: a copy).
    """
    out = np.empty((int(np.count_nonzero(mask)), *a.shape[1:]), dtype=float)
    k = 0
    for lo, hi in spans(len(a), block):
        m = mask[lo:hi]
        c = int(np.count_nonzero(m))
        if c:
            out[k : k + c] = a[lo:hi][m]
            k += c
        release_rows(a, lo, hi)
    return out


def selected_values(
    a: np.ndarray, mask: np.ndarray, fn: Callable[[np.ndarray], np.ndarray], block: int | None = None
) -> np.ndarray:
    """``fn(np.asarray(a, dtype=float)[mask])`` for a row-wise ``fn`` ((k, ...) rows → (k,) values,
    each value from its own row alone: a norm, a calibrated norm through :func:`applied`), made block
    by block with each block's pages released behind it: the same values, with no copy of the
    selected rows (at 24 h, 100 Hz, a session at rest most of the time selects ~8 M rows: 200 MB,
    and the norm's temporaries as much again).
    """
    out = np.empty(int(np.count_nonzero(mask)))
    k = 0
    for lo, hi in spans(len(a), block):
        m = mask[lo:hi]
        c = int(np.count_nonzero(m))
        if c:
            out[k : k + c] = fn(np.asarray(a[lo:hi], dtype=float)[m])
            k += c
        release_rows(a, lo, hi)
    return out


def finite_rows(a: np.ndarray, block: int | None = None) -> np.ndarray:
    """``np.isfinite(a).all(axis=1)`` of an (N, k) array, block by block with each block's pages
    released behind it.
    """
    ok = np.empty(len(a), dtype=bool)
    for lo, hi in spans(len(a), block):
        ok[lo:hi] = np.isfinite(np.asarray(a[lo:hi], dtype=float)).all(axis=1)
        release_rows(a, lo, hi)
    return ok


def applied(model: object, rows: np.ndarray) -> np.ndarray:
    """``model.apply(rows)`` (a matrix product, BLAS) of some rows of a larger array, each row as it
    is in the product of the whole: one row is computed as two (the row twice, the first kept), as the
    product of a single row goes through another routine (gemv), whose sums can differ in the last
    bit from the rows of a larger product.
    """
    if len(rows) == 1:
        return model.apply(np.concatenate([rows, rows]))[:1]
    return model.apply(rows)


def calibrated_norms(mag: np.ndarray, model: object, block: int | None = None) -> np.ndarray:
    """``norm3(model.apply(m[ok]))`` for ``m = np.asarray(mag, dtype=float)`` and ``ok`` its finite
    rows, (K,) float64, block by block with each block's pages released behind it (:func:`applied`).
    """
    ok = finite_rows(mag, block)
    out = np.empty(int(np.count_nonzero(ok)), dtype=float)
    k = 0
    for lo, hi in spans(len(mag), block):
        m = np.asarray(mag[lo:hi], dtype=float)[ok[lo:hi]]
        if len(m):
            out[k : k + len(m)] = norm3(applied(model, m))
            k += len(m)
        release_rows(mag, lo, hi)
    return out


class RowSum:
    """``np.add.reduce(a, axis=0, where=where[:, None], initial=0.0)`` of an (N, k) array, from its
    blocks in order (:meth:`add`): numpy adds the rows of a C-ordered array along axis 0 one after the
    other, so each block starts from the sum so far (as its first row; ``0.0 + s`` is ``s``, as a sum
    from ``0.0`` is never ``-0.0``) and the additions are the same, in the same order.
    """

    def __init__(self, k: int) -> None:
        self.total = np.zeros(k, dtype=float)

    def add(self, x: np.ndarray, where: np.ndarray) -> None:
        """Add the rows of ``x`` ((m, k)) where ``where`` ((m,) bool)."""
        rows = np.concatenate([self.total[None], np.asarray(x, dtype=float)])
        w = np.concatenate([[True], where])
        self.total = np.add.reduce(rows, axis=0, where=w[:, None], initial=0.0)


class MovingMean:
    """``uniform_filter1d(x, size, mode="nearest")`` of a line of ``n`` values
    (:func:`omotion.moving_average.uniform_filter1d`, scipy's arithmetic), one block of outputs at a
    time, bit for bit: the running sum ``s`` is carried from block to block, so every output is
    ``s / size`` after the same additions in the same order as over the whole line.

    :meth:`block` takes the line's values ``x[c0:c1]`` for the outputs ``lo .. hi - 1``, where
    ``(c0, c1) = window(lo, hi)`` (the block and the half windows around it), and the blocks must come
    in order, from 0, without gaps.
    """

    def __init__(self, n: int, size: int) -> None:
        self.n, self.size = int(n), int(size)
        self.before = self.size // 2
        self.after = self.size - self.before - 1
        self._next = 0
        self._sum = 0.0

    def window(self, lo: int, hi: int) -> tuple[int, int]:
        """The rows of the line that the outputs ``lo .. hi - 1`` read."""
        return max(0, lo - self.before - 1), min(self.n, hi + self.after)

    def _line(self, x: np.ndarray, c0: int, a: int, b: int) -> np.ndarray:
        """``line[clip(arange(a, b), 0, n - 1)]`` from ``x = line[c0:c1]``: a slice, except near the
        line's ends (the extended line's repeated first and last values).
        """
        if a >= 0 and b <= self.n:
            return x[a - c0 : b - c0]
        return x[np.clip(np.arange(a, b), 0, self.n - 1) - c0]

    def block(self, x: np.ndarray, c0: int, lo: int, hi: int) -> np.ndarray:
        """The moving mean at ``lo .. hi - 1`` from ``x = line[c0:c1]`` (:meth:`window`)."""
        if lo != self._next or hi <= lo:
            raise ValueError(f"MovingMean: block {lo}..{hi} out of order (expected one from {self._next})")
        n, size = self.n, self.size
        x = np.asarray(x, dtype=np.float64)
        out = np.empty(hi - lo, dtype=np.float64)
        first = lo
        with np.errstate(invalid="ignore", over="ignore"):
            if lo == 0:
                # the running sum's start: the extended line's first `size` values added in order
                # (the line's first value repeated `before` times, then the line, then its last value)
                idx = np.clip(np.arange(size) - self.before, 0, n - 1) - c0
                out[0] = np.cumsum(x[idx])[-1] + 0.0
                first = 1
            # each next step: the value entering the window minus the one leaving it
            np.subtract(
                self._line(x, c0, first + self.after, hi + self.after),
                self._line(x, c0, first - 1 - self.before, hi - 1 - self.before),
                out=out[first - lo :],
            )
            if lo > 0:
                out[0] += self._sum  # the sum so far plus the first step: cumsum's first addition
            np.cumsum(out, out=out)
        self._sum = out[-1]
        self._next = hi
        out /= float(size)
        return out
