"""Reader of the O-Motion raw text export (DESIGN §4) and of other CSV exports via a device profile.

:func:`read_raw` accepts every variant of the export as normal input: delimiter ``,`` ``;`` or tab
(detected from the column header row); a decimal comma with ``;`` (or tab); UTF-8 with or without a
BOM (a file that is not UTF-8 is decoded as Windows-1254, with a warning); LF or CRLF; trailing blank
lines; ``time_ms`` (float milliseconds from ``start_time``) or ``timestamp_us`` (the device's unsigned
32-bit microsecond counter, unwrapped); a magnetometer at a lower rate (rows with empty mag fields
become NaN rows of ``Recording.mag``); extra columns (``temp_c``, ``status``, kept in
``Recording.extra``); a last line cut short (dropped and recorded).

Faults either stop ingest with an :class:`~omotion.errors.IngestError` that says what was expected,
what was found and where (``file:line``), or are repaired/skipped and recorded as a
:class:`~omotion.records.QCFinding` with the 1-based line numbers of the file:

====================  =========================================================  ============
kind                  what happens                                               strict
====================  =========================================================  ============
wrong_field_count     row skipped (most rows: an error, never re-aligned)        error
non_numeric           row skipped (time/acc/gyr), or its mag set NaN             error
nan_value             NaN/inf text or overflow: row skipped, or its mag set NaN  error
missing_value         empty time/acc/gyr field: row skipped                      error
partial_mag           one or two mag fields empty: the row's mag set NaN         error
duplicate_time        row with a time equal to an earlier one skipped            error
backwards_time        row with a time before an earlier one skipped              error
time_jump             lone row with a time later than the rows after it skipped  error
truncated_line        last line with too few fields, or without a line end and   error
                      its last field's decimals cut, dropped
comment_line          ``#`` line among the data rows skipped                     error
blank_line            blank line among the data rows skipped                     finding only
gap                   time step > 1.5 sample periods (kept, reported)            finding only
saturation            |value| at the profile's range limit, or an axis flat at   finding only
                      its extreme below it (clipped: :mod:`~.clipping`) (kept,
                      reported)
rate_mismatch         measured rate off the nominal rate by > warn fraction      finding only
time_wrap             the µs counter wrapped at 2**32 (unwrapped)                finding only
mag_lower_rate        magnetometer sampled at a lower rate than acc/gyro         finding only
rate_change           the local rate (median of 50-sample blocks) departs from   finding only
                      the file's median rate by > ``rate_error_fraction``
no_magnetometer       no mag columns                                             finding only
extra_column          a column the profile does not know, kept                   finding only
extra_ignored         an extra column that is not numeric, ignored               finding only
no_start_time         no start_time: times count from the UNIX epoch             finding only
start_time_no_offset  start_time without a UTC offset, taken as UTC              finding only
encoding              not UTF-8, decoded as Windows-1254                         finding only
====================  =========================================================  ============

Always errors: a missing, empty or binary file; no column header row; a missing required column
(time, acc, gyr; a partial set of mag columns); unknown units or ``lsb`` without its scale; a header
that contradicts an explicit option; a header value that is not understood (sample_rate_hz,
start_time, omotion_format); a ``timestamp_us`` value that is not a 32-bit counter; fewer than two
valid samples; more skipped rows than ``max(10, profile.max_bad_row_fraction · rows)`` (when most of
them have the wrong number of fields, the error says so: rows with one field inserted or missing are
never re-aligned to the header); a measured rate off the header's (or option's) nominal rate by more
than ``profile.rate_error_fraction``; an accelerometer at 0 in every sample (no gravity: the sensor
did not record); a start time outside int64 nanoseconds (1677-2262); a line longer than
:data:`MAX_LINE_BYTES` (refused before any parsing, with its line number).

Every data row is held to the column header row's field count, whatever the parser: pandas' C
parser pads a short row with NaN (caught by the checks below) and, when the *first* row has more
fields than the header, would keep the first ``ncols`` fields with only a ``ParserWarning``; such a
warning sends the file to the slow path, where the row is a ``wrong_field_count``.

Speed: a vectorised fast path handles every clean variant: the reader's own parser
(:mod:`.raw_numbers`, numba, bit-equal to pandas' C parser where it accepts the text) on each block,
one block ahead on a thread, and pandas' C parser only where it declines; then validation on arrays;
the only whole-text scans are the sha256 (in a thread) and, when mag/extra fields are empty, one
delimiter count. When pandas refuses the text or the arrays show a problem (NaN in time/acc/gyr, a
delimiter count off), the slow path runs: a strict regular expression accepts the good lines, which
are then parsed together the fast path's way, and only the other lines are classified field by field
(:class:`_LineClassifier`). ``_parse_slow(..., reference=True)`` classifies every line in pure
Python: the reference the tests hold both paths to.

Limits: ingest fails when more than ``max(10, profile.max_bad_row_fraction · rows)`` rows (1 % by
default) would be skipped: beyond that the file is more likely misread (wrong delimiter, units,
profile) than damaged, and a silent repair would hide it. Line numbers are kept for the first
:data:`MAX_LINES_PER_FINDING` occurrences of each kind; ``count`` is always the full number.

Modules: this one is the reader (:func:`read_raw`) and its documentation; :mod:`.raw_findings` holds
the limits, the finding kinds and the findings collector, :mod:`.raw_header` the file, header, column
and unit handling, :mod:`.raw_parse` the fast and slow parsing of the data rows, :mod:`.raw_assemble`
the checks that turn the parsed rows into a :class:`~omotion.records.Recording` (block by block or
whole), :mod:`.raw_session` the export streamed into its session MCAP (what ``omotion ingest`` does).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import IngestError
from ..records import FindingKind, Recording
from .profiles import DeviceProfile, load_profile, with_overrides
from .raw_assemble import (  # noqa: F401 - the reader's names, importable from here as before
    _assemble,
    _columns_finite,
)
from .raw_findings import (  # noqa: F401 - the reader's names, importable from here as before
    HEADER_OPTIONS,
    MAX_LINE_BYTES,
    MAX_LINES_PER_FINDING,
    ROW_REMOVED_KINDS,
    ROW_REPAIRED_KINDS,
    _Findings,
)
from .raw_header import (  # noqa: F401 - the reader's names, importable from here as before
    _count_byte,
    _merge,
    _parse_header,
    _resolve_columns,
    _rstrip_ws,
    _unit_factors,
    read_header,
)
from .raw_parse import (  # noqa: F401 - the reader's names, importable from here as before
    _LineClassifier,
    _parse_fast,
    _parse_pandas,
    _parse_slow,
)
from .raw_stream import NEWLINE, RawFile

__all__ = ["read_raw", "HEADER_OPTIONS", "MAX_LINES_PER_FINDING", "MAX_LINE_BYTES"]

# --------------------------------------------------------------------------------------------------
# the reader
# --------------------------------------------------------------------------------------------------


def read_raw(
    path: str | os.PathLike[str],
    profile: str | os.PathLike[str] | DeviceProfile | None = None,
    *,
    strict: bool = False,
    **overrides: Any,
) -> Recording:
    """Read an O-Motion raw export (or another CSV export described by ``profile``) into a Recording.

    Parameters
    ----------
    path
        The raw text file. It is opened read-only and never modified.
    profile
        Device profile name, TOML path or :class:`DeviceProfile`; default ``o-motion``.
    strict
        Turn every repaired or skipped row (see the module docstring's table) into an
        :class:`IngestError`.
    **overrides
        Explicit options. Keys of :data:`HEADER_OPTIONS` (``acc_unit``, ``gyr_unit``, ``mag_unit``,
        the ``*_lsb_per_*`` scales, ``sample_rate_hz``, ``start_time``, ``session``, ...) must agree
        with the file's header where it has them; any :class:`DeviceProfile` field (``acc_range_g``,
        ``max_bad_row_fraction``, ...) replaces the profile's value. ``None`` values are ignored.
        Unknown keys are an error.

    Returns
    -------
    Recording
        ``time_ns`` (N,) int64 UTC epoch ns (``start_time_ns + t``), ``acc`` (N, 3) m/s², ``gyr``
        (N, 3) rad/s, ``mag`` (N, 3) µT with NaN rows where the magnetometer had no sample (or None
        without mag columns), sensor frame; ``extra`` the other numeric columns; ``qc`` every finding.

    Raises
    ------
    IngestError
        The file cannot be read as an export; the message says what was expected, what was found and
        where (``file:line``).
    ConfigError
        Unknown option keys or an invalid profile.
    """
    path, name, options, prof = _options(path, profile, overrides)
    findings = _Findings(name)

    with RawFile(path, name) as raw:
        head = raw.head()
        hdr, layout, factors, units = read_header(head, name, findings, prof, options)
        header_kinds = list(findings.kinds)
        table, lines, bad_extra, rows_read = _parse_body(raw, head, hdr, layout, prof, findings, name)
        sha = raw.hexdigest()
    _truncated_after_header(findings, header_kinds)
    colnames = hdr.raw_columns
    rec = _assemble(
        table,
        lines,
        layout,
        hdr,
        prof,
        options,
        factors,
        units,
        findings,
        strict=strict,
        name=name,
        path=path,
        rows_read=rows_read,
        bad_extra=bad_extra,
        colnames=colnames,
    )
    info = dataclasses.replace(rec.info, source_sha256=sha)
    return dataclasses.replace(rec, info=info)


def _options(
    path: str | os.PathLike[str], profile: Any, overrides: dict[str, Any]
) -> tuple[Path, str, dict[str, Any], DeviceProfile]:
    """(path, file name, the options given, the profile with its overrides)."""
    path = Path(path)
    options = {k: v for k, v in overrides.items() if v is not None}
    prof = load_profile(profile)
    profile_fields = {k: v for k, v in options.items() if k not in HEADER_OPTIONS}
    if profile_fields:
        prof = with_overrides(prof, **profile_fields)  # raises ConfigError on unknown keys
    return path, path.name, options, prof


def _truncated_after_header(findings: _Findings, header_kinds: list[str]) -> None:
    """Put a ``truncated_line`` finding where the whole-file reader put it: after the header's
    findings, before the rows'.
    """
    if FindingKind.TRUNCATED_LINE in findings.kinds:
        kinds = findings.kinds
        order = [*header_kinds, FindingKind.TRUNCATED_LINE]
        findings.kinds = {k: kinds[k] for k in order} | {k: v for k, v in kinds.items() if k not in order}


@dataclasses.dataclass
class _Body:
    """What the parse of the body knows so far: rows read, the extra columns found not numeric."""

    rows_read: int = 0
    classifier: _LineClassifier | None = None

    @property
    def bad_extra(self) -> set[int]:
        return self.classifier.bad_extra if self.classifier else set()


def _parse_body(
    raw: RawFile,
    head: bytes,
    hdr: Any,
    layout: Any,
    prof: DeviceProfile,
    findings: _Findings,
    name: str,
) -> tuple[np.ndarray, np.ndarray, set[int], int]:
    """Parse the data rows: (table (N, ncols) float64, file lines (N,), the extra columns found not
    numeric, rows read), the blocks of :func:`_parse_blocks` in one table.
    """
    body = _Body()
    out = None
    for table, lines, size in _parse_blocks(raw, head, hdr, layout, prof, findings, name, body):
        if out is None:
            out = _Rows(table.shape[1], raw.size - hdr.body_offset)
        out.put(table, lines, size)
    if out is None:
        return np.empty((0, len(hdr.columns))), np.empty(0, dtype=np.int64), body.bad_extra, body.rows_read
    table, lines = out.result()
    return table, lines, body.bad_extra, body.rows_read


def _parse_blocks(
    raw: RawFile,
    head: bytes,
    hdr: Any,
    layout: Any,
    prof: DeviceProfile,
    findings: _Findings,
    name: str,
    body: _Body,
) -> Iterator[tuple[np.ndarray, np.ndarray, int]]:
    """Parse the data rows block by block: (table (k, ncols) float64, file lines (k,), the block's bytes)
    of each block; ``body`` holds the rows read and the extra columns found not numeric so far. Each
    block takes the fast path when pandas' C parser and the checks below accept it, else the slow
    path; both give a block the rows the whole-file parse gives it, so the result does not depend on
    where the blocks end (tests/ingest/test_raw_blocks.py).
    """
    ncols = len(hdr.columns)
    delim = hdr.delimiter
    dbyte = delim.encode()
    off = hdr.body_offset
    first_line = hdr.header_line + 1
    # the tail, read before the pass: trailing blank lines are normal; a last line with too few fields
    # was cut short (recording stopped) and is dropped
    end = raw.rstrip(off, raw.size)
    if end <= off:
        raise IngestError(
            "no data rows",
            where=f"{name}:{hdr.header_line}",
            expected="sample rows after the column header row",
            found="none",
        )
    keep_end, truncated = end, 0
    last_start = raw.line_start(off, end)
    if last_start is not None:
        last = raw.pread(last_start, end)
        last_fields = last.count(dbyte) + 1
        if last_fields < ncols or (
            last_fields == ncols and _cut_in_last_field(raw, off, last_start, end, last, dbyte)
        ):
            truncated = 1
            keep_end = raw.rstrip(off, last_start)
            if keep_end <= off:
                raise IngestError(
                    "no complete data rows",
                    where=f"{name}:{first_line}",
                    expected="at least two complete sample rows",
                    found="only a truncated line",
                )
    # decimal comma: with ";" or tab, when commas outnumber points in the first 64 kB of data (a stray
    # comma in a point-decimal file is then one bad field, not a reason to misread every number)
    sample = raw.pread(off, min(keep_end, off + 65536))
    decimal_comma = delim != "," and sample.count(b",") > sample.count(b".")
    other_sep = b"." if decimal_comma else b","
    core_idx = [layout.time_index, *layout.acc, *layout.gyr]
    classifier = None
    n_lines = None
    body.rows_read = truncated
    block, line = b"", first_line
    for block, line, at, own in _parsed_ahead(raw.blocks(head[off:], off, first_line, keep_end), ncols, delim,
                                              decimal_comma, other_sep):  # fmt: skip
        # fast path: the own parser's table (parsed on a thread, one block ahead), else pandas' C
        # parser on the block; it raises on a field that is not a number and on a row with too many
        # fields. Blank lines and rows with too few fields give NaN: NaN in time/acc/gyr sends the
        # block to the slow path, and NaN in the last column needs the delimiter total to be exactly
        # rows × (ncols - 1). With ";" or tab, the other decimal separator anywhere means some field
        # is misformatted.
        table = own
        if table is None and (delim == "," or block.find(other_sep) < 0):
            table = _parse_pandas(block, ncols, delim, decimal_comma)
        if table is not None:
            if not _columns_finite(table, core_idx) and np.isnan(table[:, core_idx]).any():
                table = None  # a blank line, an empty field or too few fields: classify line by line
            elif (
                not _columns_finite(table, [ncols - 1])
                and np.isnan(table[:, ncols - 1]).any()
                and _count_byte(block, dbyte, 0, len(block)) != len(table) * (ncols - 1)
            ):
                # a row with too few fields has NaN in the last column; when that column has empty
                # fields anyway (a lower-rate mag last), only the delimiter total can tell them apart
                table = None
        if table is not None:
            body.rows_read += len(table)
            yield table, line + np.arange(len(table), dtype=np.int64), len(block)
            continue
        if n_lines is None:  # the whole body's line count, for the bad-row limit (bad files only)
            n_lines = (line - first_line) + raw.count_lines(at, keep_end) + 1
        if classifier is None:
            classifier = _LineClassifier(ncols, delim, decimal_comma, layout, hdr.raw_columns, findings)
            body.classifier = classifier
        slow = _parse_slow(
            block,
            line,
            ncols,
            delim,
            decimal_comma,
            layout,
            hdr.raw_columns,
            findings,
            max_bad_fraction=prof.max_bad_row_fraction,
            header_line=hdr.header_line,
            classifier=classifier,
            n_lines=n_lines,
        )
        body.rows_read += slow.rows_read
        yield slow.table, slow.lines, len(block)
    if truncated:
        findings.add(
            FindingKind.TRUNCATED_LINE,
            "warning",
            "last line cut short (recording stopped): dropped",
            # newlines before it: the body's (up to its last block's end) and the blank lines after that
            [line + _count_byte(block, b"\n", 0, len(block)) + raw.count_lines(keep_end, last_start)],
            example=(
                f"expected {ncols} fields, found {last_fields}"
                if last_fields < ncols
                else "no line end, and its last field has fewer decimals than the row before's: "
                f"{last.rsplit(dbyte, 1)[-1].strip().decode('ascii', 'replace')[:40]!r}"
            ),
        )


def _parsed_ahead(
    blocks: Iterator[tuple[bytes, int, int]], ncols: int, delim: str, decimal_comma: bool, other_sep: bytes
) -> Iterator[tuple[bytes, int, int, np.ndarray | None]]:
    """``blocks`` with each block's table by the own parser (None where it declines, or where the
    other decimal separator is in the block), parsed on a thread one block ahead: while the caller
    checks block k, the thread parses block k+1 (the kernel releases the GIL).

    Reading block k+1 ahead can fail (a NUL byte, a line too long): that error is raised where the
    caller would have read it, after block k is handed over, so errors come in the file's order.
    """
    from concurrent.futures import ThreadPoolExecutor

    from .raw_numbers import parse_numbers  # numba: imported when a body is parsed, not with the package

    def parse(block: bytes) -> np.ndarray | None:
        if delim != "," and block.find(other_sep) >= 0:
            return None
        return parse_numbers(block, ncols, delim, decimal_comma)

    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="omotion-parse")
    try:
        pending = None
        while True:
            try:
                nxt = next(blocks, None)
            except Exception as exc:  # noqa: BLE001 - raised below, after the block before it
                nxt, error = None, exc
            else:
                error = None
            ahead = None if nxt is None else (nxt, pool.submit(parse, nxt[0]))
            if pending is not None:
                (block, line, at), fut = pending
                yield block, line, at, fut.result()
            if error is not None:
                raise error
            if ahead is None:
                return
            pending = ahead
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _fraction_digits(field: bytes) -> int:
    """Characters after the decimal point or comma of a number's text (0 without one)."""
    sep = max(field.rfind(b"."), field.rfind(b","))
    return len(field) - sep - 1 if sep >= 0 else 0


def _cut_in_last_field(raw: Any, off: int, last_start: int, end: int, last: bytes, dbyte: bytes) -> bool:
    """Whether a last line with every field was cut inside its last field: no line end after it
    (the file stops there: a recording or a copy stopped while the line was written) and that field has
    fewer digits after its decimal point than the row before has in the same column. Exports write
    a fixed number of decimals (``%.6f``), so ``-31.198765`` cut to ``-31`` or ``-31.19`` keeps every
    field but not its digits — read as a number it would be a wrong value, not a missing one. Only the
    last field can be cut while the field count stays whole. A file without a final line end whose
    numbers have free decimals may lose its last row to this (one sample, said in the finding).
    """
    if NEWLINE in raw.pread(end, raw.size):
        return False
    prev_end = raw.rstrip(off, last_start)
    prev_start = raw.line_start(off, prev_end) if prev_end > off else None
    if prev_start is None:
        return False
    prev = raw.pread(prev_start, prev_end)
    if prev.count(dbyte) != last.count(dbyte):
        return False
    mine = last.rsplit(dbyte, 1)[-1].strip()
    theirs = prev.rsplit(dbyte, 1)[-1].strip()
    return _fraction_digits(mine) < _fraction_digits(theirs) or (not mine and bool(theirs))


class _Rows:
    """The table of the whole body, filled block by block in place (no list of block tables and final
    concatenation, which held the table twice). Sized from the first block's bytes per row with 10 %
    to spare; rows never written are never touched, so they cost address space, not memory. A later
    block of shorter rows that overflows it grows it by half (a copy, rare).
    """

    def __init__(self, ncols: int, body_bytes: int) -> None:
        self.ncols, self.body_bytes = ncols, body_bytes
        self.table = np.empty((0, ncols))
        self.lines = np.empty(0, dtype=np.int64)
        self.n = 0

    def put(self, table: np.ndarray, lines: np.ndarray, block_bytes: int) -> None:
        k = len(table)
        if self.n + k > len(self.table):
            per_row = block_bytes / max(k, 1)
            want = int(self.body_bytes / max(per_row, 1.0) * 1.1) + 1024
            cap = max(want, self.n + k, int(1.5 * len(self.table)))
            grown = np.empty((cap, self.ncols))
            grown[: self.n] = self.table[: self.n]
            grown_lines = np.empty(cap, dtype=np.int64)
            grown_lines[: self.n] = self.lines[: self.n]
            self.table, self.lines = grown, grown_lines
        self.table[self.n : self.n + k] = table
        self.lines[self.n : self.n + k] = lines
        self.n += k

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        return self.table[: self.n], self.lines[: self.n]
