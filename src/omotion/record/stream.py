"""Incremental parser of the device's text stream (DESIGN §4): lines, header, column row, samples.

The stream is the raw export, line by line: ``# key: value`` header lines, the column-header row,
one sample per line. This module turns received bytes into complete :class:`Line` s, tells header
lines from sample lines, and decodes blocks of sample lines into arrays with the raw reader's own
functions (``omotion.ingest.raw_*``: ``read_header`` — the one reading of a header, which ingest uses
too — and ``_merge``, ``_parse_slow``, ``_Findings``), so that a block decodes to the same numbers,
bit for bit, as ``omotion ingest`` gives for the same lines of the journal, and bad lines get the same finding
kinds. Those names are private to the raw reader; they are imported here on purpose (one owner of the
format) and listed in docs/decisions.md.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..ingest.profiles import DeviceProfile

# private helpers of the raw reader, reused on purpose (see the module docstring)
from ..ingest.raw_assemble import drop_nonfinite_core
from ..ingest.raw_findings import _META_RE, _NUMBER_RE, _Findings
from ..ingest.raw_header import _Header, _Layout, _merge, read_header
from ..ingest.raw_parse import _parse_slow
from ..records import FindingKind

__all__ = ["Line", "LineSplitter", "line_kind", "StreamLayout", "synth_columns", "Findings"]

Findings = _Findings


@dataclass(frozen=True)
class Line:
    r"""One complete line as received (without its ``\n``; a ``\r`` is kept).

    ``offset``: byte offset of its first byte in the received stream (all connections counted);
    ``time_ns``: host receive time (UTC epoch ns) of the read that completed it; ``connection``: the
    connection number; ``first``: the first line of its connection (may start mid-line).
    """

    data: bytes
    offset: int
    time_ns: int
    connection: int
    first: bool = False


class LineSplitter:
    r"""Cuts received chunks into complete lines; keeps the unterminated tail until its ``\n``."""

    def __init__(self) -> None:
        self._tail = b""
        self._tail_offset = 0
        self._offset = 0
        self._connection = 0
        self._first_pending = False

    def feed(self, data: bytes, time_ns: int, connection: int) -> list[Line]:
        """The lines completed by ``data``, received on ``connection`` at host time ``time_ns``."""
        out: list[Line] = []
        if connection != self._connection:
            self._connection = connection
            self._first_pending = True
        if not data:
            return out
        buf = self._tail + data
        start_offset = self._tail_offset if self._tail else self._offset
        self._offset += len(data)
        parts = buf.split(b"\n")
        self._tail = parts.pop()
        pos = start_offset
        for p in parts:
            out.append(Line(p, pos, time_ns, connection, self._first_pending))
            self._first_pending = False
            pos += len(p) + 1
        self._tail_offset = pos
        return out

    def cut(self) -> tuple[int, bytes] | None:
        """The unterminated tail (offset, bytes) at the end of a connection, forgotten; None if empty."""
        if not self._tail:
            return None
        t = (self._tail_offset, self._tail)
        self._tail = b""
        return t

    @property
    def stream_offset(self) -> int:
        return self._offset


def line_kind(data: bytes) -> str:
    """``binary`` (a NUL byte), ``blank``, ``meta`` (``# key: value``), ``comment`` (other ``#``),
    ``columns`` (a row of names that is not a number first), or ``text`` (a sample line or garbage).
    """
    if b"\x00" in data:
        return "binary"
    s = data.decode("utf-8", errors="replace").strip()
    if not s:
        return "blank"
    if s.startswith("#"):
        return "meta" if _META_RE.match(s) else "comment"
    if s.startswith("\ufeff"):
        s = s[1:].lstrip()
    first = re.split(r"[,;\t]", s, maxsplit=1)[0].strip().strip('"').strip("'")
    if (
        first
        and not _NUMBER_RE.fullmatch(first.replace(",", "."))
        and re.fullmatch(r"[A-Za-z_][\w ]*", first)
    ):
        return "columns"
    return "text"


def synth_columns(
    profile: DeviceProfile, first_line: bytes, time_column: str | None = None
) -> tuple[list[str], str] | None:
    """Column names for a stream without a column row, from the profile and the first sample line.

    Fields in the profile's order: time, acc x/y/z, gyr x/y/z, then mag x/y/z (10 or more fields),
    then the profile's extra columns. The time column is ``time_column`` when given, else
    ``timestamp_us`` when the first field is an integer and ``time_ms`` otherwise (a profile without
    those names: its first time column). Returns the names and the line's delimiter; None when the
    field count fits no layout.
    """
    s = first_line.decode("utf-8", errors="replace").strip()
    counts = {d: s.count(d) for d in (",", ";", "\t")}
    delim = max(counts, key=lambda d: counts[d])
    fields = s.split(delim)
    n = len(fields)
    names = [c for c, _ in profile.time_columns]
    if time_column is None:
        if "timestamp_us" in names and re.fullmatch(r"\d+", fields[0].strip()):
            time_column = "timestamp_us"
        elif "time_ms" in names:
            time_column = "time_ms"
        else:
            time_column = names[0]
    cols = [time_column, *profile.acc_columns, *profile.gyr_columns]
    if n < len(cols):
        return None
    if n >= len(cols) + 3:
        cols += list(profile.mag_columns)
    extras = list(profile.extra_columns)[: n - len(cols)]
    cols += extras
    if len(cols) != n:
        return None
    return cols, delim


@dataclass
class StreamLayout:
    """How to read the sample lines that follow one header: columns, units, delimiter.

    Built from the header's bytes (the device's ``#`` lines and column row, or the synthesized
    ones) with the raw reader's own header parser, so the journal of the segment, read by ``omotion
    ingest``, is interpreted the same way.
    """

    name: str
    header: _Header
    layout: _Layout
    profile: DeviceProfile
    options: dict[str, Any]
    factors: dict[str, float]
    units: dict[str, str]
    decimal_comma: bool | None = None
    findings: _Findings = field(default=None)  # type: ignore[assignment]

    @classmethod
    def from_header(
        cls, header_bytes: bytes, name: str, profile: DeviceProfile, options: dict[str, Any]
    ) -> StreamLayout:
        r"""Parse ``header_bytes`` (``#`` lines and the column row, each ending in ``\n``).

        Raises
        ------
        IngestError
            The header is not understood or contradicts an explicit option (as ``omotion ingest``).
        """
        findings = _Findings(name)
        hdr, layout, factors, units = read_header(header_bytes, name, findings, profile, options)
        for key in ("sample_rate_hz", "start_time"):  # the identity keys: checked by read_header
            _merge(key, hdr, options, name)  # a contradiction is an error
        return cls(name, hdr, layout, profile, options, factors, units, None, findings)

    @property
    def ncols(self) -> int:
        return len(self.header.columns)

    @property
    def first_data_line(self) -> int:
        return self.header.header_line + 1

    @property
    def time_kind(self) -> str:
        return self.layout.time_kind

    def merged(self, key: str) -> Any:
        """The value of header key ``key`` from an option or the header (None when neither)."""
        return _merge(key, self.header, self.options, self.name)[0]

    def decode(self, lines: list[bytes], first_line: int) -> tuple[np.ndarray, np.ndarray]:
        """Decode consecutive journal lines starting at journal line ``first_line``.

        Returns the (N, ncols) float64 table of the rows kept (NaN mag fields of rows whose mag was
        partial or bad) and their (N,) int64 journal line numbers. Rows with an empty or NaN/inf
        time/acc/gyr field are skipped, and every skipped or repaired line is recorded in
        ``self.findings``, with the kinds and line numbers ``omotion ingest`` gives them.
        """
        if not lines:
            return np.empty((0, self.ncols)), np.empty(0, dtype=np.int64)
        body = b"\n".join(lines)
        if self.decimal_comma is None:
            # as the raw reader decides it from its first 64 kB: commas outnumbering points with ";"/tab
            sample = body[:65536]
            self.decimal_comma = self.header.delimiter != "," and sample.count(b",") > sample.count(b".")
        slow = _parse_slow(
            body + b"\n",
            first_line,
            self.ncols,
            self.header.delimiter,
            self.decimal_comma,
            self.layout,
            self.header.raw_columns,
            self.findings,
        )
        table, ln = slow.table, slow.lines
        lay = self.layout
        table, ln = drop_nonfinite_core(table, ln, lay, self.header.raw_columns, self.findings)
        if lay.mag is not None and len(table):
            mag = table[:, lay.mag]
            fin_m = np.isfinite(mag)
            whole = fin_m.all(axis=1) | np.isnan(mag).all(axis=1)
            if not whole.all():
                bad = ~whole
                inf_m = np.isinf(mag).any(axis=1) & bad
                if inf_m.any():
                    self.findings.add(
                        FindingKind.NAN_VALUE,
                        "warning",
                        "NaN/inf magnetometer value: the row's mag set to NaN",
                        ln[inf_m],
                        count=int(inf_m.sum()),
                    )
                partial = bad & ~inf_m
                if partial.any():
                    self.findings.add(
                        FindingKind.PARTIAL_MAG,
                        "warning",
                        "rows with one or two empty mag fields: the row's mag set to NaN",
                        ln[partial],
                        count=int(partial.sum()),
                    )
                rows = np.flatnonzero(bad)
                for j in lay.mag:
                    table[rows, j] = np.nan
        return table, ln

    def arrays(
        self, table: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, dict[str, np.ndarray]]:
        """acc (N, 3) m/s², gyr (N, 3) rad/s, mag (N, 3) µT or None, extra columns, from decoded rows
        (the same float64 products as the raw reader: values × the unit factor).
        """
        lay = self.layout
        acc = table[:, lay.acc]
        acc *= self.factors["acc"]
        gyr = table[:, lay.gyr]
        gyr *= self.factors["gyr"]
        mag = None
        if lay.mag is not None:
            mag = table[:, lay.mag]
            mag *= self.factors["mag"]
        extra = {c: np.ascontiguousarray(table[:, j]) for c, j in lay.extras.items()}
        return acc, gyr, mag, extra
