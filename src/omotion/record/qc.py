"""The recorder's QC record: the raw reader's finding kinds for bad lines and sample order, plus
gaps (measured against the nominal period, as they arrive) and the recorder's own kinds:
``partial_line`` (bytes that are not a whole line, kept escaped in the journal), ``garbage_bytes``
(lines with a NUL byte), ``invalid_counter`` (a ``timestamp_us`` that is not a 32-bit counter).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..ingest.raw_findings import GAP_PERIODS, MAX_LINES_PER_FINDING, ROW_REMOVED_KINDS
from ..records import FindingKind, QCFinding, QCReport
from .order import Decision

__all__ = ["order_findings", "segment_qc", "merge_findings", "NUL_WHAT", "FIRST_WHAT", "KIND_WHAT"]

NUL_WHAT = "line with a NUL byte (line noise)"
FIRST_WHAT = "first bytes of connection {} (it may have started mid-line)"
KIND_WHAT = {
    FindingKind.GARBAGE_BYTES: "lines with a NUL byte (line noise) skipped, kept escaped in the journal",
    FindingKind.PARTIAL_LINE: "bytes that are not a whole line (a connection started or ended mid-line) "
    "skipped, kept "
    "escaped in the journal",
}
#: Kinds whose rows are not in the recording (the raw reader's, and the recorder's invalid counter).
ROW_SKIPS = ROW_REMOVED_KINDS | {FindingKind.INVALID_COUNTER}


def order_findings(f: Any, lns: np.ndarray, d: Decision) -> None:
    """Record in ``f`` (raw reader findings) the rows ``d`` skipped, at journal lines ``lns``."""
    if d.spike.any():
        f.add(
            FindingKind.TIME_JUMP,
            "warning",
            "rows with a timestamp out of sequence (later than the rows after them) skipped",
            lns[d.spike],
            count=int(d.spike.sum()),
        )
    if d.dup.any():
        f.add(
            FindingKind.DUPLICATE_TIME,
            "warning",
            "rows with a repeated timestamp skipped",
            lns[d.dup],
            count=int(d.dup.sum()),
        )
    if d.back.any():
        f.add(
            FindingKind.BACKWARDS_TIME,
            "warning",
            "rows with a timestamp before an earlier row skipped",
            lns[d.back],
            count=int(d.back.sum()),
        )


def segment_qc(
    findings: Any,
    gaps: list[tuple[int, int, int]],
    period_ns: float | None,
    extra: dict[str, dict[str, Any]],
    samples: int,
) -> QCReport:
    """The QC record of a segment: ``findings`` built, one ``gap`` finding from ``gaps`` ((sample index
    after the gap, journal line, step ns)), the recorder's own ``extra`` kinds; ``samples`` kept.
    """
    found = list(findings.build()) if findings is not None else []
    if gaps and period_ns:
        longest = max(gaps, key=lambda g: g[2])
        missing = int(sum(max(0, round(dt / period_ns) - 1) for _, _, dt in gaps))
        found.append(
            QCFinding(
                kind=FindingKind.GAP,
                severity="warning",
                message=f"gaps longer than {GAP_PERIODS} sample periods "
                f"(> {GAP_PERIODS * period_ns / 1e6:.3g} ms), about {missing} samples missing; "
                f"longest {longest[2] / 1e6:.6g} ms before line {longest[1]}",
                count=len(gaps),
                lines=tuple(g[1] for g in gaps[:MAX_LINES_PER_FINDING]),
                sample_range=(gaps[0][0] - 1, gaps[-1][0] + 1),
            )
        )
    for kind, x in extra.items():
        found.append(
            QCFinding(
                kind=kind,
                severity=x["severity"],
                message=x["what"],
                count=x["count"],
                lines=tuple(x["lines"]),
            )
        )
    rows_read = samples + sum(q.count for q in found if q.kind in ROW_SKIPS)
    return QCReport(rows_read=rows_read, rows_kept=samples, findings=tuple(found))


def merge_findings(dst: Any, src: Any, below_line: int) -> None:
    """Add to ``dst`` the findings of ``src`` on lines before ``below_line`` (journal line numbers)."""
    for kind, k in src.kinds.items():
        lines = [x for x in k.lines if x < below_line]
        if len(k.lines) == k.count:
            n = len(lines)
        else:  # more occurrences than line numbers kept
            n = k.count if len(lines) == len(k.lines) else len(lines)
        if n:
            dst.add(kind, k.severity, k.what, lines, count=n, example=k.example, sample_range=k.sample_range)
