"""The raw reader's shared pieces: its limits and constants, the finding kinds and the findings
collector (:class:`_Findings`). The fault table is in :mod:`omotion.ingest.raw`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..conventions import DEG, STANDARD_GRAVITY
from ..records import FindingKind, QCFinding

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
    FindingKind.TIME_JUMP,
    FindingKind.WRONG_FIELD_COUNT,
    FindingKind.NON_NUMERIC,
    FindingKind.NAN_VALUE,
    FindingKind.MISSING_VALUE,
    FindingKind.DUPLICATE_TIME,
    FindingKind.BACKWARDS_TIME,
    FindingKind.COMMENT_LINE,
}
# kinds whose occurrence strict mode turns into an error (a row was repaired or skipped)
_REPAIR_KINDS = _SKIP_KINDS | {FindingKind.PARTIAL_MAG, FindingKind.TRUNCATED_LINE}
#: Every finding kind whose row is not in the recording (the skip kinds and a cut-short last line);
#: reports use it to count and shade the removed rows.
ROW_REMOVED_KINDS = frozenset(_SKIP_KINDS | {FindingKind.TRUNCATED_LINE})
#: Finding kinds whose row was kept with a repair.
ROW_REPAIRED_KINDS = frozenset({FindingKind.PARTIAL_MAG, FindingKind.TIME_WRAP})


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
