"""The raw reader's assembly of the parsed rows into a Recording: times, start time, bad and
out-of-order rows, limits and strict mode, rate, gaps and rate changes, saturation, extra columns,
session info; block by block (:class:`RawAssembler`, what ``omotion ingest`` streams into the session
writer) or on one whole table (:func:`_assemble`, the same class on one block). The fault table is in
:mod:`omotion.ingest.raw`; the whole-file columns it keeps (times, lines, the steps in pieces) are in
:mod:`omotion.ingest.raw_columns`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..conventions import NS_PER_S
from ..errors import IngestError
from ..records import FindingKind, QCFinding, QCReport, Recording, SessionInfo
from ..spans import count_runs
from .clipping import Plateaus
from .profiles import DeviceProfile
from .raw_columns import _Column, _Lines, _Steps
from .raw_findings import (
    _INT64_MAX,
    _INT64_MIN,
    _RANGE_BASE,
    _REPAIR_KINDS,
    _SKIP_KINDS,
    GAP_PERIODS,
    HEADER_OPTIONS,
    MAX_LINES_PER_FINDING,
    MIN_BAD_ROWS_ALLOWED,
    RATE_BLOCK,
    _Findings,
    _Kind,
)
from .raw_header import (
    _float_meta,
    _Header,
    _Layout,
    _merge,
)
from .rawwrite import _COUNTER_MOD, parse_iso8601_ns


def _times_ns(t: np.ndarray, kind: str, lines: np.ndarray, name: str, findings: _Findings) -> np.ndarray:
    if kind == "counter_us32":
        bad = (t != np.floor(t)) | (t < 0) | (t >= _COUNTER_MOD)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise IngestError(
                "invalid timestamp_us",
                where=f"{name}:{lines[i]}",
                expected="an unsigned 32-bit integer microsecond counter (0 .. 4294967295)",
                found=repr(float(t[i])),
            )
        c = t.astype(np.int64)
        d = np.diff(c) % _COUNTER_MOD
        d[d >= _COUNTER_MOD // 2] -= _COUNTER_MOD  # a step back, not a wrap
        wraps = np.flatnonzero((np.diff(c) < 0) & (d > 0)) + 1
        if len(wraps):
            findings.add(
                FindingKind.TIME_WRAP,
                "info",
                "the 32-bit microsecond counter wrapped at 2**32 (unwrapped)",
                lines[wraps],
                count=len(wraps),
            )
        rel = np.concatenate([[0], np.cumsum(d)])
        return rel * 1000
    scale = {"ms": 1e6, "s": 1e9, "us": 1e3}[kind]
    v = t * scale
    big = np.abs(v) > 9.0e18
    if big.any():
        i = int(np.flatnonzero(big)[0])
        raise IngestError(
            "time value out of range",
            where=f"{name}:{lines[i]}",
            expected="a time that fits int64 nanoseconds",
            found=repr(float(t[i])),
        )
    return np.rint(v).astype(np.int64)


def drop_nonfinite_core(
    table: np.ndarray, lines: np.ndarray, layout: Any, colnames: Sequence[str], findings: _Findings
) -> tuple[np.ndarray, np.ndarray]:
    """``table`` and ``lines`` without the rows whose time, acc or gyr is not a finite number, each
    kind recorded in ``findings`` (``nan_value``: "inf" text or an overflow such as "1e999";
    ``missing_value``: an empty field, naming its column). The one rule for the whole-file reader and
    the recorder's blocks.
    """
    core_idx = [layout.time_index, *layout.acc, *layout.gyr]
    # a column sum is finite only if every value is (one pass, no temporary): the clean case costs a
    # few reductions
    if _columns_finite(table, core_idx):
        return table, lines
    core = table[:, core_idx]
    inf_rows = np.isinf(core).any(axis=1)
    if inf_rows.any():
        findings.add(
            FindingKind.NAN_VALUE,
            "warning",
            "rows with a NaN/inf value skipped",
            lines[inf_rows],
            count=int(inf_rows.sum()),
            example="expected a finite number, found inf or an overflow",
        )
    nan_rows = np.isnan(core).any(axis=1) & ~inf_rows
    if nan_rows.any():
        j = int(np.flatnonzero(np.isnan(core[np.flatnonzero(nan_rows)[0]]))[0])
        findings.add(
            FindingKind.MISSING_VALUE,
            "warning",
            "rows with an empty time/acc/gyr field skipped",
            lines[nan_rows],
            count=int(nan_rows.sum()),
            example=f"expected a number in column {colnames[core_idx[j]]}, found an empty field",
        )
    ok = ~(inf_rows | nan_rows)
    return table[ok], lines[ok]


class NeedsWholeFile(Exception):
    """Raised by a streaming :class:`RawAssembler` when the file needs a decision that samples already
    handed on contradict (more than ``_SPIKE_CANDIDATES`` rows out of order, an extra column found not
    numeric after its first block, an integer extra column holding ``-0``): the caller reads the file
    again as one block. Rare by construction (each is a badly damaged file); never escapes the reader.
    """


#: Rows with a time before the previous row's beyond which no row is taken for a lone spike (a file
#: out of order throughout is not a file with a few corrupted counters): ``_time_spikes``'s cap.
_SPIKE_CANDIDATES = 10_000


@dataclass
class AssembledBlock:
    """Samples of one block, checked and in SI units, ready for :class:`~omotion.mcap.SessionWriter`:
    ``time_ns`` (n,) int64 UTC epoch ns, ``acc`` (n, 3) m/s², ``gyr`` (n, 3) rad/s, ``mag`` (n, 3) µT
    (NaN rows without a sample) or None, ``extra`` the extra columns (n,) float64 as parsed.
    """

    time_ns: np.ndarray
    acc: np.ndarray
    gyr: np.ndarray
    mag: np.ndarray | None
    extra: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.time_ns)


@dataclass
class AssembledResult:
    """What is known only at the end of a file: its session info (without the sha256), QC, the kept
    rows' times (N,) int64 and the dtype of each extra column (``int64`` when every value is an
    integer, else ``float64``).
    """

    info: SessionInfo
    qc: QCReport
    time_ns: np.ndarray
    extra_dtypes: dict[str, np.dtype]


class _SiteFindings:
    """Findings of one step of the assembly, one collector per kind, merged into the file's findings
    at the end in the order the whole-recording step adds them. A kind's adds of every block then
    equal its one whole-recording add: counts are given explicitly, the line list keeps the first
    :data:`MAX_LINES_PER_FINDING` in file order, the example is the first one.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self.by_kind: dict[str, _Findings] = {}

    def add(self, kind: str, *args: Any, **kwargs: Any) -> None:
        f = self.by_kind.get(kind)
        if f is None:
            f = self.by_kind[kind] = _Findings(self.name)
        f.add(kind, *args, **kwargs)

    def merge_into(self, findings: _Findings, order: Sequence[str]) -> None:
        for kind in order:
            f = self.by_kind.get(kind)
            if f is not None:
                _merge_kind(findings, kind, f.kinds[kind])


def _merge_kind(findings: _Findings, kind: str, k: _Kind) -> None:
    """``findings`` as if the adds that made ``k`` had been made to it (see :meth:`_Findings.add`)."""
    t = findings.kinds.get(kind)
    if t is None:
        findings.kinds[kind] = dataclasses.replace(k, lines=list(k.lines))
        return
    t.count += k.count
    room = MAX_LINES_PER_FINDING - len(t.lines)
    if room > 0:
        t.lines.extend(k.lines[:room])
    if t.first_line is None and k.first_line is not None:
        t.first_line = k.first_line
    if not t.example and k.example:
        t.example = k.example


@dataclass
class _Saturation:
    lines: list[int] = field(default_factory=list)
    count: int = 0
    first: int = -1
    last: int = -1


class RawAssembler:
    """The checks that turn parsed rows into a Recording, block by block (``stream=True``) or on one
    whole table.

    Every row-local check runs on each block as it comes (non-finite values, the magnetometer's
    repairs, the time base, the µs counter's unwrap with its last value carried, out-of-order rows
    with two rows of look-ahead and the running maximum carried, saturation, extra columns); what
    needs the whole recording runs in :meth:`result` on the kept rows' time column alone (the median
    rate, gaps, rate changes, the magnetometer's rate) together with the limits (bad rows, strict
    mode) and every error, raised in the order the whole-recording checks raise them. Findings are
    collected per step and merged in that order (:class:`_SiteFindings`), so the QC, the samples and
    the errors do not depend on where the blocks end (tests/ingest/test_raw_session.py).

    ``feed`` returns the samples decided so far (two rows lag behind, for the out-of-order check);
    ``end`` the rest. With ``stream=True`` a file that needs a whole-file decision contradicting
    samples already returned raises :class:`NeedsWholeFile`.
    """

    def __init__(
        self,
        layout: _Layout,
        hdr: _Header,
        prof: DeviceProfile,
        options: dict[str, Any],
        factors: dict[str, float],
        units: dict[str, str],
        findings: _Findings,
        *,
        strict: bool,
        name: str,
        path: Path,
        colnames: list[str],
        stream: bool = True,
    ) -> None:
        self.layout, self.hdr, self.prof, self.options = layout, hdr, prof, options
        self.factors, self.units, self.findings = factors, units, findings
        self.strict, self.name, self.path, self.colnames = strict, name, path, colnames
        self.stream = stream
        self._core = _SiteFindings(name)  # drop_nonfinite_core
        self._mag = _SiteFindings(name)  # the magnetometer's NaN/inf and partial rows
        self._wrap = _SiteFindings(name)  # the µs counter
        self._order_f = _SiteFindings(name)  # time jumps, duplicates, steps back
        self.kept_core = 0  # rows with finite time/acc/gyr
        self.error: IngestError | None = None  # the first time-column error (raised in result())
        # the start time: parsed once; its errors are raised in result(), where the whole-recording
        # checks raise them
        self.start_text, self.start_src = _merge("start_time", hdr, options, name)
        self.start_ns, self.has_tz, self.start_bad, self.start_parsed = 0, True, False, False
        if self.start_text is not None:
            try:
                self.start_ns, self.has_tz = parse_iso8601_ns(str(self.start_text))
                self.start_parsed = True
            except ValueError:
                self.start_bad = True  # "invalid start_time", raised by result()
        self.t_min: int | None = None
        self.t_max: int | None = None
        self._c_last: int | None = None  # the counter's last raw value and its unwrapped time
        self._rel_last = 0
        self._pend: dict[str, Any] | None = None  # rows waiting for their two rows of look-ahead
        self._prev_t: int | None = None  # time of the row before the pending ones (None: file start)
        self._candidates = 0
        self._run_max: int | None = None
        self.n = 0
        # the kept rows' time column (8 bytes a sample), file lines (as runs of consecutive lines) and
        # magnetometer rows (1 byte a sample)
        self._times = _Column(np.int64)
        self._lines = _Lines()
        self._mag_rows = _Column(np.bool_)
        self._sat = {s: _Saturation() for s in ("acc", "gyr", "mag")}
        self._plateaus = Plateaus(MAX_LINES_PER_FINDING)  # clipping below the profile's range
        self._acc_any = False
        self._extras: list[tuple[str, int]] | None = None  # (name, column) of the kept extra columns
        self._bad_extra: set[int] | None = None
        self._extra_int: dict[str, bool] = {}
        self._neg_zero: dict[str, bool] = {}
        self._first_line: int | None = None

    # per block ------------------------------------------------------------------------------------
    def reserve(self, rows: int) -> None:
        """Room for about ``rows`` kept rows in the whole-file columns (an estimate: more grows them)."""
        for c in (self._times, self._mag_rows):
            c.reserve(rows)

    def feed(
        self, table: np.ndarray, lines: np.ndarray, bad_extra: set[int], *, final: bool = False
    ) -> AssembledBlock | None:
        """Check the rows ``table`` (k, ncols) float64 with their file ``lines`` (k,); the samples
        decided so far (None when none). ``final``: no rows follow (then :meth:`end` is not needed).
        """
        layout = self.layout
        if self._bad_extra is None:
            self._bad_extra = set(bad_extra)
            self._extras = [(c, j) for c, j in layout.extras.items() if j not in bad_extra]
        elif bad_extra != self._bad_extra:
            if self.stream and (self.n or self._pend is not None):
                raise NeedsWholeFile("an extra column found not numeric after its first samples")
            self._bad_extra = set(bad_extra)
            self._extras = [(c, j) for c, j in layout.extras.items() if j not in bad_extra]
        table, lines = drop_nonfinite_core(table, lines, layout, self.colnames, self._core)
        mag = self._mag_repairs(table, lines)
        self.kept_core += len(table)
        if not len(table):
            return self.end() if final else None
        t_rel = self._t_rel(table[:, layout.time_index], lines)
        if t_rel is None or self.start_bad:
            return None  # an error will be raised: only the time column's first error matters now
        lo, hi = int(t_rel.min()), int(t_rel.max())
        self.t_min = lo if self.t_min is None else min(self.t_min, lo)
        self.t_max = hi if self.t_max is None else max(self.t_max, hi)
        if not (_INT64_MIN < self.start_ns + self.t_min and self.start_ns + self.t_max < _INT64_MAX):
            self.start_bad = True  # "start_time out of range", raised by result()
            return None
        rows = {
            "t": np.int64(self.start_ns) + t_rel,
            "lines": lines,
            "acc": _scaled(table, layout.acc, self.factors["acc"]),  # new arrays, in SI units
            "gyr": _scaled(table, layout.gyr, self.factors["gyr"]),
            "mag": mag,
        }
        for cname, j in self._extras or ():
            rows["x:" + cname] = np.ascontiguousarray(table[:, j])
        return self._order(rows, final=final)

    def end(self) -> AssembledBlock | None:
        """The rows still waiting for look-ahead (call once, after the last :meth:`feed`)."""
        if self.error is not None or self.start_bad or self._pend is None:
            return None
        return self._order(None, final=True)

    def _mag_repairs(self, table: np.ndarray, lines: np.ndarray) -> np.ndarray | None:
        layout = self.layout
        if layout.mag is None:
            return None
        if _columns_finite(table, layout.mag):
            return _scaled(table, layout.mag, self.factors["mag"])
        mag = table[:, layout.mag]  # a copy (fancy indexing)
        nan_x = np.isnan(mag[:, 0])
        with np.errstate(invalid="ignore"):
            has_inf = bool(
                np.isinf(np.fmax.reduce(mag, axis=None)) or np.isinf(np.fmin.reduce(mag, axis=None))
            )
        # the normal lower-rate case: whole rows empty, nothing else to look at
        if not has_inf and (nan_x == np.isnan(mag[:, 1])).all() and (nan_x == np.isnan(mag[:, 2])).all():
            return _scaled(mag, range(3), self.factors["mag"])
        bad = ~np.isfinite(mag).all(axis=1)
        sub, sub_lines = mag[bad], lines[bad]
        inf_m = np.isinf(sub).any(axis=1)
        if inf_m.any():
            self._mag.add(
                FindingKind.NAN_VALUE,
                "warning",
                "NaN/inf magnetometer value: the row's mag set to NaN",
                sub_lines[inf_m],
                count=int(inf_m.sum()),
            )
        partial = np.isfinite(sub).any(axis=1) & ~inf_m
        if partial.any():
            self._mag.add(
                FindingKind.PARTIAL_MAG,
                "warning",
                "rows with one or two empty mag fields: the row's mag set to NaN",
                sub_lines[partial],
                count=int(partial.sum()),
            )
        mag[bad] = np.nan
        return _scaled(mag, range(3), self.factors["mag"])

    def _t_rel(self, t: np.ndarray, lines: np.ndarray) -> np.ndarray | None:
        """Times relative to the start, int64 ns (:func:`_times_ns` with the counter's state carried);
        None after the time column's first error.
        """
        if self.error is not None:
            return None
        kind = self.layout.time_kind
        if kind != "counter_us32" or self._c_last is None:
            try:
                rel = _times_ns(t, kind, lines, self.name, self._wrap)
            except IngestError as exc:
                self.error = exc
                return None
            if kind == "counter_us32":
                self._c_last, self._rel_last = int(t[-1]), int(rel[-1])
            return rel
        bad = (t != np.floor(t)) | (t < 0) | (t >= _COUNTER_MOD)
        if bad.any():
            try:
                _times_ns(t, kind, lines, self.name, _Findings(self.name))
            except IngestError as exc:
                self.error = exc
            return None
        c = np.concatenate([[self._c_last], t.astype(np.int64)])
        step = np.diff(c)
        d = step % _COUNTER_MOD
        d[d >= _COUNTER_MOD // 2] -= _COUNTER_MOD  # a step back, not a wrap
        wraps = np.flatnonzero((step < 0) & (d > 0))
        if len(wraps):
            self._wrap.add(
                FindingKind.TIME_WRAP,
                "info",
                "the 32-bit microsecond counter wrapped at 2**32 (unwrapped)",
                lines[wraps],
                count=len(wraps),
            )
        rel_us = self._rel_last // 1000 + np.cumsum(d)
        self._c_last, self._rel_last = int(c[-1]), int(rel_us[-1]) * 1000
        return rel_us * 1000

    def _order(self, rows: dict[str, Any] | None, *, final: bool) -> AssembledBlock | None:
        """Drop the rows out of time order (a lone later row: ``time_jump``; a repeated or earlier
        time: ``duplicate_time``, ``backwards_time``) among the rows whose two next rows are known.
        """
        pend = self._pend
        if rows is None:
            buf = pend
        elif pend is None:
            buf = rows
        else:
            buf = {k: None if v is None else np.concatenate([v, rows[k]]) for k, v in pend.items()}
        if buf is None:
            return None
        t = buf["t"]
        m = len(t)
        ndec = m if final else max(m - 2, 0)
        if ndec == 0:
            self._pend = buf
            return None
        # a lone time later than the rows after it (_time_spikes, on the rows decided now)
        spike = np.zeros(ndec, dtype=bool)
        back_step = np.flatnonzero(t[1 : ndec + 1] < t[: min(ndec, m - 1)])
        if len(back_step):
            self._candidates += len(back_step)
            if self._candidates > _SPIKE_CANDIDATES:
                if self.stream:
                    raise NeedsWholeFile("too many rows out of time order for the lone-spike rule")
            else:
                i = back_step
                before = np.where(
                    i > 0, t[np.maximum(i - 1, 0)], self._prev_t if self._prev_t is not None else 0
                )
                before_ok = (t[i + 1] > before) | ((i == 0) & (self._prev_t is None))
                t2 = t[np.minimum(i + 2, m - 1)]
                after_ok = (i + 2 < m) & (t2 > t[i + 1]) & (t2 < t[i])
                spike[i[before_ok & after_ok]] = True
        if spike.any():
            k = int(np.flatnonzero(spike)[0])
            self._order_f.add(
                FindingKind.TIME_JUMP,
                "warning",
                "rows with a timestamp out of sequence (later than the rows after them) skipped",
                buf["lines"][:ndec][spike],
                count=int(spike.sum()),
                example=f"expected a time before {_fmt_t(t[k + 1] - self.start_ns)}, found "
                f"{_fmt_t(t[k] - self.start_ns)} at line {buf['lines'][k]}",
            )
        self._prev_t = int(t[ndec - 1])
        keep = np.flatnonzero(~spike)
        td = t[keep]
        dup = back = None
        if len(td):
            if self._run_max is None:
                prev = np.maximum.accumulate(td)[:-1]
                dup = np.concatenate([[False], td[1:] == prev])
                back = np.concatenate([[False], td[1:] < prev])
                prev = np.concatenate([[td[0]], prev])
            else:
                prev = np.maximum.accumulate(np.concatenate([[self._run_max], td]))[:-1]
                dup, back = td == prev, td < prev
            top = int(td.max())
            self._run_max = top if self._run_max is None else max(self._run_max, top)
            ld = buf["lines"][keep]
            if dup.any():
                i = int(np.flatnonzero(dup)[0])
                self._order_f.add(
                    FindingKind.DUPLICATE_TIME,
                    "warning",
                    "rows with a repeated timestamp skipped",
                    ld[dup],
                    count=int(dup.sum()),
                    example=f"expected a time after the previous row, found the same "
                    f"time {_fmt_t(td[i] - self.start_ns)} at line {ld[i]}",
                )
            if back.any():
                i = int(np.flatnonzero(back)[0])
                self._order_f.add(
                    FindingKind.BACKWARDS_TIME,
                    "warning",
                    "rows with a timestamp before an earlier row skipped",
                    ld[back],
                    count=int(back.sum()),
                    example=f"expected a time after {_fmt_t(prev[i] - self.start_ns)}, found "
                    f"{_fmt_t(td[i] - self.start_ns)} at line {ld[i]}",
                )
            if dup.any() or back.any():
                keep = keep[~(dup | back)]
        self._pend = None if ndec == m else {k: None if v is None else v[ndec:] for k, v in buf.items()}
        if len(keep) == ndec:
            out = {k: None if v is None else v[:ndec] for k, v in buf.items()}
        else:
            out = {k: None if v is None else v[keep] for k, v in buf.items()}
        return self._samples(out)

    def _samples(self, rows: dict[str, Any]) -> AssembledBlock | None:
        """Units, saturation and the per-sample state of the decided rows ``rows``."""
        k = len(rows["t"])
        if not k:
            return None
        prof = self.prof
        arrays: dict[str, np.ndarray] = {}
        for s in ("acc", "gyr", "mag"):
            a = rows[s]  # in SI units (:func:`_scaled`), C-contiguous
            if a is None:
                continue
            arrays[s] = a
            self._plateaus.feed(s, a, rows["lines"], self.n)
            rng_key, base, _unit = _RANGE_BASE[s]
            rng = getattr(prof, rng_key)
            if rng is None:
                continue
            limit = rng * base
            tol = self.factors[s] if self.units[s].lower() == "lsb" else 1e-6 * limit
            with np.errstate(invalid="ignore"):
                peak = max(float(np.fmax.reduce(a, axis=None)), -float(np.fmin.reduce(a, axis=None)))
            if not peak >= limit - tol:
                continue
            with np.errstate(invalid="ignore"):
                sat = (np.abs(a) >= limit - tol).any(axis=1)
            if sat.any():
                idx = np.flatnonzero(sat)
                acc_s = self._sat[s]
                room = MAX_LINES_PER_FINDING - len(acc_s.lines)
                if room > 0:
                    acc_s.lines.extend(int(x) for x in rows["lines"][idx[:room]])
                acc_s.count += len(idx)
                if acc_s.first < 0:
                    acc_s.first = self.n + int(idx[0])
                acc_s.last = self.n + int(idx[-1])
        if not self._acc_any and arrays["acc"].any():
            self._acc_any = True
        extra: dict[str, np.ndarray] = {}
        for cname, _j in self._extras or ():
            col = rows["x:" + cname]
            extra[cname] = col
            if self._extra_int.get(cname, True):
                fin = np.isfinite(col)
                self._extra_int[cname] = bool(
                    fin.all() and np.array_equal(col, np.round(col)) and np.abs(col).max(initial=0) < 2**53
                )
                if self._extra_int[cname] and not self._neg_zero.get(cname):
                    self._neg_zero[cname] = bool(np.signbit(col[col == 0]).any())
        if self._first_line is None:
            self._first_line = int(rows["lines"][0])
        t = rows["t"]
        self._times.put(t)
        self._lines.put(rows["lines"])
        if "mag" in arrays:
            self._mag_rows.put(~np.isnan(arrays["mag"][:, 0]))  # rows are whole: all NaN or none
        self.n += k
        return AssembledBlock(t, arrays["acc"], arrays["gyr"], arrays.get("mag"), extra)

    # the end --------------------------------------------------------------------------------------
    def result(self, rows_read: int, bad_extra: set[int]) -> AssembledResult:
        """The whole-recording checks, findings and errors (in the whole-recording order)."""
        findings, name, prof, hdr, options = self.findings, self.name, self.prof, self.hdr, self.options
        if self.stream and (self.n or self._pend is not None) and bad_extra != self._bad_extra:
            raise NeedsWholeFile("an extra column found not numeric after its first samples")
        self._core.merge_into(findings, (FindingKind.NAN_VALUE, FindingKind.MISSING_VALUE))
        self._mag.merge_into(findings, (FindingKind.NAN_VALUE, FindingKind.PARTIAL_MAG))
        if self.kept_core == 0:
            raise IngestError(
                "no valid samples",
                where=name,
                expected="at least two valid sample rows",
                found=f"0 of {rows_read} rows usable",
            )
        if self.error is not None:
            raise self.error
        self._wrap.merge_into(findings, (FindingKind.TIME_WRAP,))

        # start time
        start_text, src, start_ns = self.start_text, self.start_src, self.start_ns
        if start_text is None:
            start_text = ""
            findings.add(
                FindingKind.NO_START_TIME,
                "warning",
                "no start_time in the header: times count from the UNIX epoch",
            )
        else:
            where = f"{name}:{hdr.meta_lines['start_time']}" if src == "header" else name
            if self.start_bad and not self.start_parsed:
                raise IngestError(
                    "invalid start_time",
                    where=where,
                    expected="an ISO 8601 date-time like 2026-03-14T10:22:05.120+03:00",
                    found=repr(start_text),
                )
            span = (self.t_min or 0, self.t_max or 0)
            if not (_INT64_MIN < start_ns + span[0] and start_ns + span[1] < _INT64_MAX):
                raise IngestError(
                    "start_time out of range",
                    where=where,
                    expected="a date-time between 1677-09-22 and 2262-04-11 (times are int64 ns since 1970)",
                    found=repr(start_text),
                )
            if not self.has_tz:
                findings.add(
                    FindingKind.START_TIME_NO_OFFSET,
                    "warning",
                    f"start_time {start_text} has no UTC offset: taken as UTC",
                    [hdr.meta_lines.get("start_time", 0)] if src == "header" else [],
                )
        self._order_f.merge_into(
            findings, (FindingKind.TIME_JUMP, FindingKind.DUPLICATE_TIME, FindingKind.BACKWARDS_TIME)
        )

        # limits and strictness
        skipped = sum(k.count for kind, k in findings.kinds.items() if kind in _SKIP_KINDS)
        allowed = max(MIN_BAD_ROWS_ALLOWED, int(prof.max_bad_row_fraction * rows_read))
        if skipped > allowed:
            worst = min(
                (k for k in findings.kinds if k in _SKIP_KINDS),
                key=lambda k: findings.kinds[k].first_line or 0,
            )
            raise IngestError(
                f"too many bad rows: {skipped} of {rows_read} rows would be skipped "
                f"(first: {findings.message(worst)})",
                where=findings.where(worst),
                expected=f"at most {allowed} (max(10, {prof.max_bad_row_fraction:g} of the rows))",
                found=str(skipped),
            )
        if self.strict:
            repairs = [k for k in findings.kinds if k in _REPAIR_KINDS]
            if repairs:
                first = min(repairs, key=lambda k: findings.kinds[k].first_line or 0)
                raise IngestError(
                    f"strict mode: {findings.message(first)}",
                    where=findings.where(first),
                    expected="a file that needs no repair",
                    found=f"{len(repairs)} kind(s) of repair: " + ", ".join(sorted(repairs)),
                )
        n = self.n
        if n < 2:
            raise IngestError(
                "too few valid samples", where=name, expected="at least 2 valid sample rows", found=str(n)
            )

        # sample rate, gaps: the time column of the kept rows, whole; its steps a piece at a time
        # (:class:`_Steps`), never whole (8 B a sample, and each median's copy of them)
        time_ns = self._times.values()
        lines = self._lines  # indexed like the (N,) array of the kept rows' file lines
        steps = _Steps(time_ns)
        period = steps.median()
        measured = NS_PER_S / period
        gaps = steps.where_above(GAP_PERIODS * period)
        if len(gaps):
            dt_gaps = time_ns[gaps + 1] - time_ns[gaps]
            longest = int(np.argmax(dt_gaps))
            missing = int(np.sum(np.rint(dt_gaps / period) - 1))
            g = gaps[longest]
            findings.add(
                FindingKind.GAP,
                "warning",
                f"gaps longer than {GAP_PERIODS} sample periods (> {GAP_PERIODS * period / 1e6:.3g} ms), "
                f"about {missing} samples missing",
                lines[gaps + 1],
                count=len(gaps),
                sample_range=(int(gaps[0]), int(gaps[-1]) + 2),
                example=f"longest {dt_gaps[longest] / 1e6:.6g} ms before line {lines[g + 1]} "
                f"(t = {(time_ns[g + 1] - time_ns[0]) / NS_PER_S:.3f} s)",
            )
            del dt_gaps
        _rate_change(steps, period, lines, prof.rate_error_fraction, findings)
        rate_val, rate_src = _merge("sample_rate_hz", hdr, options, name)
        nominal = None
        if rate_val is not None:
            nominal = _float_meta("sample_rate_hz", rate_val, hdr, name)
        elif prof.nominal_rate_hz is not None:
            nominal, rate_src = prof.nominal_rate_hz, "profile"
        if nominal is not None:
            rel = abs(measured / nominal - 1.0)
            msg = (
                f"measured sample rate {measured:.6g} Hz differs from the nominal {nominal:.6g} Hz "
                f"({rate_src}) by {100 * rel:.3g} %"
            )
            if rel > prof.rate_error_fraction and rate_src != "profile":
                where = f"{name}:{hdr.meta_lines['sample_rate_hz']}" if rate_src == "header" else name
                raise IngestError(
                    "sample rate disagrees with the timestamps",
                    where=where,
                    expected=f"{nominal:.6g} Hz ± {100 * prof.rate_error_fraction:g} % ({rate_src})",
                    found=f"{measured:.6g} Hz from the median time step"
                    + (
                        f" ({findings.message(FindingKind.RATE_CHANGE)})"
                        if FindingKind.RATE_CHANGE in findings.kinds
                        else ""
                    ),
                )
            if rel > prof.rate_warn_fraction:
                findings.add(FindingKind.RATE_MISMATCH, "warning", msg)
            if rate_src == "profile" and rel > prof.rate_error_fraction:
                nominal = None  # the profile's default rate is not this device's: record no nominal rate

        # saturation (one finding per sensor, grouped under a per-sensor key until built)
        for s in ("acc", "gyr") + (("mag",) if self.layout.mag is not None else ()):
            sat = self._sat[s]
            if sat.count:
                rng_key, _base, unit_label = _RANGE_BASE[s]
                rng = getattr(prof, rng_key)
                findings.add(
                    f"{FindingKind.SATURATION}_{s}",
                    "warning",
                    f"{s} at its range limit (±{rng:g} {unit_label}) in {sat.count} samples",
                    sat.lines,
                    count=sat.count,
                    sample_range=(sat.first, sat.last + 1),
                )
            elif s in ("acc", "gyr"):  # flat at an extreme below the range (ingest/clipping.py)
                rng_key, base, unit_label = _RANGE_BASE[s]
                rng = getattr(prof, rng_key)
                clip = self._plateaus.clipped(s, None if rng is None else rng * base)
                if clip is not None:
                    axes = ", ".join(
                        f"{ax} at {v / base:+.4g} {unit_label} in {c} samples ({k} plateaus)"
                        for ax, v, c, k in clip.axes
                    )
                    limit = f"below its range limit (±{rng:g} {unit_label})" if rng else "(no range known)"
                    findings.add(
                        f"{FindingKind.SATURATION}_{s}",
                        "warning",
                        f"{s} clipped: flat at its extreme {limit}: {axes}; the device's range is "
                        "likely set lower than its profile's, and the values beyond it are lost "
                        "(peak rates, impacts)",
                        list(clip.lines),
                        count=clip.count,
                        sample_range=(clip.first, clip.last + 1),
                    )
        if not self._acc_any:
            # no gravity in any sample: a sensor that did not record (fusion cannot level on it)
            raise IngestError(
                "the accelerometer reads 0 in every sample",
                where=f"{name}:{self._first_line}",
                expected="gravity (about 1 g) in the accelerometer: the recording of a working sensor",
                found=f"acc_x = acc_y = acc_z = 0 in all {n} rows",
            )
        mag_rate = None
        if self.layout.mag is not None:
            has_mag = self._mag_rows.values()
            n_fin = int(np.count_nonzero(has_mag))
            if n_fin >= 2:
                # the steps between the rows with a mag sample: the time steps themselves when every row
                # has one (the same median: period)
                mag_period = period if n_fin == len(time_ns) else _Steps(time_ns, has_mag).median()
                mag_rate = NS_PER_S / mag_period
                if mag_rate < 0.95 * measured:
                    findings.add(
                        FindingKind.MAG_LOWER_RATE,
                        "info",
                        f"magnetometer at {mag_rate:.6g} Hz, acc/gyro at "
                        f"{measured:.6g} Hz: rows without a mag sample hold NaN",
                        count=n - n_fin,
                    )
        else:
            findings.add(
                FindingKind.NO_MAGNETOMETER, "warning", "no magnetometer columns: heading cannot be estimated"
            )

        # extra columns
        dtypes: dict[str, np.dtype] = {}
        for cname, j in self.layout.extras.items():
            if j in bad_extra:
                findings.add(
                    FindingKind.EXTRA_IGNORED, "info", f"extra column {cname!r} is not numeric: ignored"
                )
                continue
            as_int = self._extra_int.get(cname, True)
            if self.stream and as_int and self._neg_zero.get(cname):
                raise NeedsWholeFile(f"extra column {cname!r}: integers with a -0")
            dtypes[cname] = np.dtype(np.int64 if as_int else np.float64)
            if cname in self.layout.unknown_extras:
                findings.add(
                    FindingKind.EXTRA_COLUMN, "info", f"column {cname!r} not in the profile: kept in extra"
                )

        info = _session_info(hdr, options, self.path, prof, start_text, start_ns, nominal, measured, mag_rate)
        qc = QCReport(rows_read=rows_read, rows_kept=n, findings=_rename_saturation(findings.build()))
        return AssembledResult(info=info, qc=qc, time_ns=time_ns, extra_dtypes=dtypes)


def _assemble(
    table: np.ndarray,
    lines: np.ndarray,
    layout: _Layout,
    hdr: _Header,
    prof: DeviceProfile,
    options: dict[str, Any],
    factors: dict[str, float],
    units: dict[str, str],
    findings: _Findings,
    *,
    strict: bool,
    name: str,
    path: Path,
    rows_read: int,
    bad_extra: set[int],
    colnames: list[str],
) -> Recording:
    """The parsed table of a whole file as a Recording: :class:`RawAssembler` on one block."""
    asm = RawAssembler(
        layout, hdr, prof, options, factors, units, findings,
        strict=strict, name=name, path=path, colnames=colnames, stream=False,
    )  # fmt: skip
    first = asm.feed(table, lines, bad_extra, final=True)
    res = asm.result(rows_read, bad_extra)
    if first is None:  # pragma: no cover - result() raises "too few valid samples" first
        raise IngestError("too few valid samples", where=name)
    extra = {
        c: first.extra[c].astype(dt) if dt != first.extra[c].dtype else first.extra[c]
        for c, dt in res.extra_dtypes.items()
    }
    return Recording(
        time_ns=first.time_ns,
        acc=first.acc,
        gyr=first.gyr,
        mag=first.mag,
        info=res.info,
        qc=res.qc,
        extra=extra,
    )


def _rate_change(
    steps: _Steps, period: float, lines: np.ndarray, tolerance: float, findings: _Findings
) -> None:
    """Record a ``rate_change`` when the rate of a stretch of the file departs from its median rate.

    The local rate is the median time step of blocks of :data:`RATE_BLOCK` steps (a lone gap or a
    jittered step does not move a block's median); a block off the file's median step ``period`` by
    more than ``tolerance`` (the profile's ``rate_error_fraction``) belongs to a stretch at another
    rate. ``steps`` the time steps (N-1,) int64 ns (:class:`_Steps`), ``lines`` (N,) the rows' file
    lines.
    """
    nb = len(steps) // RATE_BLOCK
    if nb < 2:
        return
    local = steps.block_medians(RATE_BLOCK, nb)
    off = np.abs(local / period - 1.0) > tolerance
    if not off.any():
        return
    blocks = np.flatnonzero(off)
    first = int(blocks[0])
    # the first stretch of consecutive off blocks
    run_end = first
    while run_end + 1 < nb and off[run_end + 1]:
        run_end += 1
    r0, r1 = NS_PER_S / period, NS_PER_S / float(np.median(local[first : run_end + 1]))

    # the stretch's ends to the step: its first step off the median rate, its first step back on it
    def step_off(a: int, b: int) -> np.ndarray:
        return np.abs(steps.part(a, b) / period - 1.0) > tolerance

    lo = max(0, (first - 1) * RATE_BLOCK)
    s0 = lo + int(np.argmax(step_off(lo, (first + 1) * RATE_BLOCK)))
    if run_end == nb - 1:
        s1 = len(steps)
    else:
        hi = (run_end + 1) * RATE_BLOCK - RATE_BLOCK // 2
        s1 = steps.first_from(hi, lambda a, b: ~step_off(a, b))
        s1 = max(s1, s0 + 1)
    runs = count_runs(off)
    findings.add(
        FindingKind.RATE_CHANGE,
        "warning",
        f"the sample rate changes within the file: {r1:.6g} Hz from line {lines[s0 + 1]} to line "
        f"{lines[s1]} ({s1 - s0} samples), {r0:.6g} Hz (the median rate) elsewhere"
        + (f"; {runs} stretches at another rate" if runs > 1 else ""),
        [lines[s0 + 1]],
        count=runs,
        sample_range=(s0 + 1, s1 + 1),
    )


def _time_spikes(t: np.ndarray, max_candidates: int = 10_000) -> np.ndarray:
    """Rows whose time is later than the next row's while the rows around them are in order.

    ``t[i] > t[i+2] > t[i+1] > t[i-1]`` (or ``i`` the first row): row ``i`` is later than both rows
    after it, which are in order with the row before it, so row ``i`` is out of sequence, not the rows
    after it. (When ``t[i+2] > t[i]``, row ``i+1`` is the one out of sequence: a step back.) (N,) bool.
    """
    n = len(t)
    mask = np.zeros(n, dtype=bool)
    i = np.flatnonzero(np.diff(t) < 0)
    if len(i) == 0 or len(i) > max_candidates:
        return mask
    before_ok = (i == 0) | (t[np.maximum(i - 1, 0)] < t[i + 1])
    t2 = t[np.minimum(i + 2, n - 1)]
    after_ok = (i + 2 < n) & (t2 > t[i + 1]) & (t2 < t[i])
    mask[i[before_ok & after_ok]] = True
    return mask


def _take(keep: np.ndarray, *arrays: np.ndarray | None) -> tuple[np.ndarray | None, ...]:
    """The rows ``keep`` (N,) bool of each array (``None`` stays ``None``)."""
    return tuple(None if a is None else a[keep] for a in arrays)


def _scaled(table: np.ndarray, cols: Sequence[int], factor: float) -> np.ndarray:
    """``table[:, cols] * factor`` (the unit factor) as a new C-contiguous array, in one pass (the
    columns of a sensor are consecutive in an export: a view, not a gathered copy, is multiplied).
    """
    cols = list(cols)
    out = np.empty((table.shape[0], len(cols)))
    c0 = cols[0] if cols else 0
    src = table[:, c0 : c0 + len(cols)] if cols == list(range(c0, c0 + len(cols))) else table[:, cols]
    return np.multiply(src, factor, out=out)


def _columns_finite(table: np.ndarray, cols) -> bool:
    """True when every value of ``table[:, cols]`` is finite (column sums: no temporary arrays).

    A sum that overflows says "not finite" for finite values: the callers then look at the values
    themselves (a shortcut, never a decision). Several columns: every column's sum in one reduction.
    """
    cols = list(cols)
    with np.errstate(invalid="ignore", over="ignore"):
        if len(cols) > 1 and table.ndim == 2:
            return bool(np.isfinite(np.add.reduce(table, axis=0)[cols]).all())
        return all(bool(np.isfinite(np.add.reduce(table[:, j]))) for j in cols)


def _rename_saturation(findings: tuple[QCFinding, ...]) -> tuple[QCFinding, ...]:
    # per-sensor keys (saturation_acc, ...) only group the collector's findings: one kind is written
    sat = f"{FindingKind.SATURATION}_"
    return tuple(
        dataclasses.replace(f, kind=FindingKind.SATURATION) if f.kind.startswith(sat) else f for f in findings
    )


def _fmt_t(t_ns: int | np.integer) -> str:
    return f"{int(t_ns) / 1e6:.6g} ms"


def _session_info(
    hdr: _Header,
    options: dict[str, Any],
    path: Path,
    prof: DeviceProfile,
    start_text: str,
    start_ns: int,
    nominal: float | None,
    measured: float,
    mag_rate: float | None,
) -> SessionInfo:
    def get(key: str) -> str:
        v, _ = _merge(key, hdr, options, path.name)
        return "" if v is None else str(v)

    # header keys the reader reads itself (the rest go to ``extra``): the format version and every key
    # an option can give
    consumed = {"omotion_format", *HEADER_OPTIONS}
    extra = {k: v for k, v in hdr.meta.items() if k not in consumed}
    return SessionInfo(
        session=get("session") or path.stem,
        subject=get("subject"),
        activity=get("activity"),
        device=get("device"),
        serial=get("serial"),
        firmware=get("firmware"),
        start_time=str(start_text),
        start_time_ns=int(start_ns),
        source_name=path.name,
        source_format="omotion" if prof.name == "o-motion" else prof.name,
        nominal_rate_hz=nominal,
        measured_rate_hz=float(measured),
        mag_rate_hz=None if mag_rate is None else float(mag_rate),
        extra=extra,
    )
