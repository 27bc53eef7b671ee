"""The raw reader's parsing of the data rows: the fast path (the reader's own parser of a block,
:mod:`.raw_numbers`, with pandas' C parser where it declines) and the slow path (a strict line regex
plus :class:`_LineClassifier` for the other lines). The fault table is in :mod:`omotion.ingest.raw`.
"""

from __future__ import annotations

import re
import warnings
from collections import Counter
from dataclasses import dataclass

import numpy as np

from ..errors import IngestError
from ..records import FindingKind
from .raw_findings import (
    _NAN_WORDS,
    _NUMBER_RE,
    _SKIP_KINDS,
    MIN_BAD_ROWS_ALLOWED,
    _Findings,
)
from .raw_header import (
    _Layout,
)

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

    The reader's own parser (:func:`~omotion.ingest.raw_numbers.parse_numbers`) first; where it
    declines the text, pandas' C parser (:func:`_parse_pandas`), whose result it equals bit for bit
    where it accepts. None when pandas refuses the text (a field that is not a number, a row with too
    many fields): the slow path then locates and classifies the bad lines.
    """
    from .raw_numbers import parse_numbers  # numba: imported when a body is parsed, not with the package

    table = parse_numbers(body, ncols, delim, decimal_comma)
    if table is not None:
        return table
    return _parse_pandas(body, ncols, delim, decimal_comma)


def _parse_pandas(body: bytes | memoryview, ncols: int, delim: str, decimal_comma: bool) -> np.ndarray | None:
    """:func:`_parse_fast` by pandas' C parser alone (the reference the reader's own parser equals; its
    import only here, so that a file the own parser reads whole never imports pandas).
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
    """A line of ``ncols`` fields that are numbers or empty (what pandas parses without surprise).

    A number may have spaces around it; a field of spaces only is not accepted (pandas refuses it: the
    classifier takes it for an empty field).
    """
    sep = rb"," if decimal_comma else rb"\."
    num = rb"[+-]?(?:\d+(?:" + sep + rb"\d*)?|" + sep + rb"\d+)(?:[eE][+-]?\d+)?"
    field = rb"(?: *" + num + rb" *)?"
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
            findings.add(FindingKind.BLANK_LINE, "info", "blank line among the data rows skipped", [ln])
            return False, None
        if st.startswith("#"):
            findings.add(
                FindingKind.COMMENT_LINE,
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
                FindingKind.WRONG_FIELD_COUNT,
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
                kind = FindingKind.NAN_VALUE if t.lower() in _NAN_WORDS else FindingKind.NON_NUMERIC
                v = nan
            else:
                v = float(tt)
                kind = "" if np.isfinite(v) else FindingKind.NAN_VALUE
            if kind:
                ex = f"expected {self.hint} in column {self.colnames[j]}, found {t[:30]!r} at line {ln}"
                if j in self.core:
                    if not drop_kind:
                        drop_kind, drop_example = kind, ex
                elif j in self.mag:
                    if not mag_bad:
                        mag_bad, mag_example = kind, ex
                elif kind == FindingKind.NON_NUMERIC:
                    self.bad_extra.add(j)  # text in an extra column: the column is ignored
                v = nan
            vals.append(v)
        if drop_kind:
            what = (
                "rows with a non-numeric field skipped"
                if drop_kind == FindingKind.NON_NUMERIC
                else "rows with a NaN/inf value skipped"
            )
            findings.add(drop_kind, "warning", what, [ln], example=drop_example)
            self.skipped += 1
            return True, None
        if mag_bad:
            what = (
                "non-numeric magnetometer field: the row's mag set to NaN"
                if mag_bad == FindingKind.NON_NUMERIC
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
    classifier: _LineClassifier | None = None,
    n_lines: int | None = None,
) -> _Slow:
    """Locate and classify the bad lines of ``body``; the table of the kept ones and their line numbers.

    Lines that a strict regular expression accepts as ``ncols`` numeric-or-empty fields are parsed
    together by :func:`_parse_fast`; every other line goes through :class:`_LineClassifier`, which
    records in ``findings`` why it was skipped or repaired. With ``reference=True`` every line goes
    through the classifier (pure Python, the slow reference of both paths; used by the tests).

    Stops with an :class:`IngestError` as soon as more rows are skipped than
    ``max(MIN_BAD_ROWS_ALLOWED, max_bad_fraction · lines)`` (``lines`` >= the rows, so the final limit
    would refuse the file too): a misaligned file fails after its first bad rows, not after a pure
    Python pass over every line.

    A file read in blocks passes one ``classifier`` for all its blocks (its counts of skipped rows and
    bad extra columns are the file's) and ``n_lines``, the number of lines of the whole body, so that
    the limit and its message are those of the whole file.
    """
    classify = classifier or _LineClassifier(ncols, delim, decimal_comma, layout, colnames, findings)
    good = None if reference else _line_regex(ncols, delim, decimal_comma).fullmatch
    text_lines = body.split(b"\n")
    if text_lines and text_lines[-1] == b"":
        text_lines.pop()
    lines: list[int] = []
    bulk: list[int] = []  # positions (in the kept rows) parsed by pandas
    bulk_src: list[bytes] = []
    single: dict[int, list[float]] = {}  # positions parsed by the classifier
    rows_read = 0
    total = len(text_lines) if n_lines is None else n_lines
    allowed = max(MIN_BAD_ROWS_ALLOWED, int(max_bad_fraction * total))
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
            _too_many_bad_rows(classify, findings, total, allowed, max_bad_fraction, ncols, header_line, ln)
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
    field count, say that the rows do not match the header (a field inserted or missing).
    """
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
