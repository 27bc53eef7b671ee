"""The raw reader's assembly of the parsed table into a Recording: times, start time, bad and
out-of-order rows, limits and strict mode, rate, gaps and rate changes, saturation, extra columns,
session info. The fault table is in :mod:`omotion.ingest.raw`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..conventions import NS_PER_S
from ..errors import IngestError
from ..records import FindingKind, QCFinding, QCReport, Recording, SessionInfo
from ..spans import count_runs
from .profiles import DeviceProfile
from .raw_findings import (
    _INT64_MAX,
    _INT64_MIN,
    _RANGE_BASE,
    _REPAIR_KINDS,
    _SKIP_KINDS,
    GAP_PERIODS,
    HEADER_OPTIONS,
    MIN_BAD_ROWS_ALLOWED,
    RATE_BLOCK,
    _Findings,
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
    table, lines = drop_nonfinite_core(table, lines, layout, colnames, findings)

    mag = None
    if layout.mag is not None:
        mag = table[:, layout.mag]  # a copy (fancy indexing)
        if not _columns_finite(mag, range(3)):
            nan_x = np.isnan(mag[:, 0])
            with np.errstate(invalid="ignore"):
                has_inf = bool(
                    np.isinf(np.fmax.reduce(mag, axis=None)) or np.isinf(np.fmin.reduce(mag, axis=None))
                )
            # the normal lower-rate case: whole rows empty, nothing else to look at
            whole_rows = (
                not has_inf and (nan_x == np.isnan(mag[:, 1])).all() and (nan_x == np.isnan(mag[:, 2])).all()
            )
            if not whole_rows:
                bad = ~np.isfinite(mag).all(axis=1)
                sub, sub_lines = mag[bad], lines[bad]
                inf_m = np.isinf(sub).any(axis=1)
                if inf_m.any():
                    findings.add(
                        FindingKind.NAN_VALUE,
                        "warning",
                        "NaN/inf magnetometer value: the row's mag set to NaN",
                        sub_lines[inf_m],
                        count=int(inf_m.sum()),
                    )
                partial = np.isfinite(sub).any(axis=1) & ~inf_m
                if partial.any():
                    findings.add(
                        FindingKind.PARTIAL_MAG,
                        "warning",
                        "rows with one or two empty mag fields: the row's mag set to NaN",
                        sub_lines[partial],
                        count=int(partial.sum()),
                    )
                mag[bad] = np.nan

    if len(table) == 0:
        raise IngestError(
            "no valid samples",
            where=name,
            expected="at least two valid sample rows",
            found=f"0 of {rows_read} rows usable",
        )
    t_rel = _times_ns(table[:, layout.time_index], layout.time_kind, lines, name, findings)

    # start time
    start_text, src = _merge("start_time", hdr, options, name)
    start_ns = 0
    if start_text is None:
        start_text = ""
        findings.add(
            FindingKind.NO_START_TIME,
            "warning",
            "no start_time in the header: times count from the UNIX epoch",
        )
    else:
        try:
            start_ns, has_tz = parse_iso8601_ns(str(start_text))
        except ValueError:
            where = f"{name}:{hdr.meta_lines['start_time']}" if src == "header" else name
            raise IngestError(
                "invalid start_time",
                where=where,
                expected="an ISO 8601 date-time like 2026-03-14T10:22:05.120+03:00",
                found=repr(start_text),
            ) from None
        span = (int(t_rel.min()), int(t_rel.max())) if len(t_rel) else (0, 0)
        if not (_INT64_MIN < start_ns + span[0] and start_ns + span[1] < _INT64_MAX):
            where = f"{name}:{hdr.meta_lines['start_time']}" if src == "header" else name
            raise IngestError(
                "start_time out of range",
                where=where,
                expected="a date-time between 1677-09-22 and 2262-04-11 (times are int64 ns since 1970)",
                found=repr(start_text),
            )
        if not has_tz:
            findings.add(
                FindingKind.START_TIME_NO_OFFSET,
                "warning",
                f"start_time {start_text} has no UTC offset: taken as UTC",
                [hdr.meta_lines.get("start_time", 0)] if src == "header" else [],
            )
    time_ns = np.int64(start_ns) + t_rel

    # duplicate / backwards timestamps: keep the rows that extend the time base
    if len(time_ns) > 1 and not (np.diff(time_ns) > 0).all():
        # a lone timestamp later than the rows after it (a corrupted counter): drop that one row,
        # not every row that follows it
        spike = _time_spikes(time_ns)
        if spike.any():
            i = int(np.flatnonzero(spike)[0])
            findings.add(
                FindingKind.TIME_JUMP,
                "warning",
                "rows with a timestamp out of sequence (later than the rows after them) skipped",
                lines[spike],
                count=int(spike.sum()),
                example=f"expected a time before {_fmt_t(time_ns[i + 1] - start_ns)}, found "
                f"{_fmt_t(time_ns[i] - start_ns)} at line {lines[i]}",
            )
            time_ns, table, lines, mag = _take(~spike, time_ns, table, lines, mag)
        prev = np.maximum.accumulate(time_ns)[:-1]
        dup = np.concatenate([[False], time_ns[1:] == prev])
        back = np.concatenate([[False], time_ns[1:] < prev])
        if dup.any():
            i = int(np.flatnonzero(dup)[0])
            findings.add(
                FindingKind.DUPLICATE_TIME,
                "warning",
                "rows with a repeated timestamp skipped",
                lines[dup],
                count=int(dup.sum()),
                example=f"expected a time after the previous row, found the same "
                f"time {_fmt_t(time_ns[i] - start_ns)} at line {lines[i]}",
            )
        if back.any():
            i = int(np.flatnonzero(back)[0])
            findings.add(
                FindingKind.BACKWARDS_TIME,
                "warning",
                "rows with a timestamp before an earlier row skipped",
                lines[back],
                count=int(back.sum()),
                example=f"expected a time after {_fmt_t(prev[i - 1] - start_ns)}, found "
                f"{_fmt_t(time_ns[i] - start_ns)} at line {lines[i]}",
            )
        keep = ~(dup | back)
        if not keep.all():
            time_ns, table, lines, mag = _take(keep, time_ns, table, lines, mag)

    # limits and strictness
    skipped = sum(k.count for kind, k in findings.kinds.items() if kind in _SKIP_KINDS)
    allowed = max(MIN_BAD_ROWS_ALLOWED, int(prof.max_bad_row_fraction * rows_read))
    if skipped > allowed:
        worst = min(
            (k for k in findings.kinds if k in _SKIP_KINDS), key=lambda k: findings.kinds[k].first_line or 0
        )
        raise IngestError(
            f"too many bad rows: {skipped} of {rows_read} rows would be skipped "
            f"(first: {findings.message(worst)})",
            where=findings.where(worst),
            expected=f"at most {allowed} (max(10, {prof.max_bad_row_fraction:g} of the rows))",
            found=str(skipped),
        )
    if strict:
        repairs = [k for k in findings.kinds if k in _REPAIR_KINDS]
        if repairs:
            first = min(repairs, key=lambda k: findings.kinds[k].first_line or 0)
            raise IngestError(
                f"strict mode: {findings.message(first)}",
                where=findings.where(first),
                expected="a file that needs no repair",
                found=f"{len(repairs)} kind(s) of repair: " + ", ".join(sorted(repairs)),
            )
    n = len(time_ns)
    if n < 2:
        raise IngestError(
            "too few valid samples", where=name, expected="at least 2 valid sample rows", found=str(n)
        )

    # sample rate, gaps
    dt = np.diff(time_ns)
    period = float(np.median(dt))
    measured = NS_PER_S / period
    gaps = np.flatnonzero(dt > GAP_PERIODS * period)
    if len(gaps):
        longest = int(np.argmax(dt[gaps]))
        missing = int(np.sum(np.rint(dt[gaps] / period) - 1))
        g = gaps[longest]
        findings.add(
            FindingKind.GAP,
            "warning",
            f"gaps longer than {GAP_PERIODS} sample periods (> {GAP_PERIODS * period / 1e6:.3g} ms), "
            f"about {missing} samples missing",
            lines[gaps + 1],
            count=len(gaps),
            sample_range=(int(gaps[0]), int(gaps[-1]) + 2),
            example=f"longest {dt[g] / 1e6:.6g} ms before line {lines[g + 1]} "
            f"(t = {(time_ns[g + 1] - time_ns[0]) / NS_PER_S:.3f} s)",
        )
    _rate_change(dt, period, lines, prof.rate_error_fraction, findings)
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

    # saturation
    arrays: dict[str, np.ndarray] = {}
    for s in ("acc", "gyr") + (("mag",) if mag is not None else ()):
        a = mag if s == "mag" else table[:, getattr(layout, s)]  # fancy indexing: a new array
        a *= factors[s]
        arrays[s] = a
        rng_key, base, unit_label = _RANGE_BASE[s]
        rng = getattr(prof, rng_key)
        if rng is None:
            continue
        limit = rng * base
        tol = factors[s] if units[s].lower() == "lsb" else 1e-6 * limit
        with np.errstate(invalid="ignore"):
            peak = max(float(np.fmax.reduce(a, axis=None)), -float(np.fmin.reduce(a, axis=None)))
        if not peak >= limit - tol:
            continue
        with np.errstate(invalid="ignore"):
            sat = (np.abs(a) >= limit - tol).any(axis=1)
        if sat.any():
            idx = np.flatnonzero(sat)
            # one "saturation" finding per sensor (grouped under a per-sensor key until built)
            findings.add(
                f"{FindingKind.SATURATION}_{s}",
                "warning",
                f"{s} at its range limit (±{rng:g} {unit_label}) in {len(idx)} samples",
                lines[idx],
                count=len(idx),
                sample_range=(int(idx[0]), int(idx[-1]) + 1),
            )
    if not arrays["acc"].any():
        # no gravity in any sample: a sensor that did not record (fusion cannot level on it)
        raise IngestError(
            "the accelerometer reads 0 in every sample",
            where=f"{name}:{int(lines[0])}",
            expected="gravity (about 1 g) in the accelerometer: the recording of a working sensor",
            found=f"acc_x = acc_y = acc_z = 0 in all {n} rows",
        )
    mag_rate = None
    if mag is not None:
        fin_rows = np.flatnonzero(~np.isnan(arrays["mag"][:, 0]))  # rows are whole: all NaN or none
        if len(fin_rows) >= 2:
            mag_rate = NS_PER_S / float(np.median(np.diff(time_ns[fin_rows])))
            if mag_rate < 0.95 * measured:
                findings.add(
                    FindingKind.MAG_LOWER_RATE,
                    "info",
                    f"magnetometer at {mag_rate:.6g} Hz, acc/gyro at "
                    f"{measured:.6g} Hz: rows without a mag sample hold NaN",
                    count=n - len(fin_rows),
                )
    else:
        findings.add(
            FindingKind.NO_MAGNETOMETER, "warning", "no magnetometer columns: heading cannot be estimated"
        )

    # extra columns
    extra: dict[str, np.ndarray] = {}
    for cname, j in layout.extras.items():
        if j in bad_extra:
            findings.add(FindingKind.EXTRA_IGNORED, "info", f"extra column {cname!r} is not numeric: ignored")
            continue
        col = np.ascontiguousarray(table[:, j])  # its own memory, not a view that keeps the table alive
        fin = np.isfinite(col)
        if fin.all() and np.array_equal(col, np.round(col)) and np.abs(col).max(initial=0) < 2**53:
            col = col.astype(np.int64)
        extra[cname] = col
        if cname in layout.unknown_extras:
            findings.add(
                FindingKind.EXTRA_COLUMN, "info", f"column {cname!r} not in the profile: kept in extra"
            )

    info = _session_info(hdr, options, path, prof, start_text, start_ns, nominal, measured, mag_rate)
    qc = QCReport(rows_read=rows_read, rows_kept=n, findings=_rename_saturation(findings.build()))
    return Recording(
        time_ns=time_ns,
        acc=arrays["acc"],
        gyr=arrays["gyr"],
        mag=arrays.get("mag"),
        info=info,
        qc=qc,
        extra=extra,
    )


def _rate_change(
    dt: np.ndarray, period: float, lines: np.ndarray, tolerance: float, findings: _Findings
) -> None:
    """Record a ``rate_change`` when the rate of a stretch of the file departs from its median rate.

    The local rate is the median time step of blocks of :data:`RATE_BLOCK` steps (a lone gap or a
    jittered step does not move a block's median); a block off the file's median step ``period`` by
    more than ``tolerance`` (the profile's ``rate_error_fraction``) belongs to a stretch at another
    rate. ``dt`` (N-1,) int64 ns, ``lines`` (N,) the rows' file lines.
    """
    nb = len(dt) // RATE_BLOCK
    if nb < 2:
        return
    local = np.median(dt[: nb * RATE_BLOCK].reshape(nb, RATE_BLOCK), axis=1)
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
    step_off = np.abs(dt / period - 1.0) > tolerance
    lo = max(0, (first - 1) * RATE_BLOCK)
    s0 = lo + int(np.argmax(step_off[lo : (first + 1) * RATE_BLOCK]))
    if run_end == nb - 1:
        s1 = len(dt)
    else:
        hi = (run_end + 1) * RATE_BLOCK - RATE_BLOCK // 2
        back = ~step_off[hi:]
        s1 = hi + (int(np.argmax(back)) if back.any() else len(back))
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


def _columns_finite(table: np.ndarray, cols) -> bool:
    """True when every value of ``table[:, cols]`` is finite (column sums: no temporary arrays)."""
    with np.errstate(invalid="ignore", over="ignore"):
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
