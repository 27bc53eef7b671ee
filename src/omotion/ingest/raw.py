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
truncated_line        last line with too few fields dropped                      error
comment_line          ``#`` line among the data rows skipped                     error
blank_line            blank line among the data rows skipped                     finding only
gap                   time step > 1.5 sample periods (kept, reported)            finding only
saturation            |value| at the profile's range limit (kept, reported)      finding only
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

Speed: a vectorised fast path handles every clean variant: pandas' C parser on the whole body (read
through a memoryview, no copy), then validation on arrays; the only whole-text scans are the sha256
(in a thread) and, when mag/extra fields are empty, one delimiter count. When pandas refuses the text
or the arrays show a problem (NaN in time/acc/gyr, a delimiter count off), the slow path runs: a strict
regular expression accepts the good lines, which pandas then parses together, and only the other
lines are classified field by field (:class:`_LineClassifier`). ``_parse_slow(..., reference=True)``
classifies every line in pure Python: the reference the tests hold both paths to.

Limits: ingest fails when more than ``max(10, profile.max_bad_row_fraction · rows)`` rows (1 % by
default) would be skipped: beyond that the file is more likely misread (wrong delimiter, units,
profile) than damaged, and a silent repair would hide it. Line numbers are kept for the first
:data:`MAX_LINES_PER_FINDING` occurrences of each kind; ``count`` is always the full number.
"""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import os
import re
import threading
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..conventions import DEG, NS_PER_S, STANDARD_GRAVITY
from ..errors import ConfigError, IngestError
from ..records import QCFinding, QCReport, Recording, SessionInfo
from .profiles import LSB_KEYS, DeviceProfile, load_profile, unit_factor, with_overrides
from .rawwrite import _COUNTER_MOD, OMOTION_FORMAT_VERSION, parse_iso8601_ns

__all__ = ["read_raw", "HEADER_OPTIONS", "MAX_LINES_PER_FINDING", "MAX_LINE_BYTES"]

#: Options of :func:`read_raw` that correspond to header keys: given explicitly, they must agree with
#: the file's header (else :class:`IngestError`).
HEADER_OPTIONS = (
    "acc_unit",
    "gyr_unit",
    "mag_unit",
    "acc_lsb_per_g",
    "gyr_lsb_per_dps",
    "mag_lsb_per_ut",
    "sample_rate_hz",
    "start_time",
    "session",
    "subject",
    "activity",
    "device",
    "serial",
    "firmware",
)
#: Line numbers kept per finding (``count`` holds the full number).
MAX_LINES_PER_FINDING = 100
#: Longest line accepted, in bytes (1 MiB): a data row of the export is ~70-100 bytes and a header
#: line a few hundred, so 1 MiB is >10,000 times either (a CSV of up to ~30,000 numeric columns still
#: fits). A longer line is not an export (a binary file, a file without newlines); it is refused
#: before any parsing, in a scan of ~size/1 MiB ``rfind`` calls (docs/decisions.md).
MAX_LINE_BYTES = 1 << 20
#: Blocks of this many time steps whose median step gives the local rate (``rate_change``).
RATE_BLOCK = 50
#: Always allow this many skipped rows, whatever the fraction.
MIN_BAD_ROWS_ALLOWED = 10
#: A time step longer than this many median periods is a gap.
GAP_PERIODS = 1.5
NEWLINE = b"\n"
_INT64_MIN, _INT64_MAX = int(np.iinfo(np.int64).min), int(np.iinfo(np.int64).max)
_NUMBER_RE = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_NAN_WORDS = {"nan", "+nan", "-nan", "inf", "+inf", "-inf", "infinity", "+infinity", "-infinity", "na", "n/a"}
_META_RE = re.compile(r"^#\s*([A-Za-z_][\w\-]*)\s*:\s*(.*?)\s*$")
_RANGE_BASE = {
    "acc": ("acc_range_g", STANDARD_GRAVITY, "g"),
    "gyr": ("gyr_range_dps", DEG, "°/s"),
    "mag": ("mag_range_ut", 1.0, "µT"),
}
# kinds that remove a row (count towards the bad-row limit)
_SKIP_KINDS = {
    "time_jump",
    "wrong_field_count",
    "non_numeric",
    "nan_value",
    "missing_value",
    "duplicate_time",
    "backwards_time",
    "comment_line",
}
# kinds whose occurrence strict mode turns into an error (a row was repaired or skipped)
_REPAIR_KINDS = _SKIP_KINDS | {"partial_mag", "truncated_line"}
#: Every finding kind whose row is not in the recording (the skip kinds and a cut-short last line);
#: reports use it to count and shade the removed rows.
ROW_REMOVED_KINDS = frozenset(_SKIP_KINDS | {"truncated_line"})
#: Finding kinds whose row was kept with a repair.
ROW_REPAIRED_KINDS = frozenset({"partial_mag", "time_wrap"})


# --------------------------------------------------------------------------------------------------
# findings
# --------------------------------------------------------------------------------------------------


@dataclass
class _Kind:
    severity: str
    what: str
    lines: list[int] = field(default_factory=list)
    count: int = 0
    example: str = ""
    first_line: int | None = None
    sample_range: tuple[int, int] | None = None


class _Findings:
    """Collects findings grouped by kind, with capped line lists and the first example of each."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.kinds: dict[str, _Kind] = {}

    def add(
        self,
        kind: str,
        severity: str,
        what: str,
        lines: Any = (),
        *,
        count: int | None = None,
        example: str = "",
        sample_range: tuple[int, int] | None = None,
    ) -> None:
        lines = [int(x) for x in np.asarray(lines, dtype=np.int64).ravel()[:MAX_LINES_PER_FINDING]]
        k = self.kinds.get(kind)
        if k is None:
            k = self.kinds[kind] = _Kind(
                severity,
                what,
                example=example,
                first_line=lines[0] if lines else None,
                sample_range=sample_range,
            )
        n = count if count is not None else max(len(lines), 1)
        k.count += n
        room = MAX_LINES_PER_FINDING - len(k.lines)
        if room > 0:
            k.lines.extend(lines[:room])
        if k.first_line is None and lines:
            k.first_line = lines[0]
        if not k.example and example:
            k.example = example

    def message(self, kind: str) -> str:
        k = self.kinds[kind]
        msg = f"{k.what} (count: {k.count})" if k.count > 1 and k.lines else k.what
        if k.lines:
            shown = ", ".join(str(x) for x in sorted(k.lines)[:5])
            more = ", ..." if k.count > 5 and len(k.lines) > 5 else ""
            msg += f"; line{'s' if len(k.lines) > 1 else ''} {shown}{more}"
        if k.example:
            msg += f"; {k.example}"
        return msg

    def where(self, kind: str) -> str:
        k = self.kinds[kind]
        return f"{self.name}:{k.first_line}" if k.first_line else self.name

    def build(self) -> tuple[QCFinding, ...]:
        out = []
        for kind, k in self.kinds.items():
            out.append(
                QCFinding(
                    kind=kind,
                    severity=k.severity,
                    message=self.message(kind),
                    count=k.count,
                    lines=tuple(sorted(k.lines)),
                    sample_range=k.sample_range,
                )
            )
        return tuple(out)


# --------------------------------------------------------------------------------------------------
# file, header, columns
# --------------------------------------------------------------------------------------------------


@dataclass
class _Header:
    meta: dict[str, str]
    meta_lines: dict[str, int]
    columns: list[str]  # lower-cased, stripped
    raw_columns: list[str]
    header_line: int  # 1-based line number of the column header row
    delimiter: str
    body_offset: int  # byte offset of the first data line


def _read_bytes(path: Path, name: str) -> bytes:
    try:
        path.stat()
    except FileNotFoundError:
        dangling = path.is_symlink()
        raise IngestError(
            "raw file not found" + (" (a symbolic link to a missing file)" if dangling else ""),
            where=str(path),
            expected="an existing O-Motion export",
        ) from None
    except OSError as exc:  # a symbolic link loop (ELOOP), a name too long, a permission on a folder
        raise IngestError(
            f"cannot open the raw file: {exc.strerror}",
            where=str(path),
            expected="a readable O-Motion export",
            found=errno.errorcode.get(exc.errno or 0, str(exc.errno)),
        ) from None
    if not path.is_file():
        raise IngestError(
            "not a regular file",
            where=str(path),
            expected="an O-Motion text export",
            found="a directory or special file",
        )
    with open(path, "rb") as fh:  # read-only: the raw file is never modified
        data = fh.read()
    if re.fullmatch(rb"\s*", data[:65536]) and re.fullmatch(rb"\s*", data):
        raise IngestError(
            "empty file",
            where=name,
            expected="an O-Motion text export with a column header row",
            found=f"{len(data)} bytes{' of whitespace' if data else ''}",
        )
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise IngestError(
            "UTF-16 text (as Excel's 'Unicode text' saves it)",
            where=name,
            expected="UTF-8 text: save the export again as UTF-8 or CSV",
            found="a UTF-16 byte order mark",
        )
    nul = data.find(b"\x00")
    if nul >= 0:
        line = data.count(b"\n", 0, nul) + 1
        raise IngestError(
            "binary file",
            where=f"{name}:{line}",
            expected="a text export (UTF-8)",
            found=f"a NUL byte at byte offset {nul}",
        )
    long_at = _long_line(data, MAX_LINE_BYTES)
    if long_at >= 0:
        nxt = data.find(b"\n", long_at)
        length = (len(data) if nxt < 0 else nxt) - long_at
        raise IngestError(
            "line too long",
            where=f"{name}:{_count_byte(data, NEWLINE, 0, long_at) + 1}",
            expected=f"lines of at most {MAX_LINE_BYTES:,} bytes (an export row is ~100 bytes)",
            found=f"{length:,} bytes" + (" without a newline" if nxt < 0 else ""),
        )
    return data


def _long_line(data: bytes, limit: int) -> int:
    """Byte offset of the first line longer than ``limit`` bytes (excluding its newline), or -1.

    From each newline it jumps to the last newline within the next ``limit + 1`` bytes: none there
    means the line that starts after it is too long. About ``len(data) / limit`` ``rfind`` calls, no
    copy.
    """
    n = len(data)
    p = -1  # the newline before the current line (-1: start of file)
    while n - (p + 1) > limit:
        q = data.rfind(b"\n", p + 1, p + 2 + limit)
        if q < 0:
            return p + 1
        p = q
    return -1


def _decode(raw: bytes, findings: _Findings, line: int) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        if "encoding" not in findings.kinds:
            findings.add(
                "encoding", "warning", "header is not valid UTF-8: decoded as Windows-1254 (Turkish)", [line]
            )
        return raw.decode("cp1254", errors="replace")


def _parse_header(data: bytes, start: int, name: str, findings: _Findings) -> _Header:
    meta: dict[str, str] = {}
    meta_lines: dict[str, int] = {}
    pos, line = start, 0
    n = len(data)
    while pos < n:
        end = data.find(b"\n", pos)
        end = n if end < 0 else end
        raw = data[pos:end].rstrip(b"\r")
        line += 1
        nxt = end + 1
        full = _decode(raw, findings, line).strip(" \r\n")  # keep tabs: trailing ones are empty columns
        text = full.strip()
        if not text:
            pos = nxt
            continue
        if text.startswith("#"):
            m = _META_RE.match(text)
            if m:
                key, value = m.group(1).lower(), m.group(2)
                if key in meta and meta[key] != value:
                    raise IngestError(
                        f"header key {key!r} given twice with different values",
                        where=f"{name}:{line}",
                        expected=f"{meta[key]!r} (line {meta_lines[key]})",
                        found=repr(value),
                    )
                meta.setdefault(key, value)
                meta_lines.setdefault(key, line)
            pos = nxt
            continue
        # the column header row
        counts = {d: text.count(d) for d in (",", ";", "\t")}
        delim = max(counts, key=lambda d: counts[d])
        if counts[delim] == 0:
            raise IngestError(
                "no delimited column header row",
                where=f"{name}:{line}",
                expected="a row like 'time_ms,acc_x,acc_y,...' delimited by ',', ';' or tab",
                found=repr(text[:80]),
            )
        raw_cols = [c.strip().strip('"').strip("'").strip() for c in full.split(delim)]
        if _NUMBER_RE.fullmatch(raw_cols[0].replace(",", ".")):
            raise IngestError(
                "no column header row",
                where=f"{name}:{line}",
                expected="a row of column names (time_ms,acc_x,...) before the data",
                found=f"a data row {text[:60]!r}",
            )
        cols = [c.lower() for c in raw_cols]
        dup = sorted({c for c in cols if cols.count(c) > 1})
        if dup:
            raise IngestError(
                "duplicate column names",
                where=f"{name}:{line}",
                expected="unique column names",
                found=", ".join(dup),
            )
        return _Header(meta, meta_lines, cols, raw_cols, line, delim, min(nxt, n))
    raise IngestError(
        "no column header row",
        where=f"{name}:{line}",
        expected="a row of column names (time_ms,acc_x,...) after the '#' header",
        found="end of file",
    )


@dataclass
class _Layout:
    time_index: int
    time_name: str
    time_kind: str
    acc: list[int]
    gyr: list[int]
    mag: list[int] | None
    extras: dict[str, int]  # name -> column index
    unknown_extras: list[str]


def _resolve_columns(hdr: _Header, profile: DeviceProfile, name: str) -> _Layout:
    cols = hdr.columns
    where = f"{name}:{hdr.header_line}"
    found = ",".join(hdr.raw_columns)
    time = next(((c.lower(), k) for c, k in profile.time_columns if c.lower() in cols), None)
    if time is None:
        raise IngestError(
            "missing time column",
            where=where,
            expected="one of " + ", ".join(c for c, _ in profile.time_columns),
            found=found,
        )

    def group(sensor: str, required: bool) -> list[int] | None:
        names = [c.lower() for c in getattr(profile, f"{sensor}_columns")]
        present = [c for c in names if c in cols]
        if not present and not required:
            return None
        if len(present) != 3:
            missing = [c for c in names if c not in cols]
            raise IngestError(
                f"missing {sensor} column{'s' if len(missing) > 1 else ''} " + ", ".join(missing),
                where=where,
                expected="columns " + ",".join(names),
                found=found,
            )
        return [cols.index(c) for c in names]

    acc = group("acc", True)
    gyr = group("gyr", True)
    mag = group("mag", profile.mag_required)
    used = {cols.index(time[0]), *acc, *gyr, *(mag or [])}
    known = {c.lower() for c in profile.extra_columns}
    other_time = {c.lower() for c, _ in profile.time_columns}
    extras = {}
    unknown = []
    for i, c in enumerate(cols):
        if i in used or not c:
            continue
        extras[hdr.raw_columns[i]] = i
        if c not in known and c not in other_time:
            unknown.append(hdr.raw_columns[i])
    assert acc is not None and gyr is not None
    return _Layout(cols.index(time[0]), time[0], time[1], acc, gyr, mag, extras, unknown)


# --------------------------------------------------------------------------------------------------
# options, units
# --------------------------------------------------------------------------------------------------


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, int | float) or isinstance(b, int | float):
        try:
            fa, fb = float(a), float(b)
        except (TypeError, ValueError):
            return False
        return abs(fa - fb) <= 1e-9 * max(abs(fa), abs(fb))
    return str(a).strip().lower() == str(b).strip().lower()


def _same_value(key: str, a: Any, b: Any) -> bool:
    """Whether an option and a header value say the same (units by their factor, times by instant)."""
    if _same(a, b):
        return True
    try:
        if key.endswith("_unit"):
            sensor = key.split("_")[0]
            return unit_factor(sensor, str(a), 1.0) == unit_factor(sensor, str(b), 1.0)
        if key == "start_time":
            return parse_iso8601_ns(str(a)) == parse_iso8601_ns(str(b))
    except (ConfigError, ValueError):
        return False
    return False


def _merge(key: str, hdr: _Header, options: dict[str, Any], name: str) -> tuple[Any, str]:
    """Value of ``key`` from an explicit option or the header (option and header must agree)."""
    opt = options.get(key)
    h = hdr.meta.get(key)
    if h is not None and h == "":
        h = None
    if opt is not None and h is not None and not _same_value(key, opt, h):
        raise IngestError(
            f"the header contradicts the option {key}",
            where=f"{name}:{hdr.meta_lines[key]}",
            expected=f"{key}: {opt} (given as an option)",
            found=f"{key}: {h} in the header",
        )
    if opt is not None:
        return opt, "option"
    if h is not None:
        return h, "header"
    return None, ""


def _float_meta(key: str, value: Any, hdr: _Header, name: str) -> float:
    try:
        v = float(str(value).replace(",", "."))
    except ValueError:
        v = float("nan")
    if not (np.isfinite(v) and v > 0):
        where = f"{name}:{hdr.meta_lines[key]}" if key in hdr.meta_lines else name
        raise IngestError(f"invalid {key}", where=where, expected="a positive number", found=repr(value))
    return v


def _unit_factors(
    hdr: _Header, profile: DeviceProfile, options: dict[str, Any], name: str, sensors: tuple[str, ...]
) -> tuple[dict[str, float], dict[str, str]]:
    factors, units = {}, {}
    for s in sensors:
        key = f"{s}_unit"
        unit, src = _merge(key, hdr, options, name)
        if unit is None:
            unit, src = getattr(profile, key), "profile"
        where = f"{name}:{hdr.meta_lines[key]}" if src == "header" else name
        if unit is None:
            raise IngestError(
                f"no {key}",
                where=name,
                expected=f"'# {key}: ...' in the header, the profile or an option",
                found="none of them",
            )
        lsb_key = LSB_KEYS[s]
        lsb, lsb_src = _merge(lsb_key, hdr, options, name)
        if lsb is None:
            lsb = getattr(profile, lsb_key)
        elif lsb_src == "header":
            lsb = _float_meta(lsb_key, lsb, hdr, name)
        try:
            factors[s] = unit_factor(s, str(unit), None if lsb is None else float(lsb), where=where)
        except ConfigError as exc:
            raise IngestError(str(exc).removeprefix(f"{where}: "), where=where) from exc
        units[s] = str(unit)
    return factors, units


# --------------------------------------------------------------------------------------------------
# parsing: line scan, fast path, slow reference path
# --------------------------------------------------------------------------------------------------


class _ViewReader:
    """A read-only file object over a memoryview: lets pandas parse part of the file without a copy."""

    def __init__(self, view: memoryview) -> None:
        self._view = view
        self._pos = 0

    def read(self, size: int = -1) -> bytes:
        end = len(self._view) if size is None or size < 0 else min(len(self._view), self._pos + size)
        out = self._view[self._pos : end].tobytes()
        self._pos = end
        return out

    def __iter__(self):  # pandas checks for a file-like object by read/__iter__
        return iter(lambda: self.read(1 << 18), b"")


def _parse_fast(body: bytes | memoryview, ncols: int, delim: str, decimal_comma: bool) -> np.ndarray | None:
    """The body as an (N, ncols) float64 table, one row per line (NaN for empty fields).

    None when pandas' C parser refuses the text (a field that is not a number, a row with too many
    fields): the slow path then locates and classifies the bad lines.
    """
    import pandas as pd

    try:
        with warnings.catch_warnings(record=True) as caught:
            # a first row with more fields than names is cut to ``ncols`` with only a warning: refuse it
            warnings.simplefilter("always", pd.errors.ParserWarning)
            df = pd.read_csv(
                _ViewReader(memoryview(body)),
                sep=delim,
                decimal="," if decimal_comma else ".",
                header=None,
                names=list(range(ncols)),
                dtype=np.float64,
                engine="c",
                skip_blank_lines=False,
                na_filter=True,
                keep_default_na=False,
                na_values=[""],
                index_col=False,
            )
    except (ValueError, pd.errors.ParserError):
        return None
    if any(issubclass(w.category, pd.errors.ParserWarning) for w in caught):
        return None
    if df.shape[1] != ncols:
        return None
    return df.to_numpy(dtype=np.float64)


@dataclass
class _Slow:
    table: np.ndarray
    lines: np.ndarray
    bad_extra: set[int]
    rows_read: int


def _line_regex(ncols: int, delim: str, decimal_comma: bool) -> re.Pattern[bytes]:
    """A line of ``ncols`` fields that are numbers or empty (what pandas parses without surprise)."""
    sep = rb"," if decimal_comma else rb"\."
    num = rb"[+-]?(?:\d+(?:" + sep + rb"\d*)?|" + sep + rb"\d+)(?:[eE][+-]?\d+)?"
    field = rb" *(?:" + num + rb")? *"
    return re.compile(field + (re.escape(delim.encode()) + field) * (ncols - 1) + rb"\r?")


class _LineClassifier:
    """Parses one data line field by field, in pure Python, recording what is wrong with it."""

    def __init__(
        self,
        ncols: int,
        delim: str,
        decimal_comma: bool,
        layout: _Layout,
        colnames: list[str],
        findings: _Findings,
    ) -> None:
        self.ncols, self.delim, self.decimal_comma = ncols, delim, decimal_comma
        self.core = {layout.time_index, *layout.acc, *layout.gyr}
        self.mag = set(layout.mag or [])
        self.colnames = colnames
        self.findings = findings
        self.bad_extra: set[int] = set()
        self.hint = "a number with a decimal comma" if decimal_comma else "a number"
        #: field count -> (rows with it, first line) of the rows with the wrong number of fields
        self.wrong_counts: Counter[int] = Counter()
        self.wrong_first: dict[int, int] = {}
        self.skipped = 0  # rows skipped so far

    def __call__(self, raw: bytes, ln: int) -> tuple[bool, list[float] | None]:
        """(whether the line is a row, its values or None when it is skipped)."""
        findings = self.findings
        nan = float("nan")
        s = raw.rstrip(b"\r").decode("utf-8", errors="replace")
        st = s.strip()
        if not st:
            findings.add("blank_line", "info", "blank line among the data rows skipped", [ln])
            return False, None
        if st.startswith("#"):
            findings.add(
                "comment_line",
                "warning",
                "'#' line among the data rows skipped",
                [ln],
                example=f"found {st[:40]!r}",
            )
            self.skipped += 1
            return True, None
        fields = s.split(self.delim)
        if len(fields) != self.ncols:
            self.wrong_counts[len(fields)] += 1
            self.wrong_first.setdefault(len(fields), ln)
            self.skipped += 1
            findings.add(
                "wrong_field_count",
                "warning",
                "rows with the wrong number of fields skipped",
                [ln],
                example=f"expected {self.ncols} fields, found {len(fields)} at line {ln}",
            )
            return True, None
        vals: list[float] = []
        drop_kind = drop_example = mag_bad = mag_example = ""
        dc = self.decimal_comma
        for j, f in enumerate(fields):
            t = f.strip()
            if not t:
                vals.append(nan)
                continue
            tt = t.replace(",", ".") if dc else t
            if (dc and "." in t) or (not dc and "," in t) or not _NUMBER_RE.fullmatch(tt):
                kind = "nan_value" if t.lower() in _NAN_WORDS else "non_numeric"
                v = nan
            else:
                v = float(tt)
                kind = "" if np.isfinite(v) else "nan_value"
            if kind:
                ex = f"expected {self.hint} in column {self.colnames[j]}, found {t[:30]!r} at line {ln}"
                if j in self.core:
                    if not drop_kind:
                        drop_kind, drop_example = kind, ex
                elif j in self.mag:
                    if not mag_bad:
                        mag_bad, mag_example = kind, ex
                elif kind == "non_numeric":
                    self.bad_extra.add(j)  # text in an extra column: the column is ignored
                v = nan
            vals.append(v)
        if drop_kind:
            what = (
                "rows with a non-numeric field skipped"
                if drop_kind == "non_numeric"
                else "rows with a NaN/inf value skipped"
            )
            findings.add(drop_kind, "warning", what, [ln], example=drop_example)
            self.skipped += 1
            return True, None
        if mag_bad:
            what = (
                "non-numeric magnetometer field: the row's mag set to NaN"
                if mag_bad == "non_numeric"
                else "NaN/inf magnetometer value: the row's mag set to NaN"
            )
            findings.add(mag_bad, "warning", what, [ln], example=mag_example)
            for j in self.mag:
                vals[j] = nan
        return True, vals


def _parse_slow(
    body: bytes,
    first_line: int,
    ncols: int,
    delim: str,
    decimal_comma: bool,
    layout: _Layout,
    colnames: list[str],
    findings: _Findings,
    *,
    reference: bool = False,
    max_bad_fraction: float = 1.0,
    header_line: int = 0,
) -> _Slow:
    """Locate and classify the bad lines of ``body``; the table of the kept ones and their line numbers.

    Lines that a strict regular expression accepts as ``ncols`` numeric-or-empty fields are parsed
    together by pandas; every other line goes through :class:`_LineClassifier`, which records in
    ``findings`` why it was skipped or repaired. With ``reference=True`` every line goes through the
    classifier (pure Python, the slow reference of both paths; used by the tests).

    Stops with an :class:`IngestError` as soon as more rows are skipped than
    ``max(MIN_BAD_ROWS_ALLOWED, max_bad_fraction · lines)`` (``lines`` >= the rows, so the final limit
    would refuse the file too): a misaligned file fails after its first bad rows, not after a pure
    Python pass over every line.
    """
    classify = _LineClassifier(ncols, delim, decimal_comma, layout, colnames, findings)
    good = None if reference else _line_regex(ncols, delim, decimal_comma).fullmatch
    text_lines = body.split(b"\n")
    if text_lines and text_lines[-1] == b"":
        text_lines.pop()
    lines: list[int] = []
    bulk: list[int] = []  # positions (in the kept rows) parsed by pandas
    bulk_src: list[bytes] = []
    single: dict[int, list[float]] = {}  # positions parsed by the classifier
    rows_read = 0
    allowed = max(MIN_BAD_ROWS_ALLOWED, int(max_bad_fraction * len(text_lines)))
    for k, raw in enumerate(text_lines):
        ln = first_line + k
        if good is not None and good(raw):
            rows_read += 1
            bulk.append(len(lines))
            bulk_src.append(raw)
            lines.append(ln)
            continue
        counted, vals = classify(raw, ln)
        rows_read += counted
        if classify.skipped > allowed:
            _too_many_bad_rows(
                classify, findings, len(text_lines), allowed, max_bad_fraction, ncols, header_line, ln
            )
        if vals is not None:
            single[len(lines)] = vals
            lines.append(ln)
    table = np.empty((len(lines), ncols), dtype=np.float64)
    if bulk:
        parsed = _parse_fast(b"\n".join(bulk_src), ncols, delim, decimal_comma)
        if parsed is None or parsed.shape != (len(bulk), ncols):  # pragma: no cover - the regex prevents it
            raise IngestError(
                "internal error: pandas refused lines the line check accepted", where=findings.name
            )
        table[bulk] = parsed
    for pos, vals in single.items():
        table[pos] = vals
    return _Slow(table, np.array(lines, dtype=np.int64), classify.bad_extra, rows_read)


def _too_many_bad_rows(
    classify: _LineClassifier,
    findings: _Findings,
    n_lines: int,
    allowed: int,
    fraction: float,
    ncols: int,
    header_line: int,
    stopped_at: int,
) -> None:
    """Raise the slow path's early "too many bad rows" error; when most skipped rows have the wrong
    field count, say that the rows do not match the header (a field inserted or missing)."""
    limit = f"at most {allowed} skipped rows (max({MIN_BAD_ROWS_ALLOWED}, {fraction:g} of the rows))"
    wrong = sum(classify.wrong_counts.values())
    if wrong * 2 > classify.skipped:
        m, k = classify.wrong_counts.most_common(1)[0]
        raise IngestError(
            f"rows do not match the column header row (line {header_line}): a field inserted or "
            "missing in most rows (rows are never re-aligned)",
            where=f"{findings.name}:{classify.wrong_first[m]}",
            expected=f"{ncols} fields per row, as in the column header row",
            found=f"{m} fields in {k} of the first {classify.skipped} skipped rows ({limit})",
        )
    worst = min(
        (x for x in findings.kinds if x in _SKIP_KINDS), key=lambda x: findings.kinds[x].first_line or 0
    )
    raise IngestError(
        f"too many bad rows: at least {classify.skipped} of {n_lines} rows would be skipped "
        f"(reading stopped at line {stopped_at}; first: {findings.message(worst)})",
        where=findings.where(worst),
        expected=f"at most {allowed} (max({MIN_BAD_ROWS_ALLOWED}, {fraction:g} of the rows))",
        found=str(classify.skipped),
    )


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
    path = Path(path)
    name = path.name
    options = {k: v for k, v in overrides.items() if v is not None}
    prof = load_profile(profile)
    profile_fields = {k: v for k, v in options.items() if k not in HEADER_OPTIONS}
    if profile_fields:
        prof = with_overrides(prof, **profile_fields)  # raises ConfigError on unknown keys
    findings = _Findings(name)

    data = _read_bytes(path, name)
    # sha256 of the source in a thread (hashlib releases the GIL) while the text is parsed
    digest: dict[str, str] = {}
    hasher = threading.Thread(target=lambda: digest.update(sha=hashlib.sha256(data).hexdigest()), daemon=True)
    hasher.start()
    start = 3 if data.startswith(b"\xef\xbb\xbf") else 0
    hdr = _parse_header(data, start, name, findings)
    layout = _resolve_columns(hdr, prof, name)
    fmt = hdr.meta.get("omotion_format")
    if fmt is not None and fmt.strip() != OMOTION_FORMAT_VERSION:
        raise IngestError(
            "unsupported export format version",
            where=f"{name}:{hdr.meta_lines['omotion_format']}",
            expected=f"omotion_format: {OMOTION_FORMAT_VERSION}",
            found=f"omotion_format: {fmt}",
        )
    sensors = ("acc", "gyr") + (("mag",) if layout.mag is not None else ())
    factors, units = _unit_factors(hdr, prof, options, name, sensors)
    for key in ("session", "subject", "activity", "device", "serial", "firmware"):
        _merge(key, hdr, options, name)  # a contradiction is an error

    ncols = len(hdr.columns)
    delim = hdr.delimiter
    dbyte = delim.encode()
    off = hdr.body_offset
    first_line = hdr.header_line + 1
    # the tail: trailing blank lines are normal; a last line with too few fields was cut short
    end = _rstrip_ws(data, off, len(data))
    if end <= off:
        raise IngestError(
            "no data rows",
            where=f"{name}:{hdr.header_line}",
            expected="sample rows after the column header row",
            found="none",
        )
    nl = data.rfind(b"\n", off, end)
    last_start = off if nl < 0 else nl + 1
    last_fields = data.count(dbyte, last_start, end) + 1
    truncated = 0
    keep_end = end
    if last_fields < ncols:
        truncated = 1
        findings.add(
            "truncated_line",
            "warning",
            "last line cut short (recording stopped): dropped",
            [first_line + _count_byte(data, b"\n", off, last_start)],
            example=f"expected {ncols} fields, found {last_fields}",
        )
        keep_end = _rstrip_ws(data, off, last_start)
        if keep_end <= off:
            raise IngestError(
                "no complete data rows",
                where=f"{name}:{first_line}",
                expected="at least two complete sample rows",
                found="only a truncated line",
            )
    # decimal comma: with ";" or tab, when commas outnumber points in the first 64 kB of data (a stray
    # comma in a point-decimal file is then one bad field, not a reason to misread every number)
    sample = data[off : min(keep_end, off + 65536)]
    decimal_comma = delim != "," and sample.count(b",") > sample.count(b".")
    colnames = hdr.raw_columns

    # fast path: pandas' C parser on the whole body; it raises on a field that is not a number and on a
    # row with too many fields. Blank lines and rows with too few fields give NaN: NaN in time/acc/gyr
    # sends the file to the slow path, and NaN in the last column needs the delimiter total to be
    # exactly rows × (ncols - 1).
    body = memoryview(data)[off:keep_end]  # no copy
    table = None
    # with ";" or tab, the other decimal separator anywhere means some field is misformatted
    mixed = delim != "," and data.find(b"." if decimal_comma else b",", off, keep_end) >= 0
    if not mixed:
        table = _parse_fast(body, ncols, delim, decimal_comma)
    if table is not None:
        core_idx = [layout.time_index, *layout.acc, *layout.gyr]
        if not _columns_finite(table, core_idx) and np.isnan(table[:, core_idx]).any():
            table = None  # a blank line, an empty field or too few fields: classify line by line
        elif (
            not _columns_finite(table, [ncols - 1])
            and np.isnan(table[:, ncols - 1]).any()
            and _count_byte(data, dbyte, off, keep_end) != len(table) * (ncols - 1)
        ):
            # a row with too few fields has NaN in the last column; when that column has empty fields
            # anyway (a lower-rate mag last), only the delimiter total can tell them apart
            table = None
    bad_extra: set[int] = set()
    if table is not None:
        lines = first_line + np.arange(len(table), dtype=np.int64)
        rows_read = len(table) + truncated
    else:
        slow = _parse_slow(
            data[off:keep_end],
            first_line,
            ncols,
            delim,
            decimal_comma,
            layout,
            colnames,
            findings,
            max_bad_fraction=prof.max_bad_row_fraction,
            header_line=hdr.header_line,
        )
        table, lines, bad_extra = slow.table, slow.lines, slow.bad_extra
        rows_read = slow.rows_read + truncated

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
    hasher.join()
    info = dataclasses.replace(rec.info, source_sha256=digest["sha"])
    return dataclasses.replace(rec, info=info)


def _count_byte(data: bytes, byte: bytes, lo: int, hi: int, chunk: int = 1 << 22) -> int:
    """Occurrences of one ``byte`` in ``data[lo:hi]``: numpy over 4 MiB chunks (cache-sized, no
    copy), several times faster than ``bytes.count`` on large files."""
    view = np.frombuffer(data, dtype=np.uint8)
    b = byte[0]
    return sum(int(np.count_nonzero(view[i : min(i + chunk, hi)] == b)) for i in range(lo, hi, chunk))


def _rstrip_ws(data: bytes, lo: int, hi: int, ws: bytes = b" \r\n") -> int:
    """End index of ``data[lo:hi]`` without trailing ``ws`` bytes (no copy of the data).

    Tabs are not stripped: in a tab-delimited file, trailing tabs are empty fields.
    """
    while hi > lo and data[hi - 1] in ws:
        hi -= 1
    return hi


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
                "time_wrap",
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
    core_idx = [layout.time_index, *layout.acc, *layout.gyr]
    # "inf" text or an overflow ("1e999") give inf, empty fields NaN; a column sum is finite only if
    # every value is (one pass, no temporary), so the clean case costs a few reductions
    all_finite = _columns_finite(table, core_idx)
    if not all_finite:
        core = table[:, core_idx]
        inf_rows = np.isinf(core).any(axis=1)
        if inf_rows.any():
            findings.add(
                "nan_value",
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
                "missing_value",
                "warning",
                "rows with an empty time/acc/gyr field skipped",
                lines[nan_rows],
                count=int(nan_rows.sum()),
                example=f"expected a number in column {colnames[core_idx[j]]}, found an empty field",
            )
        ok = ~(inf_rows | nan_rows)
        table, lines = table[ok], lines[ok]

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
                        "nan_value",
                        "warning",
                        "NaN/inf magnetometer value: the row's mag set to NaN",
                        sub_lines[inf_m],
                        count=int(inf_m.sum()),
                    )
                partial = np.isfinite(sub).any(axis=1) & ~inf_m
                if partial.any():
                    findings.add(
                        "partial_mag",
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
            "no_start_time", "warning", "no start_time in the header: times count from the UNIX epoch"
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
                "start_time_no_offset",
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
                "time_jump",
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
                "duplicate_time",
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
                "backwards_time",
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
            "gap",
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
                + (f" ({findings.message('rate_change')})" if "rate_change" in findings.kinds else ""),
            )
        if rel > prof.rate_warn_fraction:
            findings.add("rate_mismatch", "warning", msg)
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
                f"saturation_{s}",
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
                    "mag_lower_rate",
                    "info",
                    f"magnetometer at {mag_rate:.6g} Hz, acc/gyro at "
                    f"{measured:.6g} Hz: rows without a mag sample hold NaN",
                    count=n - len(fin_rows),
                )
    else:
        findings.add("no_magnetometer", "warning", "no magnetometer columns: heading cannot be estimated")

    # extra columns
    extra: dict[str, np.ndarray] = {}
    for cname, j in layout.extras.items():
        if j in bad_extra:
            findings.add("extra_ignored", "info", f"extra column {cname!r} is not numeric: ignored")
            continue
        col = np.ascontiguousarray(table[:, j])  # its own memory, not a view that keeps the table alive
        fin = np.isfinite(col)
        if fin.all() and np.array_equal(col, np.round(col)) and np.abs(col).max(initial=0) < 2**53:
            col = col.astype(np.int64)
        extra[cname] = col
        if cname in layout.unknown_extras:
            findings.add("extra_column", "info", f"column {cname!r} not in the profile: kept in extra")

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
    runs = int(np.count_nonzero(np.diff(np.concatenate([[0], off.astype(np.int8)])) == 1))
    findings.add(
        "rate_change",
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
    return tuple(
        dataclasses.replace(f, kind="saturation") if f.kind.startswith("saturation_") else f for f in findings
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
