"""Large arrays kept in memory or, above a size, in a memory-mapped temporary file whose pages are
released as the stages are done with them (:class:`_Store`; issue 15 item 1): the smoother's passes
and prepared inputs (:mod:`omotion.fusion.smoother`), the recording of ``omotion run``
(:mod:`omotion.runinput`), the filters' calibrated inputs (``omotion.fusion.api.prepare_inputs``).

The file is created unlinked (``tempfile.TemporaryFile``) in :data:`SPILL_DIR` (``$TMPDIR`` when
None) and mapped ``MAP_SHARED``: it has no name from the start, so nothing is left behind on an
error, a KeyboardInterrupt or a kill; its space goes with the last array that maps it. Its pages
are page cache, which the OS can write out and reclaim under memory pressure, unlike anonymous
memory on a machine without swap; :meth:`_Store.release` drops a range of them from the process
(``madvise(MADV_DONTNEED)``: the data stays in the file) and a later read faults them back in.
"""

from __future__ import annotations

import contextlib
import errno
import mmap
import tempfile
import threading
import weakref
from collections.abc import Iterator

import numpy as np

from .errors import OmotionError

#: the mappings made here (shared file mappings, the only ones on which ``MADV_DONTNEED`` keeps the
#: data): :func:`release_rows` acts on arrays in them only
_OURS: weakref.WeakSet[mmap.mmap] = weakref.WeakSet()
#: arrays at rest between the stages (the run's recording): :func:`release_resting` drops their pages
_RESTING: weakref.WeakValueDictionary[int, np.ndarray] = weakref.WeakValueDictionary()

#: the arrays of one store (a pass's per-epoch records; its per-sample arrays; its per-epoch
#: results) above this many bytes are kept in a memory-mapped temporary file (64 MiB: the records of
#: passes of more than ~130 000 epochs, 3.6 h at 100 Hz with 0.1 s epochs; the per-sample arrays of
#: the heading pass from ~0.75 M samples, 2.1 h)
SPILL_BYTES = 64 * 2**20
#: the folder of those files; None: :func:`tempfile.gettempdir` (``$TMPDIR``)
SPILL_DIR: str | None = None


def _reserve(fd: int, nbytes: int, name: object) -> None:
    """Give the spill file its ``nbytes`` on disk now (it reads as zeros). A sparse file would take
    its blocks as the arrays are written, and a full disk then kills the process with SIGBUS, no
    message; reserved, a full disk is this error, before any work is done in the file.
    """
    import os

    try:
        os.posix_fallocate(fd, 0, nbytes)
    except OSError as exc:
        if exc.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
            if exc.errno in (errno.EOPNOTSUPP, errno.EINVAL, errno.ENOSYS):  # no fallocate there
                os.ftruncate(fd, nbytes)
                return
            raise
        folder = SPILL_DIR or tempfile.gettempdir()
        raise OmotionError(
            "no room for a temporary file of a long session",
            where=folder,
            expected=f"{nbytes / 2**20:,.0f} MB free in {folder} (a day at 100 Hz needs ~3 GB): free "
            "space there, or set TMPDIR to a folder on a disk with room",
            found=f"{exc.strerror or exc} ({name})",
        ) from exc


class _Store:
    """Named arrays (``layout``: name → (shape, dtype), the first axis the rows) in memory or, above
    :data:`SPILL_BYTES` in total, in one temporary file mapped into memory (``MAP_SHARED``, unlinked
    at creation: it disappears with its last array, also on an error, a KeyboardInterrupt or a kill).
    In memory the arrays named in ``zeros`` start at 0 (a spilled file, reserved with fallocate, reads
    as zeros).

    Spilled arrays are file-backed pages: :meth:`release` drops those of a range of rows from the
    process (``madvise(MADV_DONTNEED)``; the data stays in the file and the page cache, which the OS
    can write out and reclaim under memory pressure, unlike anonymous memory on a machine without
    swap) and whatever reads them later faults them back in (the same values).
    """

    def __init__(
        self, layout: dict[str, tuple[tuple[int, ...], np.dtype]], zeros: tuple[str, ...] = ()
    ) -> None:
        page = mmap.PAGESIZE
        self._rows: dict[str, tuple[int, int, int]] = {}  # name -> (byte offset, bytes per row, rows)
        offset = 0
        for name, (shape, dt) in layout.items():
            row = int(np.prod(shape[1:], dtype=np.int64)) * np.dtype(dt).itemsize
            self._rows[name] = (offset, row, shape[0])
            offset += -(-(row * shape[0]) // page) * page  # each array starts on a page
        self.nbytes = offset
        self._mm: mmap.mmap | None = None
        if offset <= SPILL_BYTES or offset == 0:
            self.arrays = {
                name: (np.zeros if name in zeros else np.empty)(shape, dtype=dt)
                for name, (shape, dt) in layout.items()
            }
            return
        with tempfile.TemporaryFile(dir=SPILL_DIR, prefix="omotion-smoother-") as f:
            _reserve(f.fileno(), offset, f.name)
            self._mm = mmap.mmap(f.fileno(), offset)  # the mapping keeps its own descriptor
        _OURS.add(self._mm)
        self.arrays = {
            name: np.ndarray(shape, dtype=dt, buffer=self._mm, offset=self._rows[name][0])
            for name, (shape, dt) in layout.items()
        }

    @property
    def spilled(self) -> bool:
        """True when the arrays are in a memory-mapped file."""
        return self._mm is not None

    def release(self, lo: int, hi: int, names: tuple[str, ...] | None = None) -> None:
        """Drop the pages that hold only rows ``lo .. hi - 1`` of the arrays (all, or ``names``) from
        this process (spilled only; the pages shared with other rows stay).
        """
        if self._mm is None or not hasattr(mmap, "MADV_DONTNEED") or hi <= lo:
            return
        page = mmap.PAGESIZE
        for name in self._rows if names is None else names:
            offset, row, rows = self._rows[name]
            a = -(-(offset + max(lo, 0) * row) // page) * page
            b = (offset + min(hi, rows) * row) // page * page
            if b > a:
                self._mm.madvise(mmap.MADV_DONTNEED, a, b - a)


def _mapping(a: np.ndarray) -> mmap.mmap | None:
    """The mapping of this module that holds ``a``'s data, or None."""
    base = a
    while isinstance(base, np.ndarray) and base.base is not None:
        base = base.base
    return base if isinstance(base, mmap.mmap) and base in _OURS else None


def release_rows(a: np.ndarray | None, lo: int = 0, hi: int | None = None) -> None:
    """Drop from this process the pages that hold only rows ``lo .. hi - 1`` (all rows by default)
    of ``a`` when it lives in a mapping of this module (a :class:`_Store` that spilled): the data
    stays in the file and is faulted back in when read. A no-op for any other array (memory, or a
    mapping not made here: on a private mapping the call would lose data).
    """
    if a is None or a.ndim == 0 or not hasattr(mmap, "MADV_DONTNEED"):
        return
    mm = _mapping(a)
    if mm is None:
        return
    n = a.shape[0]
    lo, hi = max(0, lo), n if hi is None else min(n, hi)
    if hi <= lo:
        return
    start = np.frombuffer(mm, np.uint8).__array_interface__["data"][0]
    row = abs(a.strides[0])
    first = a.__array_interface__["data"][0] - start + (lo if a.strides[0] >= 0 else n - hi) * row
    page = mmap.PAGESIZE
    x = -(-first // page) * page
    y = (first + (hi - lo) * row) // page * page
    if y > x:
        mm.madvise(mmap.MADV_DONTNEED, x, y - x)


def rest(a: np.ndarray) -> np.ndarray:
    """Register ``a`` (in a spilled :class:`_Store`) as at rest between stages: :func:`release_resting`
    (called by :func:`omotion._memory.trim` between the stages of a run) drops its pages. Returns ``a``.
    """
    if _mapping(a) is not None:
        _RESTING[id(a)] = a
    return a


def release_resting() -> None:
    """Drop the pages of every array registered by :func:`rest` (still alive) from this process."""
    for a in list(_RESTING.values()):
        release_rows(a)


def done_with_rows(inputs: object, lo: int, hi: int, *, first: bool = False) -> None:
    """An online filter's block ``lo .. hi - 1`` is done: the rows of ``inputs``' ``acc``, ``gyr``,
    ``mag`` and ``dt_s`` (the run's recording or its calibrated copies, when spilled) leave the
    process's memory; with ``first`` every row does (what was read whole before the first block).
    A no-op for arrays in memory.
    """
    for name in ("acc", "gyr", "mag", "dt_s"):
        a = getattr(inputs, name, None)
        if isinstance(a, np.ndarray):
            release_rows(a, 0 if first else lo, None if first else hi)


@contextlib.contextmanager
def released_behind(*arrays: np.ndarray | None, period_s: float = 0.01) -> Iterator[None]:
    """While the ``with`` block runs, a helper thread drops the pages of ``arrays`` (those in a
    mapping of this module; the others are ignored) from the process every ``period_s`` seconds,
    and once more at the end: a step that streams whole spilled arrays (a numba kernel over the
    recording, a check reading it whole) then holds what it touched in the last period, not every
    page it has read or written.

    Any moment is safe for the values: on a shared file mapping ``MADV_DONTNEED`` drops the
    process's mapping of a page, not the page (it stays in the page cache and the file, written or
    not), and a later read or write faults the same page back in (tests/test_spill.py: a kernel
    reading and writing spilled arrays under a releasing thread gives the same values). What it
    costs is a minor fault per page touched again after a release (a few µs a MB).
    """
    spilled = [a for a in arrays if a is not None and a.ndim > 0 and _mapping(a) is not None]
    if not spilled or not hasattr(mmap, "MADV_DONTNEED"):
        yield
        return
    stop = threading.Event()

    def loop() -> None:
        while not stop.wait(period_s):
            for a in spilled:
                release_rows(a)

    helper = threading.Thread(target=loop, name="omotion-release", daemon=True)
    helper.start()
    try:
        yield
    finally:
        stop.set()
        helper.join()
        for a in spilled:
            release_rows(a)


# the report data's reads of the gathered records, block by block (issue 15 item 1, session 9)

#: Rows per block of :func:`column` and :func:`blocks`.
READ_BLOCK = 1 << 16


def column(a: np.ndarray, i: int | None = None, block: int = READ_BLOCK) -> np.ndarray:
    """Column ``i`` of an (N, k) array (``i`` None: the (N,) array itself) as a new float64 (N,)
    array, copied ``block`` rows at a time, each block's rows released from the process when ``a``
    lives in a mapping of this module (:func:`release_rows`): the values of
    ``np.array(a[:, i], dtype=float)`` (a float32 value converts exactly), with one block of ``a``
    resident instead of every page of it (its columns share the pages).
    """
    n = len(a)
    out = np.empty(n)
    for lo in range(0, n, max(1, int(block))):
        hi = min(n, lo + block)
        out[lo:hi] = a[lo:hi] if i is None else a[lo:hi, i]
        release_rows(a, lo, hi)
    return out


def row_spans(n: int, block: int = READ_BLOCK) -> list[tuple[int, int]]:
    """``(lo, hi)`` of consecutive blocks of ``block`` rows (at least 1) covering ``0 .. n - 1``, the
    last one shorter: the one form of the blocks a long array is read in.
    """
    step = max(1, int(block))
    return [(lo, min(n, lo + step)) for lo in range(0, n, step)]


def blocks(*arrays: np.ndarray | None, block: int = READ_BLOCK):  # noqa: ANN201 - a generator
    """``(lo, hi)`` of consecutive row blocks of ``arrays`` (one length), the rows of each block
    released from the process after it (:func:`release_rows`: arrays in a spilled store only) when
    the caller asks for the next one.
    """
    n = len(next(a for a in arrays if a is not None))
    for lo, hi in row_spans(n, block):
        yield lo, hi
        for a in arrays:
            release_rows(a, lo, hi)


# medians of long (spilled) arrays without a whole copy (issue 15 item 1, session 10)

#: :func:`median_of_blocks` of at most this many rows takes ``np.median`` of one copy (the values
#: are the same either way; below it the copy is small and one partition is faster)
MEDIAN_WHOLE_ROWS = 1 << 20
_SIGN = np.uint64(1 << 63)
_DIGIT = 16  # bits of the key per pass of the selection
_MASK = np.uint64((1 << _DIGIT) - 1)
_SAMPLE = 1 << 16  # values of the bracketing sample of :func:`_median_bracketed`


def _keys(v: np.ndarray) -> np.ndarray:
    """Order-preserving unsigned keys of float64 values (-0.0 just below +0.0; no NaN): the bits
    with the sign bit set for a positive value, all bits flipped for a negative one.
    """
    b = np.ascontiguousarray(v, dtype=np.float64).view(np.uint64)
    return b ^ ((np.uint64(0) - (b >> np.uint64(63))) | _SIGN)


def _value(key: np.uint64) -> float:
    """The float64 value of a key of :func:`_keys`."""
    k = np.uint64(key)
    bits = k ^ _SIGN if k & _SIGN else ~k
    return float(np.array([bits], dtype=np.uint64).view(np.float64)[0])


def median_of_blocks(values, n: int, block: int = READ_BLOCK, whole_rows: int | None = None) -> float:  # noqa: ANN001
    """``float(np.median(v))`` of the values ``v`` that ``values(lo, hi)`` gives for the rows
    ``lo .. hi - 1`` of ``n`` (a 1-D float64 array each, joined in row order: e.g. the rows of a
    mask), read ``block`` rows at a time: no copy of them all. The same value as ``np.median``: the
    middle order statistic(s) of the same values, the mean of two middles computed as ``np.median``
    does (``np.mean`` of the two). Two passes over ``values`` as a rule (:func:`_median_bracketed`: a
    sample brackets the middle, the values inside the bracket are partitioned), else a radix
    selection over the values' order-preserving 64-bit keys (:func:`_median_radix`: 16 bits a
    pass, four or five passes). Up to ``whole_rows`` rows (default :data:`MEDIAN_WHOLE_ROWS`, read
    at the call), when a value is NaN or there is none, and when the median is zero (``np.median``
    leaves the order of signed zeros among the middle values to its partition), ``np.median`` of
    the values joined (its NaN, its warning, its zero).
    """
    limit = MEDIAN_WHOLE_ROWS if whole_rows is None else whole_rows
    spans = row_spans(n, block)

    if n <= limit:
        return _median_whole(values, spans)
    got = _median_bracketed(values, spans, limit)
    if got is None:
        got = _median_radix(values, spans)
    if got == 0.0:  # a zero middle: np.median's sign of it is its partition's (the values joined)
        return _median_whole(values, spans)
    return got


def _median_whole(values, spans: list[tuple[int, int]]) -> float:  # noqa: ANN001
    """``np.median`` of the values joined (one copy of them)."""
    parts = [np.asarray(values(lo, hi), dtype=np.float64) for lo, hi in spans]
    return float(np.median(np.concatenate(parts) if parts else np.empty(0)))


def _median_bracketed(values, spans: list[tuple[int, int]], limit: int) -> float | None:  # noqa: ANN001
    """:func:`median_of_blocks` in two passes, or None (then the radix selection): a strided sample
    of the values (the first pass, which also counts them) brackets the middle between two of its
    quantiles; the second counts the values below, equal to each bracket and above, and keeps those
    strictly between (at most ``limit``), whose partition gives the middle order statistics when
    they fall in the bracket. None when a value is NaN, there is none, or the middle is outside.
    """
    sample: list[np.ndarray] = []
    m, every, held = 0, 1, 0
    for lo, hi in spans:
        v = np.asarray(values(lo, hi), dtype=np.float64)
        if np.isnan(v).any():
            return None
        part = v[(-m) % every :: every]  # the values at the positions 0, every, 2·every, ... of all
        sample.append(part)
        held += len(part)
        m += len(v)
        if held > 2 * _SAMPLE:  # at most ~2·_SAMPLE kept: every other one, twice the stride
            sample = [np.concatenate(sample)[::2]]
            held, every = len(sample[0]), 2 * every
    if m == 0:
        return None
    s = np.sort(np.concatenate(sample))
    half = 4.0 * np.sqrt(len(s)) / 2.0 + 2  # ~4 sigma of a sample quantile's rank, and a margin
    x_lo = s[max(0, int(len(s) / 2 - half))]
    x_hi = s[min(len(s) - 1, int(len(s) / 2 + half))]
    del s, sample
    below = eq_lo = eq_hi = 0
    inside: list[np.ndarray] = []
    n_in = 0
    for lo, hi in spans:
        v = np.asarray(values(lo, hi), dtype=np.float64)
        below += int(np.count_nonzero(v < x_lo))
        eq_lo += int(np.count_nonzero(v == x_lo))
        if x_hi != x_lo:
            eq_hi += int(np.count_nonzero(v == x_hi))
            w = v[(v > x_lo) & (v < x_hi)]
            n_in += len(w)
            if n_in > limit:
                return None
            inside.append(w)
    mid = np.concatenate(inside) if inside else np.empty(0)
    ks = [(m - 1) // 2] if m % 2 else [m // 2 - 1, m // 2]
    picked = []
    for k in ks:
        r = k - below
        if r < 0:
            return None
        if r < eq_lo:
            picked.append(x_lo)
            continue
        r -= eq_lo
        if r < len(mid):
            picked.append(float(np.partition(mid, r)[r]))
            continue
        r -= len(mid)
        if r < eq_hi:
            picked.append(x_hi)
            continue
        return None
    return float(np.mean(np.array(picked, dtype=np.float64)))


def _median_radix(values, spans: list[tuple[int, int]]) -> float:  # noqa: ANN001
    """:func:`median_of_blocks` by the radix selection (four or five passes over ``values``)."""
    # the first pass: the histogram of the keys' top 16 bits, the count, NaN
    top = np.uint64(64 - _DIGIT)
    hist = np.zeros(1 << _DIGIT, dtype=np.int64)
    for lo, hi in spans:
        v = np.asarray(values(lo, hi), dtype=np.float64)
        if np.isnan(v).any():
            return _median_whole(values, spans)
        hist += np.bincount((_keys(v) >> top).astype(np.intp), minlength=1 << _DIGIT)
    m = int(hist.sum())
    if m == 0:
        return _median_whole(values, spans)
    k = (m - 1) // 2
    first = hist

    def select(k: int) -> tuple[np.uint64, int, int]:
        """The key of the k-th smallest value (0-based), the count of values below it and equal."""
        prefix, below, hist = np.uint64(0), 0, first
        for level in range(64 // _DIGIT):
            shift = np.uint64(64 - _DIGIT * (level + 1))
            if level:
                hist = np.zeros(1 << _DIGIT, dtype=np.int64)
                for lo, hi in spans:
                    kk = _keys(values(lo, hi))
                    kk = kk[(kk >> (shift + np.uint64(_DIGIT))) == prefix]
                    hist += np.bincount(((kk >> shift) & _MASK).astype(np.intp), minlength=1 << _DIGIT)
            c = np.cumsum(hist)
            d = int(np.searchsorted(c, k - below, side="right"))
            below += int(c[d - 1]) if d else 0
            prefix = (prefix << np.uint64(_DIGIT)) | np.uint64(d)
        return prefix, below, int(hist[d])

    key, below, equal = select(k)
    a = _value(key)
    if m % 2:
        return float(np.mean(np.array([a])))
    if below + equal > k + 1:
        b = a
    else:  # the next value: the smallest key above this one
        nxt = None
        for lo, hi in spans:
            kk = _keys(values(lo, hi))
            kk = kk[kk > key]
            if len(kk):
                low = kk.min()
                nxt = low if nxt is None or low < nxt else nxt
        b = _value(nxt)
    return float(np.mean(np.array([a, b])))


def median(a: np.ndarray, use: np.ndarray | None = None, block: int = READ_BLOCK) -> float:
    """``float(np.median(a[use]))`` (``a`` (N,), ``use`` an (N,) bool mask or None: every row) by
    :func:`median_of_blocks`: no whole copy of the selection (nor np.median's own), each block's rows
    of ``a`` released from the process once copied when ``a`` lives in a mapping of this module
    (:func:`release_rows`): one block of a spilled ``a`` resident at a time.
    """

    def values(lo: int, hi: int) -> np.ndarray:
        v = (
            np.array(a[lo:hi], dtype=np.float64)
            if use is None
            else np.asarray(a[lo:hi], np.float64)[use[lo:hi]]
        )
        release_rows(a, lo, hi)
        return v

    return median_of_blocks(values, len(a), block)
