"""Errors against truth, the paper's Table I and between-filter differences (part of
:mod:`omotion.reports.analysis`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .._spill import _Store, blocks, release_rows
from ..conventions import EULER_SINGULAR_PITCH_DEG, orientation_errors_deg, quat_to_euler
from ..errors import ReportError
from ..records import Orientation, Truth
from ..spans import spans_s
from .analysis_types import (
    AXES,
    AnalysisParams,
    ErrorRow,
    ErrorTable,
    FilterDifference,
    TableIEntry,
    TableIRow,
    _row,
    _t_s,
    _unwrap_deg,
    _wrap_deg,
)

# --------------------------------------------------------------------------------------------------
# Errors against truth, Table I, between filters
# --------------------------------------------------------------------------------------------------


def _euler_error_rows(e_est: np.ndarray, e_ref: np.ndarray, heading: bool) -> list[ErrorRow]:
    lim = EULER_SINGULAR_PITCH_DEG
    singular = (np.abs(e_ref[:, 1]) > lim) | (np.abs(e_est[:, 1]) > lim)
    rows = []
    for i, axis in enumerate(AXES):
        d = _wrap_deg(e_est[:, i] - e_ref[:, i])
        if axis != "pitch":
            d = np.where(singular, np.nan, d)
        if axis == "yaw" and not heading:
            d = np.full_like(d, np.nan)
        rows.append(_row(axis, d))
    return rows


_BROAD = ("total", "heading", "inclination")


def _broad_rows(q_est: np.ndarray, q_ref: np.ndarray, heading: bool) -> list[ErrorRow]:
    return _broad_rows_from(errors_deg_in_blocks(q_est, q_ref), heading)


#: Samples per block of :func:`errors_deg_in_blocks`.
ERRORS_BLOCK = 1 << 16


def errors_deg_in_blocks(
    q_est: np.ndarray, q_ref: np.ndarray, block: int | None = None
) -> dict[str, np.ndarray]:
    """:func:`~omotion.conventions.orientation_errors_deg` computed ``block`` samples at a time into
    its three (N,) results: element-wise, so the same numbers bit for bit
    (tests/reports/test_errors_in_blocks.py), with one block's temporaries (~130 B a sample whole:
    1.1 GB at 24 h, 100 Hz, the peak of a day's report data).
    """
    n = len(q_est)
    block = ERRORS_BLOCK if block is None else block
    out = {k: np.empty(n) for k in _BROAD}
    for a in range(0, n, block):
        part = orientation_errors_deg(q_est[a : a + block], q_ref[a : a + block])
        for k in _BROAD:
            out[k][a : a + block] = part[k]
    return out


def _broad_rows_from(errs: Mapping[str, np.ndarray], heading: bool, own: bool = False) -> list[ErrorRow]:
    """The BROAD rows of ``errs``; ``own``: the arrays are given away (:func:`_row` uses them in place)."""
    rows = []
    for name in _BROAD:
        e = errs[name]
        if name != "inclination" and not heading:
            e = np.full_like(e, np.nan)
        rows.append(_row(name, e, own=own))
        release_rows(errs[name])  # (a spilled series: out of the process again)
    return rows


def error_table(
    orientation: Orientation,
    truth: Truth,
    *,
    series: Mapping[str, np.ndarray] | None = None,
    truth_euler_deg: np.ndarray | None = None,
) -> ErrorTable:
    """Errors of ``orientation`` against ``truth`` on the truth's movement samples.

    Parameters
    ----------
    orientation : Orientation
        The estimate, N samples (``quat`` (N, 4) wxyz sensor → ENU).
    truth : Truth
        ``quat`` (N, 4) aligned with the same samples, NaN where unknown; ``movement`` (N,) bool.
    series : mapping {"total", "heading", "inclination"} → (N,) degrees, optional
        This filter's :func:`error_series` against ``truth`` when already computed (reused, not
        recomputed; the result is the same).
    truth_euler_deg : (N, 3) float, optional
        ``quat_to_euler(truth.quat)`` in degrees when already computed (reused).

    Returns
    -------
    ErrorTable
    """
    q = np.asarray(orientation.quat, dtype=float)
    qt = np.asarray(truth.quat, dtype=float)
    if qt.shape != q.shape:
        raise ReportError(
            "truth and estimate differ in length",
            where=f"filter {orientation.filter}",
            expected=f"truth quat {q.shape}",
            found=str(qt.shape),
        )
    use = np.asarray(truth.movement, dtype=bool) if truth.movement is not None else np.ones(len(q), bool)
    if use.shape != (len(q),) or not use.any():
        use = np.ones(len(q), dtype=bool)
    use = use & np.isfinite(qt).all(axis=1) & np.isfinite(q).all(axis=1)
    if not use.any():
        return ErrorTable(
            orientation.filter,
            truth.source,
            0,
            tuple(
                ErrorRow(n, math.nan, math.nan, math.nan) for n in (*AXES, "total", "heading", "inclination")
            ),
        )
    e_est = np.asarray(orientation.euler_deg, dtype=float)[use]
    if truth_euler_deg is not None and np.shape(truth_euler_deg) == (len(q), 3):
        e_ref = np.asarray(truth_euler_deg, dtype=float)[use]
    else:
        e_ref = np.rad2deg(quat_to_euler(qt[use]))
    heading = bool(orientation.heading_available)
    if series is not None and all(np.shape(series.get(k, ())) == (len(q),) for k in _BROAD):
        broad = _broad_rows_from({k: np.asarray(series[k], dtype=float)[use] for k in _BROAD}, heading)
    else:
        broad = _broad_rows(q[use], qt[use], heading)
    rows = _euler_error_rows(e_est, e_ref, heading) + broad
    return ErrorTable(orientation.filter, truth.source, int(use.sum()), tuple(rows))


def error_series(orientation: Orientation, truth: Truth) -> dict[str, np.ndarray]:
    """Per-sample BROAD errors (degrees, (N,) each: total, heading, inclination) against truth."""
    # converted to float64 one block at a time (errors_deg_in_blocks): a record held in float32 (its
    # values the file's float32 ones) gives the same numbers without a whole float64 copy
    errs = errors_deg_in_blocks(np.asarray(orientation.quat), np.asarray(truth.quat))
    if not orientation.heading_available:
        errs["total"] = np.full_like(errs["total"], np.nan)
        errs["heading"] = np.full_like(errs["heading"], np.nan)
    return errs


def pitch_plateaus(
    t_s: np.ndarray, truth_pitch_deg: np.ndarray, params: AnalysisParams | None = None
) -> list[tuple[float, float, float]]:
    """Held pitch levels of a truth trajectory: ``(start_s, stop_s, level_deg)`` in time order.

    A sample belongs to a hold when the truth pitch rate is below ``plateau_rate_dps``; holds shorter
    than ``plateau_min_s`` are dropped; consecutive holds at the same level (within
    ``level_merge_deg``) are kept apart (each is a row of its own only if separated by movement).
    """
    p = params or AnalysisParams()
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(truth_pitch_deg, dtype=float)
    if len(t) < 3:
        return []
    rate = np.abs(np.gradient(np.where(np.isfinite(y), y, 0.0), t))
    still = (rate < p.plateau_rate_dps) & np.isfinite(y)
    out: list[tuple[float, float, float]] = []
    for a, b in spans_s(t, still, end="next"):
        if b - a < p.plateau_min_s:
            continue
        sel = (t >= a) & (t <= b)
        level = float(np.median(y[sel]))
        if out and abs(out[-1][2] - level) < p.level_merge_deg:
            out[-1] = (out[-1][0], b, out[-1][2])  # a hold interrupted by a wobble
        else:
            out.append((a, b, level))
    return out


@dataclass(frozen=True)
class TableOneHold:
    """One held pitch level of :func:`table_one`: the hold (``level_deg``, ``start_s``, ``stop_s``),
    the samples averaged (``index``: (K,) sample indices, increasing: the hold less its settling and
    end trim, where the truth is finite) and the truth's mean roll and pitch and circular mean yaw over
    them, degrees.
    """

    level_deg: float
    start_s: float
    stop_s: float
    index: np.ndarray
    true_roll_deg: float
    true_pitch_deg: float
    true_yaw_deg: float


def table_one_holds(
    time_ns: np.ndarray,
    truth: Truth,
    *,
    schedule: Sequence[tuple[float, float, float]] | None = None,
    params: AnalysisParams | None = None,
) -> tuple[TableOneHold, ...]:
    """The holds of :func:`table_one` (what the truth alone decides; each filter's entries then come
    from :func:`table_one_entry`, one filter at a time). ``time_ns``: the estimates' (N,) times;
    ``schedule``, ``params``: as for :func:`table_one`. A hold with fewer than 2 samples is left out.
    """
    p = params or AnalysisParams()
    t = _t_s(time_ns)
    qt = np.asarray(truth.quat, dtype=float)
    if len(qt) != len(t):
        raise ReportError(
            "truth and estimate differ in length",
            where="table_one",
            expected=f"{len(t)} truth samples",
            found=str(len(qt)),
        )
    e_true = np.rad2deg(quat_to_euler(qt))
    holds = list(schedule) if schedule is not None else pitch_plateaus(t, e_true[:, 1], p)
    out = []
    finite = np.isfinite(qt).all(axis=1)
    for start, stop, level in holds:
        a = float(start) + p.plateau_settle_s
        sel = (t >= a) & (t <= float(stop) - p.plateau_trim_end_s) & finite
        if sel.sum() < 2:
            continue
        tr = e_true[sel]
        true_yaw = float(np.rad2deg(np.angle(np.mean(np.exp(1j * np.deg2rad(tr[:, 2]))))))
        out.append(
            TableOneHold(
                float(level),
                float(start),
                float(stop),
                np.flatnonzero(sel),
                float(np.mean(tr[:, 0])),
                float(np.mean(tr[:, 1])),
                true_yaw,
            )
        )
    return tuple(out)


def table_one_entry(name: str, o: Orientation, hold: TableOneHold) -> TableIEntry:
    """Filter ``name``'s entry (``o``: its estimate) at one hold of :func:`table_one_holds`: its mean
    angles and ±2σ over the hold's samples (the filter's own σ, else 2 × the spread), degrees.
    """
    sel = hold.index
    e = np.asarray(np.asarray(o.euler_deg)[sel], dtype=float)
    yaw = _unwrap_deg(e[:, 2])
    means = [
        float(np.nanmean(e[:, 0])),
        float(np.nanmean(e[:, 1])),
        float(_wrap_deg(np.nanmean(yaw))) if np.isfinite(yaw).any() else math.nan,
    ]
    sigma = None if o.sigma_deg is None else np.asarray(np.asarray(o.sigma_deg)[sel], dtype=float)
    if sigma is not None and np.isfinite(sigma).any():
        two = [float(2.0 * np.nanmean(sigma[:, i])) for i in range(3)]
        src = "filter"
    else:
        two = [
            float(2.0 * np.nanstd(e[:, 0])),
            float(2.0 * np.nanstd(e[:, 1])),
            float(2.0 * np.nanstd(yaw)) if np.isfinite(yaw).any() else math.nan,
        ]
        src = "spread"
    if not o.heading_available:
        means[2], two[2] = math.nan, math.nan
    return TableIEntry(
        name,
        means[0],
        means[1],
        means[2],
        two[0],
        two[1],
        two[2],
        float(_wrap_deg(means[2] - hold.true_yaw_deg)),
        src,
    )


def table_one_rows(
    holds: Sequence[TableOneHold], entries: Sequence[Sequence[TableIEntry]]
) -> tuple[TableIRow, ...]:
    """The rows of :func:`table_one` from its holds and each filter's entries at them (``entries``:
    one sequence per filter, in the filters' order, one entry per hold).
    """
    return tuple(
        TableIRow(
            h.level_deg,
            h.start_s,
            h.stop_s,
            h.true_roll_deg,
            h.true_pitch_deg,
            h.true_yaw_deg,
            tuple(f[k] for f in entries),
        )
        for k, h in enumerate(holds)
    )


def table_one(
    orientations: Mapping[str, Orientation],
    truth: Truth,
    *,
    schedule: Sequence[tuple[float, float, float]] | None = None,
    params: AnalysisParams | None = None,
) -> tuple[TableIRow, ...]:
    """The paper's Table I: per held pitch level, truth and each filter's mean estimate with ±2σ.

    Parameters
    ----------
    orientations : mapping name → Orientation
        Estimates on the same samples as ``truth``.
    truth : Truth
        ``quat`` (N, 4) wxyz sensor → ENU.
    schedule : sequence of (start_s, stop_s, pitch_deg), optional
        The protocol's holds (``paper_protocol_schedule``). When absent, holds are found from the truth
        pitch (:func:`pitch_plateaus`).
    params : AnalysisParams, optional

    Returns
    -------
    tuple of TableIRow
        One per hold, in time order; within each hold ``plateau_settle_s`` is dropped at the start and
        ``plateau_trim_end_s`` at the end. (:func:`table_one_holds`, then :func:`table_one_entry`
        per filter: the fuse-time report data computes each filter's entries right after its write.)
    """
    if not orientations:
        return ()
    first = next(iter(orientations.values()))
    holds = table_one_holds(first.time_ns, truth, schedule=schedule, params=params)
    return table_one_rows(holds, [[table_one_entry(k, o, h) for h in holds] for k, o in orientations.items()])


def filter_differences(
    orientations: Mapping[str, Orientation], reference: str
) -> tuple[FilterDifference, ...]:
    """Each filter against ``reference`` (no truth needed): Euler and BROAD-style differences
    (:func:`filter_difference` of each other filter, in order).
    """
    if reference not in orientations:
        raise ReportError(
            "reference filter not among the orientations",
            where="filter_differences",
            expected=", ".join(orientations),
            found=repr(reference),
        )
    ref = orientations[reference]
    return tuple(
        filter_difference(name, o, reference, ref) for name, o in orientations.items() if name != reference
    )


def filter_difference(
    name: str, o: Orientation, reference: str, ref: Orientation, *, block: int | None = None
) -> FilterDifference:
    """Filter ``name`` (estimate ``o``) against ``reference`` (``ref``): RMS, mean and max of the
    wrapped Euler differences (roll and yaw left out where either |pitch| > 89°, yaw without a
    heading in both) and of BROAD's total/heading/inclination of ``q_o ⊗ q_ref⁻¹``, over the samples
    where both quaternions are finite, degrees.

    Computed ``block`` samples at a time (default :data:`ERRORS_BLOCK`; element-wise, so the same
    numbers with any block: tests/reports/test_report_data_per_filter.py) into one (K,) series of a
    quantity at a time (the Euler ones) or the three BROAD ones: the arrays may be float32 (converted
    block by block) and no (N, 3) or (N, 4) float64 temporary is made. The three BROAD series live
    in an :class:`omotion._spill._Store` (a day's spilled: one of them in the process at a time).
    """
    n = len(o.quat)
    if np.shape(o.quat) != np.shape(ref.quat):
        raise ReportError(
            "filters differ in length",
            where=name,
            expected=str(np.shape(ref.quat)),
            found=str(np.shape(o.quat)),
        )
    block = ERRORS_BLOCK if block is None else max(1, int(block))
    heading = bool(o.heading_available and ref.heading_available)
    q, qr = np.asarray(o.quat), np.asarray(ref.quat)
    e, er = np.asarray(o.euler_deg), np.asarray(ref.euler_deg)
    ok = np.empty(n, dtype=bool)
    for a, b in blocks(q, qr, block=block):  # (each block's rows released after it: spilled records)
        ok[a:b] = np.isfinite(q[a:b]).all(axis=1) & np.isfinite(qr[a:b]).all(axis=1)
    m = int(ok.sum())
    every = m == n

    def parts(*arrays: np.ndarray):
        """(block's rows where both are finite, as float64) of each of ``arrays``, block by block
        (the rows read released after each block when the arrays are in a spilled store).
        """
        for a, b in blocks(*arrays, block=block):
            keep = ok[a:b]
            yield (a, [np.asarray(x[a:b] if every else x[a:b][keep], dtype=float) for x in arrays])

    lim = EULER_SINGULAR_PITCH_DEG
    rows = []
    for i, axis in enumerate(AXES):
        d = np.empty(m)
        pos = 0
        for _, (eb, erb) in parts(e, er):
            x = _wrap_deg(eb[:, i] - erb[:, i])
            if axis != "pitch":
                x = np.where((np.abs(erb[:, 1]) > lim) | (np.abs(eb[:, 1]) > lim), np.nan, x)
            d[pos : pos + len(x)] = x
            pos += len(x)
        if axis == "yaw" and not heading:
            d = np.full_like(d, np.nan)
        rows.append(_row(axis, d, own=True))
        del d
    # the three BROAD series made in one pass, each whole for its statistics (numpy's pairwise sums
    # of the whole series: exact), in a store of their own: spilled above SPILL_BYTES (a day's
    # three, 207 MB, leave the process as written; each comes back alone for its row)
    store = _Store({k: ((m,), np.dtype(np.float64)) for k in _BROAD})
    errs = store.arrays
    pos = 0
    for _, (qb, qrb) in parts(q, qr):
        part = orientation_errors_deg(qb, qrb)
        for k in _BROAD:
            errs[k][pos : pos + len(qb)] = part[k]
        store.release(pos, pos + len(qb))
        pos += len(qb)
    rows += _broad_rows_from(errs, heading, own=True)
    return FilterDifference(reference, name, tuple(rows))
