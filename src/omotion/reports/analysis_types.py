"""The report analysis's parameters, result records and shared angle helpers.

Split from :mod:`omotion.reports.analysis` (issue 10 item 9): the records every analysis module
returns, in one place, so the computing modules import them without a cycle.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..conventions import NS_PER_S
from ..errors import ReportError
from ..records import QCReport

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
    of ``configs/reports.toml`` (built-in defaults when absent); unknown keys are an error.
    """
    from ..config import load_toml, reject_unknown_keys

    d = load_toml(path, required=True) if path is not None else load_toml("reports.toml")
    values = dict(d.get("analysis", {}))
    reject_unknown_keys(
        values,
        (f.name for f in dataclasses.fields(AnalysisParams)),
        where="reports.toml",
        error=ReportError,
        section="[analysis]",
    )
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
    peak angular rate in deg/s over ``[start_s, end_s]``.
    """

    index: int
    start_s: float
    peak_s: float
    end_s: float
    amplitude_deg: float
    peak_rate_dps: float


@dataclass(frozen=True)
class RepetitionResult:
    """Repetitions found on ``axis``; ``rate_source`` says where the angular rate came from
    (``"gyroscope"``: norm of the bias-corrected gyroscope, or ``"angle"``: derivative of the angle).
    """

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
    total/heading/inclination of ``q_other ⊗ q_reference⁻¹``, degrees.
    """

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


#: The parts of a :class:`SessionAnalysis` computed from the samples (what :func:`computed_to_dict`
#: keeps); the others come from the file's metadata (session, QC, calibration, provenance).
COMPUTED_FIELDS = (
    "duration_s",
    "sample_rate_hz",
    "n_samples",
    "main_filter",
    "reference_filter",
    "filters",
    "rom",
    "repetitions",
    "errors",
    "table_one",
    "differences",
    "flags",
    "notes",
)


def computed_to_dict(a: SessionAnalysis) -> dict[str, Any]:
    """The computed parts of ``a`` (:data:`COMPUTED_FIELDS`) as plain JSON values (floats exactly: a
    JSON number written by Python reads back as the same float; NaN as NaN).
    """
    import dataclasses

    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple | list):
            return [plain(x) for x in v]
        if isinstance(v, bool | np.bool_):
            return bool(v)
        if isinstance(v, int | np.integer):
            return int(v)
        if isinstance(v, float | np.floating):
            return float(v)
        return v

    return {k: plain(getattr(a, k)) for k in COMPUTED_FIELDS}


def computed_from_dict(d: dict[str, Any]) -> dict[str, Any]:
    """The inverse of :func:`computed_to_dict`: keyword arguments of :class:`SessionAnalysis` (the
    records rebuilt; a missing or malformed part raises KeyError, TypeError or ValueError).
    """

    def rows(x: Any) -> tuple[ErrorRow, ...]:
        return tuple(ErrorRow(**r) for r in x)

    reps = d["repetitions"]
    return {
        "duration_s": float(d["duration_s"]),
        "sample_rate_hz": float(d["sample_rate_hz"]),
        "n_samples": int(d["n_samples"]),
        "main_filter": str(d["main_filter"]),
        "reference_filter": None if d["reference_filter"] is None else str(d["reference_filter"]),
        "filters": tuple(str(x) for x in d["filters"]),
        "rom": tuple(AxisRange(**r) for r in d["rom"]),
        "repetitions": None
        if reps is None
        else RepetitionResult(**{**reps, "repetitions": tuple(Repetition(**r) for r in reps["repetitions"])}),
        "errors": tuple(ErrorTable(**{**e, "rows": rows(e["rows"])}) for e in d["errors"]),
        "table_one": tuple(
            TableIRow(**{**r, "entries": tuple(TableIEntry(**x) for x in r["entries"])})
            for r in d["table_one"]
        ),
        "differences": tuple(FilterDifference(**{**x, "rows": rows(x["rows"])}) for x in d["differences"]),
        "flags": tuple(
            FlagSummary(**{**f, "spans_s": tuple((float(a), float(b)) for a, b in f["spans_s"])})
            for f in d["flags"]
        ),
        "notes": tuple(str(x) for x in d["notes"]),
    }


# --------------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------------


def _t_s(time_ns: np.ndarray) -> np.ndarray:
    time_ns = np.asarray(time_ns)
    return (time_ns - time_ns[0]) / NS_PER_S if len(time_ns) else np.zeros(0)


def _unwrap_deg(a_deg: np.ndarray, *, own: bool = False) -> np.ndarray:
    """Unwrap an angle in degrees across ±180° (NaN kept), then shift by 360° so its median is in
    [-180, 180).

    ``np.unwrap``'s arithmetic on the finite samples, done in place on their one compacted copy
    (:func:`_unwrap_in_place`): the same numbers bit for bit with ~3 float64 arrays of the angle
    instead of ~7 (tests/reports/test_report_cache_per_filter.py). ``own``: ``a_deg`` is a float64
    array the caller gives away: the result is written into it (non-finite samples NaN) and, when
    every sample is finite, unwrapped in place without the copy (the same numbers).
    """
    a = np.asarray(a_deg, dtype=float)
    own = own and a is a_deg and a.flags.c_contiguous and a.flags.writeable
    ok = np.isfinite(a)
    if not ok.any():
        return np.full_like(a, np.nan)
    every = own and bool(ok.all())
    u = a if every else a[ok]  # a copy unless given away whole: converted and unwrapped in place
    np.deg2rad(u, out=u)
    _unwrap_in_place(u)
    np.rad2deg(u, out=u)
    med = _median(u)  # (np.median's value without its copy of u)
    u -= 360.0 * np.round(med / 360.0)
    if every:
        return u
    out = a if own else np.full_like(a, np.nan)
    if own:
        out[~ok] = np.nan
    out[ok] = u
    return out


#: Samples per block of :func:`_unwrap_in_place`.
UNWRAP_BLOCK = 1 << 16


def _unwrap_in_place(p: np.ndarray, block: int = UNWRAP_BLOCK) -> None:
    """``p[:] = np.unwrap(p)`` (radians, period 2π), ``block`` samples at a time: ``np.unwrap``'s own
    steps (difference, ``mod``, the ±π boundary rule, the correction's cumulative sum, carried from
    block to block as the sequential sum it is), so the same numbers bit for bit, with one block's
    temporaries instead of five arrays of ``p``'s length. ``p``: (N,) float64, C-contiguous.
    """
    period = 2 * np.pi
    interval_high = period / 2
    interval_low = -interval_high
    discont = period / 2
    n = len(p)
    if n < 2:
        return
    prev = p[0].copy()  # the original value before each block (the block before it is unwrapped)
    carry = None
    for lo in range(1, n, max(1, int(block))):
        cur = p[lo : lo + block]
        dd = np.empty(len(cur))
        dd[0] = cur[0] - prev
        np.subtract(cur[1:], cur[:-1], out=dd[1:])
        prev = cur[-1].copy()
        ddmod = np.mod(dd - interval_low, period) + interval_low
        np.copyto(ddmod, interval_high, where=(ddmod == interval_low) & (dd > 0))
        ph_correct = ddmod - dd
        np.copyto(ph_correct, 0, where=abs(dd) < discont)
        if carry is not None:
            ph_correct[0] = carry + ph_correct[0]  # the sum so far, then this block's terms in order
        np.cumsum(ph_correct, out=ph_correct)
        carry = ph_correct[-1].copy()
        cur += ph_correct


def _wrap_deg(a: np.ndarray) -> np.ndarray:
    """``a`` wrapped to [-180, 180) degrees (``(a + 180) mod 360 − 180``, with floor: faster than ``%``)."""
    a = np.asarray(a, dtype=float)
    w = a - 360.0 * np.floor((a + 180.0) / 360.0)
    # the division can round up just below a wrap point (a = 180 − ε → −180 − ε): put it back
    return np.where(w < -180.0, w + 360.0, w)


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x**2))) if x.size else math.nan


def _median(x: np.ndarray, block: int = 1 << 16, whole_below: int | None = None) -> float:
    """``float(np.median(x))`` of an (N,) float64 array without np.median's (N,) partitioned copy:
    :func:`omotion._spill.median_of_blocks` of its blocks (the one blocked median; ``whole_below``:
    its ``whole_rows``). Another dtype or shape: ``np.median`` itself (a float32 median is a float32
    mean of the middles).
    """
    from .._spill import median_of_blocks

    x = np.asarray(x)
    if x.ndim != 1 or x.dtype != np.float64:
        return float(np.median(x))
    return median_of_blocks(lambda lo, hi: x[lo:hi], len(x), block, whole_below)


def _compact(a: np.ndarray, keep: np.ndarray, block: int = 1 << 16) -> np.ndarray:
    """``a[keep]`` made in place in ``a`` (a float64 array of the caller's, overwritten), ``block``
    values at a time: the kept values in order at its start, returned as a view of them (contiguous:
    the same reductions as on the copy ``a[keep]``) instead of a second (N,) array.
    """
    n, pos = len(a), 0
    block = max(1, int(block))
    for lo in range(0, n, block):
        v = a[lo : lo + block][keep[lo : lo + block]]  # (a copy: read before the writes below)
        a[pos : pos + len(v)] = v
        pos += len(v)
    return a[:pos]


def _row(quantity: str, err: np.ndarray, *, own: bool = False) -> ErrorRow:
    """RMS, mean and max of ``|err|`` over its finite values (one copy of ``err``, its finite values
    compacted in place (:func:`_compact`), squared in place last: ``e**2`` is ``np.square(e)``, the
    same numbers). ``own``: ``err`` is a float64 array the caller gives away (used in place instead
    of the copy; its values are then overwritten).
    """
    x = np.asarray(err, dtype=float)
    if own and x is err and x.flags.writeable and x.flags.c_contiguous:
        e = np.abs(x, out=x)
    else:
        e = np.abs(x)
    del x
    finite = np.isfinite(e)
    if not finite.all():
        e = _compact(e, finite)
    del finite
    if not e.size:
        return ErrorRow(quantity, math.nan, math.nan, math.nan)
    mean_abs, largest = float(np.mean(e)), float(np.max(e))
    np.square(e, out=e)
    return ErrorRow(quantity, float(np.sqrt(np.mean(e))), mean_abs, largest)
