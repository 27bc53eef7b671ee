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
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..calibration.accelerometer import describe as describe_acc
from ..conventions import quat_to_euler
from ..errors import ReportError
from ..records import Calibration, Orientation, Recording
from .accuracy import (
    error_series,
    error_table,
    filter_differences,
    pitch_plateaus,
    table_one,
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
    g = np.asarray(recording.gyr, dtype=float)
    if calibration is not None:
        g = g - np.asarray(calibration.gyro_bias_rad_s, dtype=float).reshape(1, 3)
    return np.rad2deg(np.linalg.norm(g, axis=1))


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
    """
    p = params if params is not None else load_analysis_params()
    orientations = dict(orientations)
    main, ref = pick_filters(list(orientations))
    if main_filter is not None:
        if main_filter not in orientations:
            raise ReportError(
                "main filter not in the session", expected=", ".join(orientations), found=repr(main_filter)
            )
        main = main_filter
        ref = next((n for n in orientations if n != main), None)
    n = len(recording)
    for name, o in orientations.items():
        if len(o) != n:
            raise ReportError(
                "orientation length differs from the recording",
                where=f"filter {name}",
                expected=f"{n} samples",
                found=f"{len(o)}",
            )
    o = orientations[main]
    notes = []
    rom = range_of_motion(o)
    reps = None
    if rom:
        ax = main_axis(rom)
        reps = find_repetitions(
            recording.t_s,
            axis_angle_deg(o, ax),
            axis=ax,
            rate_dps=gyro_rate_dps(recording, calibration),
            params=p,
        )
    if not o.heading_available:
        notes.append(f"{main}: no heading (no magnetometer), yaw not shown")
    errors: list[ErrorTable] = []
    rows: tuple[TableIRow, ...] = ()
    truth = recording.truth
    if truth is not None and np.asarray(truth.quat).shape == (n, 4):
        series = error_series_deg or {}
        if truth_euler_deg is not None and np.shape(truth_euler_deg) == (n, 3):
            truth_e = np.asarray(truth_euler_deg, dtype=float)
        else:
            truth_e = np.rad2deg(quat_to_euler(np.asarray(truth.quat, float)))
        errors = [
            error_table(orientations[k], truth, series=series.get(k), truth_euler_deg=truth_e)
            for k in orientations
        ]
        if schedule is not None or _looks_like_protocol(recording, p, truth_e):
            rows = table_one(orientations, truth, schedule=schedule, params=p)
    # between filters only when there is no truth to compare with (the report shows them only then)
    diffs = filter_differences(orientations, main) if len(orientations) > 1 and not errors else ()
    return SessionAnalysis(
        info=recording.info,
        duration_s=recording.duration_s,
        sample_rate_hz=recording.sample_rate_hz,
        n_samples=n,
        main_filter=main,
        reference_filter=ref,
        filters=tuple(orientations),
        calibration=summarize_calibration(calibration, calibration_error),
        rom=rom,
        repetitions=reps,
        errors=tuple(errors),
        table_one=rows,
        differences=diffs,
        flags=quality_flags(recording, o),
        qc=recording.qc,
        provenance=dict(provenance or {}),
        notes=tuple(notes),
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
