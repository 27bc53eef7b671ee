"""What a report shows, computed (no plotting here): the entry point and the whole-session analysis.

Everything returned is a frozen dataclass; angles in degrees (display edge, DESIGN §3), times in
seconds since the first sample of the recording.

* :func:`range_of_motion`: per-axis min, max and range of roll, pitch, yaw (unwrapped).
* :func:`find_repetitions`: repetitions of a movement on one axis (``scipy.signal.find_peaks`` with a
  prominence threshold) and the peak angular rate in each.
* :func:`error_table`: RMSE/max per Euler angle and BROAD's total/heading/inclination errors against truth.
* :func:`table_one`: the paper's Table I layout, estimate vs truth per pitch level with ±2σ.
* :func:`filter_differences`: between-filter differences when there is no truth.
* :func:`quality_flags`: gaps, saturation, repaired/skipped rows, magnetic disturbance and acceleration
  rejection as % of time and as spans.
* :func:`analyze_session`: all of the above for one fused session.

The pieces live apart, one concern per module (issue 10 item 9), and are all importable from here:
:mod:`.analysis_types` (parameters, result records, angle helpers), :mod:`.motion` (range of motion,
repetitions), :mod:`.accuracy` (errors against truth, Table I, between filters), :mod:`.flags`
(quality flags). This module keeps the calibration summary and :func:`analyze_session`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._spill import release_rows
from ..calibration.accelerometer import describe as describe_acc
from ..conventions import quat_to_euler
from ..errors import ReportError
from ..records import Calibration, Orientation, Recording
from .accuracy import (
    TableOneHold,
    error_series,
    error_table,
    filter_difference,
    filter_differences,
    pitch_plateaus,
    table_one,
    table_one_entry,
    table_one_holds,
    table_one_rows,
)
from .analysis_types import (
    AXES,
    AnalysisParams,
    AxisRange,
    CalibrationSummary,
    ErrorRow,
    ErrorTable,
    FilterDifference,
    FlagSummary,
    Repetition,
    RepetitionResult,
    SessionAnalysis,
    TableIEntry,
    TableIRow,
    load_analysis_params,
)
from .flags import (
    quality_flags,
)
from .motion import (
    axis_angle_deg,
    find_repetitions,
    main_axis,
    range_of_motion,
)

__all__ = [
    "AXES",
    "AnalysisParams",
    "AxisRange",
    "CalibrationSummary",
    "ErrorRow",
    "ErrorTable",
    "FilterDifference",
    "FlagSummary",
    "Repetition",
    "RepetitionResult",
    "SessionAnalysis",
    "TableIEntry",
    "TableIRow",
    "analyze_session",
    "axis_angle_deg",
    "error_series",
    "error_table",
    "filter_differences",
    "find_repetitions",
    "gyro_rate_dps",
    "gyro_rate_of",
    "load_analysis_params",
    "main_axis",
    "pick_filters",
    "pitch_plateaus",
    "quality_flags",
    "range_of_motion",
    "summarize_calibration",
    "table_one",
]


# --------------------------------------------------------------------------------------------------
# Calibration and the whole session
# --------------------------------------------------------------------------------------------------


def summarize_calibration(calibration: Calibration | None, error: str = "") -> CalibrationSummary | None:
    """The numbers the report shows of a calibration; ``error`` is why it could not be made, if so."""
    if calibration is None:
        if not error:
            return None
        return CalibrationSummary(
            "fail",
            (error,),
            "none",
            math.nan,
            math.nan,
            math.nan,
            math.nan,
            math.nan,
            math.nan,
            math.nan,
            (math.nan,) * 3,
            error=error,
        )
    m = calibration.mag

    def g(k: str) -> float:  # a metric the record does not have is NaN (shown as a dash)
        v = getattr(m.metrics, k) if m is not None else None
        return math.nan if v is None else float(v)

    bias = np.rad2deg(np.asarray(calibration.gyro_bias_rad_s, dtype=float).reshape(-1))
    bias3 = tuple(float(b) for b in (list(bias) + [math.nan] * 3)[:3])
    return CalibrationSummary(
        str(calibration.gate.verdict),
        tuple(str(r) for r in calibration.gate.reasons),
        m.method if m is not None else "none",
        float(m.field_ut) if m is not None else math.nan,
        g("norm_std_ut"),
        g("norm_std_pct"),
        g("residual_ut"),
        g("coverage_pct"),
        g("dip_std_deg"),
        g("samples_excluded"),
        bias3,
        accelerometer=describe_acc(calibration),
    )


def gyro_rate_dps(recording: Recording, calibration: Calibration | None = None) -> np.ndarray:
    """Norm of the (bias-corrected when known) gyroscope, deg/s, (N,)."""
    return gyro_rate_of(recording, calibration)(0, len(recording))


def gyro_rate_of(
    recording: Recording, calibration: Calibration | None = None
) -> Callable[[int, int], np.ndarray]:
    """``rate(lo, hi)``: :func:`gyro_rate_dps` of samples ``lo .. hi - 1`` (deg/s, (hi - lo,)), from
    those rows of the gyroscope only: element-wise and each row's norm from its own three values
    (``np.linalg.norm(axis=1)``: the row's squares summed in order), so the rows of the whole rate
    (tests/reports/test_report_side_memory.py); what the repetitions' peak rates read.
    """
    bias = None
    if calibration is not None:
        bias = np.asarray(calibration.gyro_bias_rad_s, dtype=float).reshape(1, 3)

    def rate(lo: int, hi: int) -> np.ndarray:
        g = np.asarray(recording.gyr[lo:hi], dtype=float)
        release_rows(recording.gyr, lo, hi)  # a spilled recording's rows: out of memory again
        if bias is not None:
            g = g - bias
        return np.rad2deg(np.linalg.norm(g, axis=1))

    return rate


def pick_filters(names: Sequence[str]) -> tuple[str, str | None]:
    """The main filter and the reference shown beside it: the first filter (the fused file's main one,
    written first: ``omotion run``/``fuse``'s first ``--filter``, the one whose ``/state`` is kept)
    and the first other one.
    """
    names = list(names)
    if not names:
        raise ReportError(
            "the session has no orientation estimate",
            expected="at least one /orientation/<filter> topic",
            found="none",
        )
    main = names[0]
    ref = next((n for n in names if n != main), None)
    return main, ref


@dataclass(frozen=True)
class TruthContext:
    """What the truth alone decides for a session's analysis (computed once, before any filter):
    ``truth`` (the recording's), ``euler_deg`` its angles (N, 3) degrees, ``holds`` Table I's
    (:func:`~omotion.reports.accuracy.table_one_holds`; None when the session is no protocol).
    """

    truth: Any
    euler_deg: np.ndarray
    holds: tuple[TableOneHold, ...] | None


@dataclass(frozen=True)
class MainResult:
    """What the main filter's estimate gives on its own: range of motion, repetitions, quality flags,
    notes (:func:`main_result`).
    """

    rom: tuple[AxisRange, ...]
    repetitions: RepetitionResult | None
    flags: tuple[FlagSummary, ...]
    notes: tuple[str, ...]


@dataclass(frozen=True)
class FilterResult:
    """What one filter's estimate gives (:func:`filter_result`): its error table against the truth
    and its Table I entries (with truth), its difference to the main filter (without truth, a filter
    other than the main one).
    """

    name: str
    n_samples: int
    error: ErrorTable | None
    table_one: tuple[TableIEntry, ...]
    difference: FilterDifference | None


def truth_context(
    recording: Recording,
    time_ns: np.ndarray,
    *,
    params: AnalysisParams,
    schedule: Sequence[tuple[float, float, float]] | None = None,
    truth_euler_deg: np.ndarray | None = None,
) -> TruthContext | None:
    """The session's :class:`TruthContext` (None without a truth of one quaternion per sample);
    ``time_ns``: the estimates' times (the first filter's); ``schedule``, ``truth_euler_deg``: as for
    :func:`analyze_session`.
    """
    n = len(recording)
    truth = recording.truth
    if truth is None or np.asarray(truth.quat).shape != (n, 4):
        return None
    if truth_euler_deg is not None and np.shape(truth_euler_deg) == (n, 3):
        truth_e = np.asarray(truth_euler_deg, dtype=float)
    else:
        truth_e = np.rad2deg(quat_to_euler(np.asarray(truth.quat, float)))
    holds = None
    if schedule is not None or _looks_like_protocol(recording, params, truth_e):
        holds = table_one_holds(time_ns, truth, schedule=schedule, params=params)
    return TruthContext(truth, truth_e, holds)


def check_length(name: str, o: Orientation, n: int) -> None:
    """A ReportError unless filter ``name``'s estimate ``o`` has the recording's ``n`` samples."""
    if len(o) != n:
        raise ReportError(
            "orientation length differs from the recording",
            where=f"filter {name}",
            expected=f"{n} samples",
            found=f"{len(o)}",
        )


def main_result(
    recording: Recording,
    name: str,
    o: Orientation,
    calibration: Calibration | None,
    params: AnalysisParams,
    *,
    angle_deg: Callable[[str], np.ndarray] | None = None,
) -> MainResult:
    """The main filter's own part of the analysis (``name``, its estimate ``o``). ``angle_deg``:
    the movement axis' angle (:func:`axis_angle_deg` of ``o``) when the caller keeps it (for the
    range-of-motion figure).
    """
    rom = range_of_motion(o)
    flags = quality_flags(recording, o)  # (before the repetitions: the angle is not held yet)
    reps = None
    if rom:
        ax = main_axis(rom)
        # the times from time_ns where needed and the gyroscope's rate on each repetition's rows
        # only: no (N,) time or (N, 3) float64 gyroscope held (the same numbers)
        reps = find_repetitions(
            None,
            angle_deg(ax) if angle_deg is not None else axis_angle_deg(o, ax),
            axis=ax,
            time_ns=recording.time_ns,
            rate_of=gyro_rate_of(recording, calibration),
            params=params,
        )
    notes = () if o.heading_available else (f"{name}: no heading (no magnetometer), yaw not shown",)
    return MainResult(rom, reps, flags, notes)


def filter_result(
    name: str,
    o: Orientation,
    truth: TruthContext | None,
    *,
    series: Mapping[str, np.ndarray] | None = None,
    main: tuple[str, Orientation] | None = None,
) -> FilterResult:
    """One filter's part of the analysis (``name``, its estimate ``o``): with ``truth``, its error
    table (``series``: its :func:`error_series` when already computed) and Table I entries; without,
    its difference to ``main`` ((name, estimate) of the main filter; None for the main filter
    itself). The records of the other filters are not needed: the fuse-time report data calls this
    right after each filter's write, with the main filter's record and this one's held.
    """
    error = difference = None
    entries: tuple[TableIEntry, ...] = ()
    if truth is not None:
        error = error_table(o, truth.truth, series=series, truth_euler_deg=truth.euler_deg)
        if truth.holds is not None:
            entries = tuple(table_one_entry(name, o, h) for h in truth.holds)
    elif main is not None and main[0] != name:
        difference = filter_difference(name, o, main[0], main[1])
    return FilterResult(name, len(o), error, entries, difference)


def assemble_analysis(
    recording: Recording,
    main: str,
    mine: MainResult,
    results: Sequence[FilterResult],
    truth: TruthContext | None,
    calibration: Calibration | None = None,
    *,
    provenance: Mapping[str, Any] | None = None,
    calibration_error: str = "",
) -> SessionAnalysis:
    """The :class:`SessionAnalysis` of the main filter's part and every filter's (``results``, in the
    filters' order, the main one among them).
    """
    names = [r.name for r in results]
    ref = next((k for k in names if k != main), None)
    rows: tuple[TableIRow, ...] = ()
    if truth is not None and truth.holds is not None:
        rows = table_one_rows(truth.holds, [r.table_one for r in results])
    errors = tuple(r.error for r in results if r.error is not None)
    # between filters only when there is no truth to compare with (the report shows them only then)
    diffs = tuple(r.difference for r in results if r.difference is not None) if not errors else ()
    return SessionAnalysis(
        info=recording.info,
        duration_s=recording.duration_s,
        sample_rate_hz=recording.sample_rate_hz,
        n_samples=len(recording),
        main_filter=main,
        reference_filter=ref,
        filters=tuple(names),
        calibration=summarize_calibration(calibration, calibration_error),
        rom=mine.rom,
        repetitions=mine.repetitions,
        errors=errors,
        table_one=rows,
        differences=diffs,
        flags=mine.flags,
        qc=recording.qc,
        provenance=dict(provenance or {}),
        notes=mine.notes,
    )


def analyze_session(
    recording: Recording,
    orientations: Mapping[str, Orientation],
    calibration: Calibration | None = None,
    *,
    provenance: Mapping[str, Any] | None = None,
    schedule: Sequence[tuple[float, float, float]] | None = None,
    calibration_error: str = "",
    main_filter: str | None = None,
    params: AnalysisParams | None = None,
    error_series_deg: Mapping[str, Mapping[str, np.ndarray]] | None = None,
    truth_euler_deg: np.ndarray | None = None,
) -> SessionAnalysis:
    """Compute everything a session report shows.

    Parameters
    ----------
    recording : Recording
        The session (N samples); ``truth`` used when present.
    orientations : mapping name → Orientation
        Every filter's estimate on the recording's N samples.
    calibration : Calibration, optional
    provenance : mapping, optional
        Shown in the appendix.
    schedule : sequence of (start_s, stop_s, pitch_deg), optional
        The paper protocol's holds for Table I.
    calibration_error : str
        Why there is no calibration (shown instead of it).
    main_filter : str, optional
        Defaults to :func:`pick_filters`.
    params : AnalysisParams, optional
    error_series_deg : mapping filter → mapping {"total", "heading", "inclination"} → (N,) degrees
        Each filter's :func:`error_series` against the truth when the caller already computed them
        (e.g. for the error figure): reused instead of recomputed. Optional; same result.
    truth_euler_deg : (N, 3) float, optional
        ``quat_to_euler(truth.quat)`` in degrees when the caller already computed it (reused).

    The parts computed are :func:`main_result` (the main filter alone) and :func:`filter_result` of
    every filter (it alone, or it and the main one), put together by :func:`assemble_analysis`: the
    fuse-time report data (:mod:`omotion.mcap.report_cache`) calls the same functions one filter at
    a time as the filters are written.
    """
    p = params if params is not None else load_analysis_params()
    orientations = dict(orientations)
    main, _ = pick_filters(list(orientations))
    if main_filter is not None:
        if main_filter not in orientations:
            raise ReportError(
                "main filter not in the session", expected=", ".join(orientations), found=repr(main_filter)
            )
        main = main_filter
    n = len(recording)
    for name, o in orientations.items():
        check_length(name, o, n)
    o = orientations[main]
    mine = main_result(recording, main, o, calibration, p)
    first = next(iter(orientations.values()))
    truth = truth_context(
        recording, first.time_ns, params=p, schedule=schedule, truth_euler_deg=truth_euler_deg
    )
    series = error_series_deg or {}
    results = [
        filter_result(k, v, truth, series=series.get(k), main=(main, o) if len(orientations) > 1 else None)
        for k, v in orientations.items()
    ]
    return assemble_analysis(
        recording,
        main,
        mine,
        results,
        truth,
        calibration,
        provenance=provenance,
        calibration_error=calibration_error,
    )


def _looks_like_protocol(recording: Recording, p: AnalysisParams, truth_euler_deg: np.ndarray) -> bool:
    """True when the session is named a protocol/table one, or the truth (``truth_euler_deg`` (N, 3)
    degrees) holds at least three distinct pitch levels beyond ±5° (the paper's protocol).
    """
    act = (recording.info.activity or "").lower() + " " + (recording.info.session or "").lower()
    if "protocol" in act or "table" in act:
        return True
    holds = pitch_plateaus(recording.t_s, np.asarray(truth_euler_deg, dtype=float)[:, 1], p)
    levels = {round(h[2]) for h in holds if abs(h[2]) > 5.0}
    return len(levels) >= 3
