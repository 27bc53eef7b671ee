"""What a report shows, computed (no plotting here).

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
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.signal import find_peaks

from ..calibration.accelerometer import describe as describe_acc
from ..conventions import EULER_SINGULAR_PITCH_DEG, NS_PER_S, orientation_errors_deg, quat_to_euler
from ..errors import ReportError
from ..ingest.raw import ROW_REMOVED_KINDS, ROW_REPAIRED_KINDS
from ..records import Calibration, FindingKind, Orientation, QCReport, Recording, Truth
from ..spans import spans_s

AXES = ("roll", "pitch", "yaw")


# --------------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AnalysisParams:
    """Parameters of the session analysis.

    Attributes
    ----------
    min_prominence_deg : float
        Smallest excursion counted as a repetition, degrees.
    rel_prominence : float
        A repetition must also reach this fraction of the axis' range of motion (0..1), so that
        tremor on a large movement is not counted.
    min_rep_period_s : float
        Shortest time between two repetition peaks, seconds.
    plateau_rate_dps : float
        Largest truth pitch rate, deg/s, for a sample to belong to a held pitch level (Table I).
    plateau_min_s : float
        Shortest hold counted as a pitch level, seconds.
    plateau_settle_s : float
        Time dropped at the start of each hold before averaging (filter settling), seconds.
    plateau_trim_end_s : float
        Time dropped at the end of each hold (the start of the next movement), seconds.
    level_merge_deg : float
        Holds whose truth pitch differ by less than this are the same level, degrees.
    """

    min_prominence_deg: float = 10.0
    rel_prominence: float = 0.3
    min_rep_period_s: float = 0.4
    plateau_rate_dps: float = 0.5
    plateau_min_s: float = 2.0
    plateau_settle_s: float = 1.0
    plateau_trim_end_s: float = 0.2
    level_merge_deg: float = 1.0

    def __post_init__(self) -> None:
        checks = {
            "min_prominence_deg": self.min_prominence_deg > 0,
            "rel_prominence": 0.0 <= self.rel_prominence < 1.0,
            "min_rep_period_s": self.min_rep_period_s > 0,
            "plateau_rate_dps": self.plateau_rate_dps > 0,
            "plateau_min_s": self.plateau_min_s > 0,
            "plateau_settle_s": self.plateau_settle_s >= 0,
            "plateau_trim_end_s": self.plateau_trim_end_s >= 0,
            "level_merge_deg": self.level_merge_deg > 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ReportError(
                    "invalid analysis parameter",
                    where=f"AnalysisParams.{name}",
                    expected="a positive value (rel_prominence in [0, 1))",
                    found=repr(getattr(self, name)),
                )


def load_analysis_params(path: str | None = None) -> AnalysisParams:
    """:class:`AnalysisParams` from the ``[analysis]`` table of ``path`` (required to exist when given) or
    of ``configs/reports.toml`` (built-in defaults when absent); unknown keys are an error."""
    from ..config import load_toml, reject_unknown_keys

    d = load_toml(path, required=True) if path is not None else load_toml("reports.toml")
    values = dict(d.get("analysis", {}))
    reject_unknown_keys(values, (f.name for f in dataclasses.fields(AnalysisParams)), where="reports.toml",
                        error=ReportError, section="[analysis]")
    return AnalysisParams(**values)


# --------------------------------------------------------------------------------------------------
# Result records
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AxisRange:
    """Range of motion on one axis, degrees; ``t_min_s``/``t_max_s`` where the extremes occur."""

    axis: str
    min_deg: float
    max_deg: float
    range_deg: float
    t_min_s: float
    t_max_s: float


@dataclass(frozen=True)
class Repetition:
    """One repetition: start (trough), peak, end (trough) in s; amplitude (prominence) in degrees;
    peak angular rate in deg/s over ``[start_s, end_s]``."""

    index: int
    start_s: float
    peak_s: float
    end_s: float
    amplitude_deg: float
    peak_rate_dps: float


@dataclass(frozen=True)
class RepetitionResult:
    """Repetitions found on ``axis``; ``rate_source`` says where the angular rate came from
    (``"gyroscope"``: norm of the bias-corrected gyroscope, or ``"angle"``: derivative of the angle)."""

    axis: str
    direction: int
    prominence_deg: float
    repetitions: tuple[Repetition, ...]
    rate_source: str

    @property
    def count(self) -> int:
        return len(self.repetitions)

    @property
    def mean_amplitude_deg(self) -> float:
        return float(np.mean([r.amplitude_deg for r in self.repetitions])) if self.repetitions else math.nan

    @property
    def max_peak_rate_dps(self) -> float:
        return float(max(r.peak_rate_dps for r in self.repetitions)) if self.repetitions else math.nan


@dataclass(frozen=True)
class ErrorRow:
    """RMSE, mean absolute and max error of one quantity, degrees."""

    quantity: str
    rmse_deg: float
    mean_abs_deg: float
    max_deg: float


@dataclass(frozen=True)
class ErrorTable:
    """Errors of one filter against truth on ``n_samples`` samples (movement phase where given).

    Rows: ``roll``, ``pitch``, ``yaw`` (wrapped Euler differences; roll/yaw excluded near the
    singularity |pitch| > 89°), then BROAD's ``total``, ``heading``, ``inclination``. Heading rows are
    NaN for a filter without heading.
    """

    filter: str
    truth_source: str
    n_samples: int
    rows: tuple[ErrorRow, ...]

    def row(self, quantity: str) -> ErrorRow:
        for r in self.rows:
            if r.quantity == quantity:
                return r
        raise KeyError(quantity)


@dataclass(frozen=True)
class TableIEntry:
    """One filter at one pitch level: mean estimate and its ±2σ, degrees.

    ``two_sigma_source`` is ``"filter"`` (mean of the filter's own 2σ over the hold) or ``"spread"``
    (2 × the standard deviation of the estimate over the hold, when the filter reports no σ).
    """

    filter: str
    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    roll_2sigma_deg: float
    pitch_2sigma_deg: float
    yaw_2sigma_deg: float
    yaw_error_deg: float
    two_sigma_source: str


@dataclass(frozen=True)
class TableIRow:
    """One held pitch level of the paper's protocol: truth and every filter's estimate."""

    level_deg: float
    start_s: float
    stop_s: float
    true_roll_deg: float
    true_pitch_deg: float
    true_yaw_deg: float
    entries: tuple[TableIEntry, ...]


@dataclass(frozen=True)
class FilterDifference:
    """Difference of ``other`` against ``reference`` (no truth): RMS and max per Euler angle, and BROAD's
    total/heading/inclination of ``q_other ⊗ q_reference⁻¹``, degrees."""

    reference: str
    other: str
    rows: tuple[ErrorRow, ...]


@dataclass(frozen=True)
class FlagSummary:
    """One quality flag: share of the recording's time and where (spans in s).

    ``source``: ``"ingest"`` (timestamps and ingest QC) or the filter name. ``count``: events (gaps,
    rows, spans).
    """

    name: str
    label: str
    source: str
    percent_time: float
    count: int
    spans_s: tuple[tuple[float, float], ...]
    detail: str = ""


@dataclass(frozen=True)
class CalibrationSummary:
    """What the report shows of the calibration (or why there is none)."""

    verdict: str
    reasons: tuple[str, ...]
    method: str
    field_ut: float
    norm_std_ut: float
    norm_std_pct: float
    residual_ut: float
    coverage_pct: float
    dip_std_deg: float
    samples_excluded: float
    gyro_bias_dps: tuple[float, float, float]
    error: str = ""
    accelerometer: str = ""  # one sentence: the accelerometer calibration, or why there is none


@dataclass(frozen=True)
class SessionAnalysis:
    """Everything a session report shows, computed."""

    info: Any
    duration_s: float
    sample_rate_hz: float
    n_samples: int
    main_filter: str
    reference_filter: str | None
    filters: tuple[str, ...]
    calibration: CalibrationSummary | None
    rom: tuple[AxisRange, ...]
    repetitions: RepetitionResult | None
    errors: tuple[ErrorTable, ...]
    table_one: tuple[TableIRow, ...]
    differences: tuple[FilterDifference, ...]
    flags: tuple[FlagSummary, ...]
    qc: QCReport
    provenance: dict[str, Any] = field(default_factory=dict)
    notes: tuple[str, ...] = ()


# --------------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------------


def _t_s(time_ns: np.ndarray) -> np.ndarray:
    time_ns = np.asarray(time_ns)
    return (time_ns - time_ns[0]) / NS_PER_S if len(time_ns) else np.zeros(0)


def _unwrap_deg(a_deg: np.ndarray) -> np.ndarray:
    """Unwrap an angle in degrees across ±180° (NaN kept), then shift by 360° so its median is in
    [-180, 180)."""
    a = np.asarray(a_deg, dtype=float)
    out = np.full_like(a, np.nan)
    ok = np.isfinite(a)
    if not ok.any():
        return out
    u = np.rad2deg(np.unwrap(np.deg2rad(a[ok])))
    med = float(np.median(u))
    u = u - 360.0 * np.round(med / 360.0)
    out[ok] = u
    return out


def _wrap_deg(a: np.ndarray) -> np.ndarray:
    """``a`` wrapped to [-180, 180) degrees (``(a + 180) mod 360 − 180``, with floor: faster than ``%``)."""
    a = np.asarray(a, dtype=float)
    w = a - 360.0 * np.floor((a + 180.0) / 360.0)
    # the division can round up just below a wrap point (a = 180 − ε → −180 − ε): put it back
    return np.where(w < -180.0, w + 360.0, w)


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x**2))) if x.size else math.nan


def _row(quantity: str, err: np.ndarray) -> ErrorRow:
    e = np.abs(np.asarray(err, dtype=float))
    e = e[np.isfinite(e)]
    if not e.size:
        return ErrorRow(quantity, math.nan, math.nan, math.nan)
    return ErrorRow(quantity, float(np.sqrt(np.mean(e**2))), float(np.mean(e)), float(np.max(e)))


# --------------------------------------------------------------------------------------------------
# Range of motion and repetitions
# --------------------------------------------------------------------------------------------------


def range_of_motion(orientation: Orientation, *, mask: np.ndarray | None = None) -> tuple[AxisRange, ...]:
    """Min, max and range of roll, pitch, yaw of one orientation estimate.

    Parameters
    ----------
    orientation : Orientation
        ``euler_deg`` (N, 3) roll, pitch, yaw in degrees. Angles are unwrapped across ±180° before the
        range is taken, so a turn through 180° is not a 360° range. Yaw is skipped when the filter has no
        heading; roll and yaw are skipped where |pitch| > 89° (singular).
    mask : (N,) bool, optional
        Samples to use (default all).

    Returns
    -------
    tuple of AxisRange
        One per available axis, in the order roll, pitch, yaw.
    """
    e = np.asarray(orientation.euler_deg, dtype=float)
    t = _t_s(orientation.time_ns)
    use = np.ones(len(e), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    singular = np.abs(e[:, 1]) > EULER_SINGULAR_PITCH_DEG
    out = []
    for i, axis in enumerate(AXES):
        if axis == "yaw" and not orientation.heading_available:
            continue
        a = e[:, i].copy()
        if axis != "pitch":
            a[singular] = np.nan
        a[~use] = np.nan
        u = _unwrap_deg(a)
        if not np.isfinite(u).any():
            continue
        imin, imax = int(np.nanargmin(u)), int(np.nanargmax(u))
        out.append(
            AxisRange(
                axis, float(u[imin]), float(u[imax]), float(u[imax] - u[imin]), float(t[imin]), float(t[imax])
            )
        )
    return tuple(out)


def axis_angle_deg(orientation: Orientation, axis: str) -> np.ndarray:
    """One Euler angle of an estimate, degrees (N,), unwrapped across ±180°; roll and yaw NaN where
    |pitch| > 89° (singular). The signal that ROM and repetitions are taken from."""
    i = AXES.index(axis)
    a = np.asarray(orientation.euler_deg, dtype=float)[:, i].copy()
    if axis != "pitch":
        a[np.abs(np.asarray(orientation.euler_deg, dtype=float)[:, 1]) > EULER_SINGULAR_PITCH_DEG] = np.nan
    return _unwrap_deg(a)


def main_axis(rom: Sequence[AxisRange]) -> str:
    """The axis with the largest range of motion (the movement's main axis)."""
    if not rom:
        raise ReportError(
            "no axis has a range of motion", expected="at least one finite angle", found="all NaN"
        )
    return max(rom, key=lambda r: r.range_deg).axis


def find_repetitions(
    t_s: np.ndarray,
    angle_deg: np.ndarray,
    *,
    axis: str = "angle",
    rate_dps: np.ndarray | None = None,
    params: AnalysisParams | None = None,
) -> RepetitionResult:
    """Repetitions of a movement on one axis and the peak angular rate in each.

    Peaks are excursions away from the rest position (the side of the median with the larger
    excursion), found with :func:`scipy.signal.find_peaks`, prominence ≥ max(``min_prominence_deg``,
    ``rel_prominence`` × range) and peaks at least ``min_rep_period_s`` apart. A repetition spans from
    the lowest point before its peak to the lowest point after it (bounded by the neighbouring peaks).

    Parameters
    ----------
    t_s : (N,) float
        Time, s.
    angle_deg : (N,) float
        The angle on the movement axis, degrees (unwrapped; NaN allowed and interpolated over).
    axis : str
        Name of the axis (for the record).
    rate_dps : (N,) float, optional
        Angular rate magnitude, deg/s (e.g. the norm of the bias-corrected gyroscope). When absent the
        rate is the absolute time derivative of ``angle_deg``.
    params : AnalysisParams, optional

    Returns
    -------
    RepetitionResult
    """
    p = params or AnalysisParams()
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(angle_deg, dtype=float)
    if t.shape != x.shape or t.ndim != 1:
        raise ReportError(
            "time and angle must be 1-D arrays of one length",
            where="find_repetitions",
            expected="(N,) and (N,)",
            found=f"{t.shape} and {x.shape}",
        )
    ok = np.isfinite(x)
    if ok.sum() < 3:
        return RepetitionResult(axis, 1, math.nan, (), "none")
    if not ok.all():
        x = np.interp(t, t[ok], x[ok])
    if rate_dps is None:
        rate = np.abs(np.gradient(x, t))
        rate_source = "angle"
    else:
        rate = np.abs(np.asarray(rate_dps, dtype=float))
        if rate.shape != x.shape:
            raise ReportError(
                "angular rate must have one value per sample",
                where="find_repetitions",
                expected=str(x.shape),
                found=str(rate.shape),
            )
        rate_source = "gyroscope"
    med = float(np.median(x))
    direction = 1 if (np.max(x) - med) >= (med - np.min(x)) else -1
    y = direction * x
    rng = float(np.max(x) - np.min(x))
    prominence = max(p.min_prominence_deg, p.rel_prominence * rng)
    period = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    distance = max(1, int(round(p.min_rep_period_s / period)))
    peaks, props = find_peaks(y, prominence=prominence, distance=distance)
    reps = []
    for k, pk in enumerate(peaks):
        lo = peaks[k - 1] if k > 0 else 0
        hi = peaks[k + 1] if k + 1 < len(peaks) else len(y) - 1
        start = lo + int(np.argmin(y[lo : pk + 1]))
        end = pk + int(np.argmin(y[pk : hi + 1]))
        peak_rate = float(np.nanmax(rate[start : end + 1])) if end >= start else math.nan
        reps.append(
            Repetition(
                k + 1, float(t[start]), float(t[pk]), float(t[end]), float(props["prominences"][k]), peak_rate
            )
        )
    return RepetitionResult(axis, direction, float(prominence), tuple(reps), rate_source)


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
    return _broad_rows_from(orientation_errors_deg(q_est, q_ref), heading)


def _broad_rows_from(errs: Mapping[str, np.ndarray], heading: bool) -> list[ErrorRow]:
    rows = []
    for name in _BROAD:
        e = errs[name]
        if name != "inclination" and not heading:
            e = np.full_like(e, np.nan)
        rows.append(_row(name, e))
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
    errs = orientation_errors_deg(np.asarray(orientation.quat, float), np.asarray(truth.quat, float))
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
        ``plateau_trim_end_s`` at the end.
    """
    p = params or AnalysisParams()
    if not orientations:
        return ()
    first = next(iter(orientations.values()))
    t = _t_s(first.time_ns)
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
    rows = []
    for start, stop, level in holds:
        a = float(start) + p.plateau_settle_s
        sel = (t >= a) & (t <= float(stop) - p.plateau_trim_end_s) & np.isfinite(qt).all(axis=1)
        if sel.sum() < 2:
            continue
        tr = e_true[sel]
        true_yaw = float(np.rad2deg(np.angle(np.mean(np.exp(1j * np.deg2rad(tr[:, 2]))))))
        entries = []
        for name, o in orientations.items():
            e = np.asarray(o.euler_deg, dtype=float)[sel]
            yaw = _unwrap_deg(e[:, 2])
            means = [
                float(np.nanmean(e[:, 0])),
                float(np.nanmean(e[:, 1])),
                float(_wrap_deg(np.nanmean(yaw))) if np.isfinite(yaw).any() else math.nan,
            ]
            if o.sigma_deg is not None and np.isfinite(np.asarray(o.sigma_deg)[sel]).any():
                two = [float(2.0 * np.nanmean(np.asarray(o.sigma_deg, float)[sel][:, i])) for i in range(3)]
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
            entries.append(
                TableIEntry(
                    name,
                    means[0],
                    means[1],
                    means[2],
                    two[0],
                    two[1],
                    two[2],
                    float(_wrap_deg(means[2] - true_yaw)),
                    src,
                )
            )
        rows.append(
            TableIRow(
                float(level),
                float(start),
                float(stop),
                float(np.mean(tr[:, 0])),
                float(np.mean(tr[:, 1])),
                true_yaw,
                tuple(entries),
            )
        )
    return tuple(rows)


def filter_differences(
    orientations: Mapping[str, Orientation], reference: str
) -> tuple[FilterDifference, ...]:
    """Each filter against ``reference`` (no truth needed): Euler and BROAD-style differences."""
    if reference not in orientations:
        raise ReportError(
            "reference filter not among the orientations",
            where="filter_differences",
            expected=", ".join(orientations),
            found=repr(reference),
        )
    ref = orientations[reference]
    out = []
    for name, o in orientations.items():
        if name == reference:
            continue
        q, qr = np.asarray(o.quat, float), np.asarray(ref.quat, float)
        if q.shape != qr.shape:
            raise ReportError(
                "filters differ in length", where=name, expected=str(qr.shape), found=str(q.shape)
            )
        ok = np.isfinite(q).all(axis=1) & np.isfinite(qr).all(axis=1)
        heading = bool(o.heading_available and ref.heading_available)
        e, er = np.asarray(o.euler_deg, float), np.asarray(ref.euler_deg, float)
        if not ok.all():  # (no copies in the usual all-finite case)
            q, qr, e, er = q[ok], qr[ok], e[ok], er[ok]
        rows = _euler_error_rows(e, er, heading) + _broad_rows(q, qr, heading)
        out.append(FilterDifference(reference, name, tuple(rows)))
    return tuple(out)


# --------------------------------------------------------------------------------------------------
# Quality flags
# --------------------------------------------------------------------------------------------------

#: ingest QC kinds whose rows were dropped / kept with a repair (the ingest reader's tables; "skipped_row"
#: and "repaired_row" are the generic kinds other readers may use).
_SKIP_KINDS = tuple(sorted(ROW_REMOVED_KINDS | {FindingKind.SKIPPED_ROW, FindingKind.BLANK_LINE}))
_REPAIR_KINDS = tuple(sorted(ROW_REPAIRED_KINDS | {FindingKind.REPAIRED_ROW}))

_ORIENTATION_FLAGS = {
    "mag_disturbed": "magnetic disturbance",
    "acc_rejected": "acceleration rejected",
    "rest": "at rest",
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
    t = recording.t_s
    n = len(t)
    dur = recording.duration_s
    out: list[FlagSummary] = []
    # gaps from the timestamps themselves (independent of how ingest recorded them)
    if n > 2:
        dt = np.diff(recording.time_ns).astype(float)
        med = float(np.median(dt))
        big = np.flatnonzero(dt > 1.5 * med)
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
            100.0 * (sat_samples or sat_count) / n if n else 0.0,
            sat_count,
            sat_spans,
        )
    )
    skipped = max(0, qc.rows_skipped)
    sk_spans, _, _ = finding_spans(_SKIP_KINDS)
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
    repaired = [f for f in qc.findings if f.kind in _REPAIR_KINDS or "repair" in f.kind]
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
            spans = spans_s(t, m, end="next")
            out.append(
                FlagSummary(
                    name, label, orientation.filter, 100.0 * float(m.mean()) if n else 0.0, len(spans), spans
                )
            )
    return tuple(out)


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
    met = dict(m.metrics) if m is not None else {}

    def g(k: str) -> float:
        v = met.get(k)
        return float(v) if isinstance(v, int | float) else math.nan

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
    """The main filter (ours: ``paper``, or ``omotion`` in a file from before the rename, else
    ``smoother``, else the first) and the reference shown beside it (the first other one)."""
    names = list(names)
    if not names:
        raise ReportError(
            "the session has no orientation estimate",
            expected="at least one /orientation/<filter> topic",
            found="none",
        )
    main = next((n for n in ("paper", "omotion", "smoother") if n in names), names[0])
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
    diffs = filter_differences(orientations, main) if len(orientations) > 1 else ()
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
    degrees) holds at least three distinct pitch levels beyond ±5° (the paper's protocol)."""
    act = (recording.info.activity or "").lower() + " " + (recording.info.session or "").lower()
    if "protocol" in act or "table" in act:
        return True
    holds = pitch_plateaus(recording.t_s, np.asarray(truth_euler_deg, dtype=float)[:, 1], p)
    levels = {round(h[2]) for h in holds if abs(h[2]) > 5.0}
    return len(levels) >= 3
