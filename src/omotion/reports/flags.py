"""Quality flags: gaps, saturation, repaired/skipped rows and the orientation flags as % of time and
spans (part of :mod:`omotion.reports.analysis`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .._spill import release_rows
from ..conventions import NS_PER_S
from ..errors import ReportError
from ..fusion.flags import FLAG_ACC_REJECTED, FLAG_MAG_DISTURBED, FLAG_REST
from ..records import FindingKind, Orientation, QCReport, Recording, median_period_ns, periods_ns
from ..spans import runs
from .analysis_types import (
    FlagSummary,
)


class _TimesAt:
    """``recording.t_s``'s values at the samples asked for, ``t[i]`` (an index or an index array):
    ``(time_ns[i] - time_ns[0]) / NS_PER_S``, the numbers of the whole array element by element,
    without the (N,) array (what the flags read of it: the times at gaps, findings and runs).
    """

    def __init__(self, time_ns: np.ndarray) -> None:
        self.ns = time_ns

    def __len__(self) -> int:
        return len(self.ns)

    def __getitem__(self, i: int | np.ndarray) -> np.ndarray:
        if not np.ndim(i):
            return (self.ns[i] - self.ns[0]) / NS_PER_S
        # rows spread over the day touch every page: read 4096 at a time, a spilled recording's
        # pages released after each (at most 4096 pages in memory, not every page of the times)
        i = np.asarray(i)
        out = np.empty(i.shape)
        for a in range(0, len(i), 4096):
            at = i[a : a + 4096]
            out[a : a + 4096] = (self.ns[at] - self.ns[0]) / NS_PER_S
            release_rows(self.ns, int(at.min()), int(at.max()) + 1)
        return out


# --------------------------------------------------------------------------------------------------
# Quality flags
# --------------------------------------------------------------------------------------------------


def _row_kinds() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """ingest QC kinds whose rows were dropped / kept with a repair (the ingest reader's tables;
    "skipped_row" and "repaired_row" are the generic kinds other readers may use). Imported when flags
    are computed: ``omotion.ingest``'s package import is ~0.1 s of CPU, which a report from fuse-time
    report data does not need.
    """
    from ..ingest.raw import ROW_REMOVED_KINDS, ROW_REPAIRED_KINDS

    skip = tuple(sorted(ROW_REMOVED_KINDS | {FindingKind.SKIPPED_ROW, FindingKind.BLANK_LINE}))
    return skip, tuple(sorted(ROW_REPAIRED_KINDS | {FindingKind.REPAIRED_ROW}))


_ORIENTATION_FLAGS = {
    FLAG_MAG_DISTURBED: "magnetic disturbance",
    FLAG_ACC_REJECTED: "acceleration rejected",
    FLAG_REST: "at rest",
}


def quality_flags(
    recording: Recording, orientation: Orientation | None = None, qc: QCReport | None = None
) -> tuple[FlagSummary, ...]:
    """Quality flags of a session as % of time and as spans.

    * ``gap``: from the timestamps (periods > 1.5 × the median period), % of the recording's duration.
    * ``saturation``: from ingest QC findings of kind ``saturation`` with a sample range.
    * ``skipped_rows`` / ``repaired_rows``: from the ingest QC (rows read − kept; findings that repaired
      data), spans where a sample range is known; % of rows.
    * the orientation flags ``mag_disturbed``, ``acc_rejected`` (and ``rest``), % of samples.

    Parameters
    ----------
    recording : Recording
        ``time_ns`` (N,) int64.
    orientation : Orientation, optional
        The filter whose flags are shown.
    qc : QCReport, optional
        Defaults to ``recording.qc``.
    """
    qc = qc if qc is not None else recording.qc
    n = len(recording.time_ns)
    dur = recording.duration_s
    out: list[FlagSummary] = []
    big = None
    med = 0.0
    if n > 2:  # the periods (block by block: no (N,) array of them), then the times
        med = median_period_ns(recording.time_ns)
        period, step = periods_ns(recording.time_ns), 1 << 16
        big = np.concatenate(
            [
                np.flatnonzero(period(lo, min(n - 1, lo + step)) > 1.5 * med) + lo
                for lo in range(0, n - 1, step)
            ]
        )
    t = _TimesAt(recording.time_ns)  # recording.t_s's values where read, no (N,) array
    # gaps from the timestamps themselves (independent of how ingest recorded them)
    if big is not None:
        spans = tuple((float(t[i]), float(t[i + 1])) for i in big)
        missing = float(sum(b - a for a, b in spans) - len(spans) * med / NS_PER_S)
        out.append(
            FlagSummary(
                "gap",
                "gaps in the recording",
                "ingest",
                100.0 * missing / dur if dur > 0 else 0.0,
                len(spans),
                spans,
                f"{missing:.2f} s missing" if spans else "",
            )
        )

    def finding_spans(kinds: Sequence[str]) -> tuple[tuple[tuple[float, float], ...], int, int]:
        spans, count, samples = [], 0, 0
        for f in qc.findings:
            if f.kind not in kinds:
                continue
            count += int(f.count)
            if f.sample_range is not None and n:
                a = int(np.clip(f.sample_range[0], 0, n - 1))
                b = int(np.clip(f.sample_range[1], a + 1, n))
                spans.append((float(t[a]), float(t[b - 1])))
                samples += b - a
        return tuple(spans), count, samples

    sat_spans, sat_count, sat_samples = finding_spans(("saturation",))
    out.append(
        FlagSummary(
            "saturation",
            "sensor saturation",
            "ingest",
            # the samples at the limit (or clipped), not the span from the first to the last of them
            # (a clipped swing: 12 % of its samples over 85 % of the session), at most that span
            100.0 * (min(sat_count, sat_samples) if sat_samples else sat_count) / n if n else 0.0,
            sat_count,
            sat_spans,
        )
    )
    skipped = max(0, qc.rows_skipped)
    skip_kinds, repair_kinds = _row_kinds()
    sk_spans, _, _ = finding_spans(skip_kinds)
    out.append(
        FlagSummary(
            "skipped_rows",
            "skipped rows",
            "ingest",
            100.0 * skipped / qc.rows_read if qc.rows_read else 0.0,
            skipped,
            sk_spans,
        )
    )
    repaired = [f for f in qc.findings if f.kind in repair_kinds or "repair" in f.kind]
    rp_spans = tuple(
        s
        for f in repaired
        if f.sample_range is not None and n
        for s in [
            (float(t[min(f.sample_range[0], n - 1)]), float(t[min(max(f.sample_range[1] - 1, 0), n - 1)]))
        ]
    )
    rp_count = sum(int(f.count) for f in repaired)
    out.append(
        FlagSummary(
            "repaired_rows",
            "repaired rows",
            "ingest",
            100.0 * rp_count / qc.rows_read if qc.rows_read else 0.0,
            rp_count,
            rp_spans,
        )
    )
    if orientation is not None:
        for name, label in _ORIENTATION_FLAGS.items():
            if name not in orientation.flags:
                continue
            m = np.asarray(orientation.flags[name], dtype=bool)
            if m.shape != (n,):
                raise ReportError(
                    "flag has the wrong length",
                    where=f"{orientation.filter}.flags[{name}]",
                    expected=f"({n},)",
                    found=str(m.shape),
                )
            # spans_s(recording.t_s, m, end="next"): the runs' (t[start], t[min(stop, N - 1)])
            starts, stops = runs(m)
            spans = ()
            if len(starts):
                spans = tuple(zip(t[starts].tolist(), t[np.minimum(stops, n - 1)].tolist(), strict=True))
            out.append(
                FlagSummary(
                    name, label, orientation.filter, 100.0 * float(m.mean()) if n else 0.0, len(spans), spans
                )
            )
            release_rows(m)  # (a spilled flag's pages, read whole)
    return tuple(out)
