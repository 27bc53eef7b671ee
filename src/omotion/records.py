"""Frozen records passed between the pipeline stages (DESIGN §1, §6, §7).

Arrays are numpy, SI, shapes documented per field. Records are immutable by convention (frozen
dataclasses; the arrays are set read-only where a stage hands them on). Use
:func:`dataclasses.replace` to derive a changed copy.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from .conventions import NS_PER_S

if TYPE_CHECKING:  # the calibration's typed records live beside the code that makes them
    from .calibration.metrics import AccCheck, GyroCheck, MagMetrics

Severity = Literal["info", "warning", "error"]
Verdict = Literal["pass", "warn", "fail"]
#: The quality gate's verdicts, best first (a record without one is refused, never taken as a pass).
VERDICTS: tuple[Verdict, ...] = ("pass", "warn", "fail")


# --------------------------------------------------------------------------------------------------
# Session metadata and ingest QC
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SessionInfo:
    """What is known about a recording besides its samples (``omotion.session`` metadata).

    ``start_time`` is the ISO 8601 string as given by the export (with its UTC offset);
    ``start_time_ns`` the same instant as UTC epoch nanoseconds (the MCAP log_time origin).
    """

    session: str
    subject: str = ""
    activity: str = ""
    device: str = ""
    serial: str = ""
    firmware: str = ""
    start_time: str = ""
    start_time_ns: int = 0
    source_name: str = ""
    source_sha256: str = ""
    source_format: str = "omotion"
    nominal_rate_hz: float | None = None
    measured_rate_hz: float | None = None
    mag_rate_hz: float | None = None
    extra: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SessionInfo:
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


class FindingKind:
    """The QC finding kinds, one constant each (plain strings: they are written as they are into
    ``omotion.qc`` and compared as strings); :data:`FINDING_KINDS` gives each one's meaning.
    """

    BLANK_LINE = "blank_line"
    COMMENT_LINE = "comment_line"
    WRONG_FIELD_COUNT = "wrong_field_count"
    NON_NUMERIC = "non_numeric"
    NAN_VALUE = "nan_value"
    MISSING_VALUE = "missing_value"
    PARTIAL_MAG = "partial_mag"
    TRUNCATED_LINE = "truncated_line"
    TIME_JUMP = "time_jump"
    DUPLICATE_TIME = "duplicate_time"
    BACKWARDS_TIME = "backwards_time"
    TIME_WRAP = "time_wrap"
    GAP = "gap"
    RATE_CHANGE = "rate_change"
    RATE_MISMATCH = "rate_mismatch"
    MAG_LOWER_RATE = "mag_lower_rate"
    SATURATION = "saturation"
    NO_MAGNETOMETER = "no_magnetometer"
    NO_START_TIME = "no_start_time"
    START_TIME_NO_OFFSET = "start_time_no_offset"
    ENCODING = "encoding"
    EXTRA_COLUMN = "extra_column"
    EXTRA_IGNORED = "extra_ignored"
    TRUTH_MISSING = "truth_missing"
    REPEATED_VALUE = "repeated_value"
    OUTSIDE_IMU_SPAN = "outside_imu_span"
    ORPHAN_MESSAGES = "orphan_messages"
    RECOVERED_COMPLETE = "recovered_complete"
    RECOVERED_PARTIAL = "recovered_partial"
    SKIPPED_ROW = "skipped_row"
    REPAIRED_ROW = "repaired_row"
    GARBAGE_BYTES = "garbage_bytes"
    PARTIAL_LINE = "partial_line"
    INVALID_COUNTER = "invalid_counter"


#: Every QC finding kind emitted anywhere in omotion (ingest, the MCAP reader, recover), with its
#: meaning: a kind not in this table is a bug (tests/test_finding_kinds.py checks the sources and the
#: fault corpus). Row removed / repaired sets for reports are in :mod:`omotion.ingest.raw_findings`.
FINDING_KINDS: Mapping[str, str] = MappingProxyType(
    {
        FindingKind.BLANK_LINE: "a blank line among the data rows, skipped",
        FindingKind.COMMENT_LINE: "a comment line among the data rows, skipped (counts as a bad row)",
        FindingKind.WRONG_FIELD_COUNT: "a row with the wrong number of fields, skipped",
        FindingKind.NON_NUMERIC: (
            "a non-numeric field: the row skipped (core column) or its mag set to NaN (mag column)"
        ),
        FindingKind.NAN_VALUE: (
            "a NaN/inf value: the row skipped (raw core column), its mag set to NaN, or kept as is (BROAD)"
        ),
        FindingKind.MISSING_VALUE: "an empty core field: the row skipped",
        FindingKind.PARTIAL_MAG: "a row with only some magnetometer axes: its mag set to NaN (row kept)",
        FindingKind.TRUNCATED_LINE: (
            "the last line was cut short (no newline, too few fields): not in the recording"
        ),
        FindingKind.TIME_JUMP: "a timestamp far off the expected step: the row skipped",
        FindingKind.DUPLICATE_TIME: "a timestamp equal to the previous one: the row skipped",
        FindingKind.BACKWARDS_TIME: "a timestamp before the previous one: the row skipped",
        FindingKind.TIME_WRAP: "the device's timestamp counter wrapped around: unwrapped (rows kept)",
        FindingKind.GAP: "time steps longer than 1.5 sample periods: samples missing there",
        FindingKind.RATE_CHANGE: "the sample rate changes within the file",
        FindingKind.RATE_MISMATCH: "the measured sample rate differs from the header's",
        FindingKind.MAG_LOWER_RATE: (
            "the magnetometer runs at an integer fraction of the acc/gyro rate (NaN between)"
        ),
        FindingKind.SATURATION: "samples of a sensor at its range limit (one finding per sensor)",
        FindingKind.NO_MAGNETOMETER: "no magnetometer columns: heading cannot be estimated",
        FindingKind.NO_START_TIME: "no start_time in the header: times count from the UNIX epoch",
        FindingKind.START_TIME_NO_OFFSET: "the header's start_time has no UTC offset: taken as UTC",
        FindingKind.ENCODING: "the header is not valid UTF-8: decoded with the fallback code page",
        FindingKind.EXTRA_COLUMN: "a column the device profile does not name: kept in extra",
        FindingKind.EXTRA_IGNORED: "an extra column that is not numeric: ignored",
        FindingKind.TRUTH_MISSING: "optical truth lost in some samples (BROAD): truth is NaN there",
        FindingKind.REPEATED_VALUE: "magnetometer samples repeating the previous value (Tyrex sweep)",
        FindingKind.OUTSIDE_IMU_SPAN: (
            "magnetometer samples outside the IMU's time span (Tyrex sweep), dropped"
        ),
        FindingKind.ORPHAN_MESSAGES: "MCAP messages at times with no IMU sample, dropped (a salvaged file)",
        FindingKind.RECOVERED_COMPLETE: "the file was salvaged by `omotion recover` with nothing lost",
        FindingKind.RECOVERED_PARTIAL: (
            "the file was salvaged by `omotion recover` with samples lost or unknown"
        ),
        FindingKind.SKIPPED_ROW: "generic: a row skipped (for readers without a more precise kind)",
        FindingKind.REPAIRED_ROW: (
            "generic: a row kept with a repair (for readers without a more precise kind)"
        ),
        FindingKind.GARBAGE_BYTES: "received lines with a NUL byte (line noise), skipped (omotion record)",
        FindingKind.PARTIAL_LINE: "bytes that are not a whole line (a connection's edge), skipped (record)",
        FindingKind.INVALID_COUNTER: "a timestamp_us that is not a 32-bit counter, row skipped (record)",
    }
)


@dataclass(frozen=True)
class QCFinding:
    """One ingest finding: a repair, a skipped row, a gap, saturation...

    ``kind`` is a short machine name, one of :data:`FINDING_KINDS` (:class:`FindingKind` constants:
    ``gap``, ``saturation``, ``truncated_line``, ``duplicate_time``, ...); ``lines`` the
    1-based line numbers in the source file (capped, ``count`` is the full number); ``sample_range``
    the affected sample indices ``[start, stop)`` where it applies.
    """

    kind: str
    severity: Severity
    message: str
    count: int = 1
    lines: tuple[int, ...] = ()
    sample_range: tuple[int, int] | None = None

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["lines"] = list(self.lines)
        d["sample_range"] = list(self.sample_range) if self.sample_range else None
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> QCFinding:
        return cls(
            kind=d["kind"],
            severity=d["severity"],
            message=d["message"],
            count=int(d.get("count", 1)),
            lines=tuple(d.get("lines") or ()),
            sample_range=tuple(d["sample_range"]) if d.get("sample_range") else None,
        )


@dataclass(frozen=True)
class QCReport:
    """Every repaired or skipped row and every data-quality finding of ingest (``omotion.qc``)."""

    rows_read: int = 0
    rows_kept: int = 0
    findings: tuple[QCFinding, ...] = ()

    @property
    def rows_skipped(self) -> int:
        return self.rows_read - self.rows_kept

    def by_kind(self, kind: str) -> list[QCFinding]:
        return [f for f in self.findings if f.kind == kind]

    def to_dict(self) -> dict[str, Any]:
        return {
            "rows_read": self.rows_read,
            "rows_kept": self.rows_kept,
            "findings": [f.to_dict() for f in self.findings],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> QCReport:
        return cls(
            rows_read=int(d.get("rows_read", 0)),
            rows_kept=int(d.get("rows_kept", 0)),
            findings=tuple(QCFinding.from_dict(f) for f in d.get("findings", [])),
        )


@dataclass(frozen=True)
class Truth:
    """Known truth for a recording: simulated, or optical (BROAD).

    ``quat``: (N, 4) wxyz sensor → ENU, aligned with the recording's samples, NaN where unknown.
    ``movement``: (N,) bool, the samples errors are computed on (all True when not given).
    ``params``: the simulator's true sensor errors (JSON-able), empty for optical truth.
    """

    quat: np.ndarray
    movement: np.ndarray
    source: str = "simulator"
    params: dict[str, Any] = field(default_factory=dict)


def periods_ns(time_ns: np.ndarray) -> Callable[[int, int], np.ndarray]:
    """``part(lo, hi)``: periods ``lo .. hi - 1`` of ``np.diff(time_ns).astype(float)`` (ns, float64),
    made from those times only, a spilled recording's times released after each part.
    """
    from ._spill import release_rows

    def part(lo: int, hi: int) -> np.ndarray:
        d = np.diff(time_ns[lo : hi + 1]).astype(float)
        release_rows(time_ns, lo, hi)
        return d

    return part


def median_period_ns(time_ns: np.ndarray) -> float:
    """``float(np.median(np.diff(time_ns)))``, ns (the sample period :attr:`Recording.sample_rate_hz`
    and the report's gaps are measured from), without the (N - 1,) periods and np.median's copy of
    them (~140 MB at 24 h, 100 Hz): their median found block by block
    (:func:`omotion._spill.median_of_blocks`; the values are integers, so the float periods' median
    is the integer periods' np.median, the same mean of the middle two).
    """
    from ._spill import median_of_blocks

    return median_of_blocks(periods_ns(time_ns), len(time_ns) - 1)


@dataclass(frozen=True)
class Recording:
    """One session's samples, SI, on one time base.

    ``time_ns``: (N,) int64, UTC epoch ns of each acc/gyr sample, strictly increasing.
    ``acc``: (N, 3) float64 m/s², specific force, sensor frame.
    ``gyr``: (N, 3) float64 rad/s, sensor frame.
    ``mag``: (N, 3) float64 µT, sensor frame, NaN rows where the magnetometer had no sample at that
    time (lower magnetometer rate); ``None`` when the recording has no magnetometer.
    ``extra``: optional per-sample columns kept from the export (``temp_c``, ``status``), (N,) each.
    """

    time_ns: np.ndarray
    acc: np.ndarray
    gyr: np.ndarray
    mag: np.ndarray | None
    info: SessionInfo
    qc: QCReport = field(default_factory=QCReport)
    truth: Truth | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.time_ns)
        for name in ("acc", "gyr") + (("mag",) if self.mag is not None else ()):
            a = getattr(self, name)
            if a.shape != (n, 3):
                raise ValueError(f"Recording.{name}: expected shape ({n}, 3), found {a.shape}")

    def __len__(self) -> int:
        return len(self.time_ns)

    @property
    def t_s(self) -> np.ndarray:
        """Seconds since the first sample, float64 (N,)."""
        return (self.time_ns - self.time_ns[0]) / NS_PER_S if len(self) else np.zeros(0)

    @property
    def duration_s(self) -> float:
        return float((self.time_ns[-1] - self.time_ns[0]) / NS_PER_S) if len(self) > 1 else 0.0

    @property
    def sample_rate_hz(self) -> float:
        """Measured from the timestamps (median period: :func:`median_period_ns`), never a default."""
        if len(self) < 2:
            return float("nan")
        return float(NS_PER_S / np.float64(median_period_ns(self.time_ns)))

    @property
    def has_mag(self) -> bool:
        return self.mag is not None and bool(np.isfinite(self.mag).all(axis=1).any())

    def to_dataframe(self):
        """pandas DataFrame indexed by UTC time, columns acc_x.. gyr_x.. mag_x.. (SI units) and extras."""
        import pandas as pd

        cols: dict[str, np.ndarray] = {}
        for name in ("acc", "gyr", "mag"):
            a = getattr(self, name)
            if a is None:
                continue
            for i, ax in enumerate("xyz"):
                cols[f"{name}_{ax}"] = a[:, i]
        cols.update(self.extra)
        idx = pd.to_datetime(self.time_ns, unit="ns", utc=True)
        return pd.DataFrame(cols, index=pd.DatetimeIndex(idx, name="time"))


# --------------------------------------------------------------------------------------------------
# Calibration (DESIGN §6)
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GateResult:
    """A quality gate's verdict (pass / warn / fail), the reasons for it, and the thresholds it used."""

    verdict: Verdict
    reasons: tuple[str, ...] = ()
    thresholds: dict[str, float] = field(default_factory=dict)


def _metrics_record():
    """The typed records of ``omotion.calibration.metrics``, imported here when first needed
    (``omotion.calibration`` imports this module, so this module cannot import it at the top).
    """
    from .calibration.metrics import AccCheck, GyroCheck, MagMetrics

    return MagMetrics, AccCheck, GyroCheck


def _empty_metrics() -> MagMetrics:
    return _metrics_record()[0]()


@dataclass(frozen=True)
class MagCalibration:
    """Magnetometer model ``M = fitting · (m − offset)`` (µT), with its quality metrics.

    ``metrics``: a :class:`~omotion.calibration.metrics.MagMetrics` (norm_std_ut, norm_std_pct,
    residual_ut, coverage_pct, dip_std_deg, samples_used, samples_excluded, condition_number, ...);
    a mapping given is converted, and checked, by ``MagMetrics.from_dict``.
    """

    method: str
    offset_ut: np.ndarray  # (3,)
    fitting: np.ndarray  # (3, 3)
    field_ut: float
    metrics: MagMetrics = field(default_factory=_empty_metrics)
    excluded_spans_s: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        mag_metrics = _metrics_record()[0]
        if not isinstance(self.metrics, mag_metrics):
            object.__setattr__(self, "metrics", mag_metrics.from_dict(self.metrics or {}))

    def apply(self, mag_ut: np.ndarray) -> np.ndarray:
        """Calibrated field (N, 3) µT of raw field (N, 3) µT."""
        return (np.asarray(mag_ut, dtype=float) - self.offset_ut) @ self.fitting.T


@dataclass(frozen=True)
class AccCalibration:
    """Accelerometer model ``a_cal = matrix · (a − bias)`` (m/s²), ``matrix`` symmetric (scale
    factors on the diagonal, cross-axis terms off it), with its fit metrics
    (:mod:`omotion.calibration.accelerometer`).
    """

    bias_m_s2: np.ndarray  # (3,)
    matrix: np.ndarray  # (3, 3)
    metrics: dict[str, Any] = field(default_factory=dict)

    def apply(self, acc_m_s2: np.ndarray) -> np.ndarray:
        """Calibrated specific force (N, 3) m/s² of raw (N, 3) m/s²."""
        return (np.asarray(acc_m_s2, dtype=float) - self.bias_m_s2) @ self.matrix.T

    def to_dict(self) -> dict[str, Any]:
        return {
            "bias_m_s2": np.asarray(self.bias_m_s2, dtype=float).tolist(),
            "matrix": np.asarray(self.matrix, dtype=float).tolist(),
            "metrics": dict(self.metrics),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AccCalibration:
        return cls(
            bias_m_s2=np.asarray(d["bias_m_s2"], dtype=float),
            matrix=np.asarray(d["matrix"], dtype=float),
            metrics=dict(d.get("metrics", {})),
        )


@dataclass(frozen=True)
class Calibration:
    """The per-session calibration record (``calibration.json`` / ``omotion.calibration``).

    ``acc``: the accelerometer calibration, or None when the recordings had too few static positions
    to fit one (the reason is in ``acc_check.calibration``); absent in files of earlier versions.

    ``gate``: the verdict is required: a record without one is refused when loaded
    (:meth:`from_dict`) and when used or saved (:func:`omotion.calibration.validate.validate_calibration`),
    never taken as a pass. ``acc_check`` / ``gyro_check``: an
    :class:`~omotion.calibration.metrics.AccCheck` / :class:`~omotion.calibration.metrics.GyroCheck`,
    or None when the check was not made (a record made by hand: ``{}`` in the file); a mapping given
    is converted, and checked, by their ``from_dict``.

    ``mag_choice``: which magnetometer model ``mag`` is and why — ``chosen`` (``fitted`` | ``identity``
    | ``stored``), ``reason`` (a sentence with the numbers), ``candidate`` (the fitted model that was
    not adopted, or None) and the held-out scores (:mod:`omotion.calibration.consistency`).
    ``stored``: the stored device calibration looked at for this session (``id``, ``session``,
    ``start_time``, ``used``, and how well it fits this session), empty when none was.
    Both are empty in files of earlier versions.
    """

    mag: MagCalibration | None
    gyro_bias_rad_s: np.ndarray  # (3,)
    gate: GateResult
    source: dict[str, str] = field(default_factory=dict)
    rest_spans_s: tuple[tuple[float, float], ...] = ()
    acc_check: AccCheck | None = None
    device: dict[str, str] = field(default_factory=dict)
    schema_version: int = 1
    gyro_check: GyroCheck | None = None
    provenance: dict[str, Any] = field(default_factory=dict)
    acc: AccCalibration | None = None
    mag_choice: dict[str, Any] = field(default_factory=dict)
    stored: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _, acc_check, gyro_check = _metrics_record()
        for name, cls in (("acc_check", acc_check), ("gyro_check", gyro_check)):
            v = getattr(self, name)
            if v is not None and not isinstance(v, cls):
                object.__setattr__(self, name, cls.from_dict(v) if v else None)

    def to_dict(self) -> dict[str, Any]:
        def lst(a):
            return np.asarray(a, dtype=float).tolist()

        d: dict[str, Any] = {"schema_version": self.schema_version}
        if self.mag is not None:
            d.update(
                method=self.mag.method,
                offset_ut=lst(self.mag.offset_ut),
                fitting=lst(self.mag.fitting),
                field_ut=float(self.mag.field_ut),
                metrics=self.mag.metrics.to_dict(),
                excluded_spans_s=[list(s) for s in self.mag.excluded_spans_s],
            )
        else:
            d.update(
                method="none", offset_ut=None, fitting=None, field_ut=None, metrics={}, excluded_spans_s=[]
            )
        d.update(
            gyro_bias_rad_s=lst(self.gyro_bias_rad_s),
            rest_spans_s=[list(s) for s in self.rest_spans_s],
            acc_check={} if self.acc_check is None else self.acc_check.to_dict(),
            gyro_check={} if self.gyro_check is None else self.gyro_check.to_dict(),
            provenance=dict(self.provenance),
            gate={
                "verdict": self.gate.verdict,
                "reasons": list(self.gate.reasons),
                "thresholds": dict(self.gate.thresholds),
            },
            source=dict(self.source),
            device=dict(self.device),
            acc=None if self.acc is None else self.acc.to_dict(),
            mag_choice=dict(self.mag_choice),
            stored=dict(self.stored),
        )
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, ensure_ascii=False)

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, where: str | None = None) -> Calibration:
        """The record of a parsed calibration object (no physical checks: see
        :func:`omotion.calibration.io.calibration_from_dict`, the reader of files).

        Raises
        ------
        CalibrationError
            No gate verdict (a record without one is never a pass), or ``metrics``, ``acc_check``,
            ``gyro_check`` with an unknown key, a missing one or a value of the wrong kind.
        """
        from .errors import CalibrationError

        mag_metrics, acc_check, gyro_check = _metrics_record()
        g = d.get("gate")
        if not isinstance(g, Mapping) or g.get("verdict") not in VERDICTS:
            raise CalibrationError(
                "calibration record has no gate verdict" if g is None else "gate verdict malformed",
                where=where,
                expected="gate.verdict: pass | warn | fail (a record without a verdict is never a pass)",
                found=repr(g.get("verdict") if isinstance(g, Mapping) else g)[:80],
            )
        mag = None
        if d.get("offset_ut") is not None:
            mag = MagCalibration(
                method=d["method"],
                offset_ut=np.asarray(d["offset_ut"], dtype=float),
                fitting=np.asarray(d["fitting"], dtype=float),
                field_ut=float(d["field_ut"]),
                metrics=mag_metrics.from_dict(d.get("metrics") or {}, where=where),
                excluded_spans_s=tuple(tuple(s) for s in d.get("excluded_spans_s", [])),
            )
        ac, gc = d.get("acc_check") or {}, d.get("gyro_check") or {}
        return cls(
            mag=mag,
            gyro_bias_rad_s=np.asarray(d.get("gyro_bias_rad_s", [0, 0, 0]), dtype=float),
            gate=GateResult(
                verdict=g["verdict"],
                reasons=tuple(g.get("reasons", [])),
                thresholds=dict(g.get("thresholds", {})),
            ),
            source=dict(d.get("source", {})),
            rest_spans_s=tuple(tuple(s) for s in d.get("rest_spans_s", [])),
            acc_check=acc_check.from_dict(ac, where=where) if ac else None,
            device=dict(d.get("device", {})),
            schema_version=int(d.get("schema_version", 1)),
            gyro_check=gyro_check.from_dict(gc, where=where) if gc else None,
            provenance=dict(d.get("provenance", {})),
            acc=AccCalibration.from_dict(d["acc"]) if d.get("acc") else None,
            mag_choice=dict(d.get("mag_choice") or {}),
            stored=dict(d.get("stored") or {}),
        )

    @classmethod
    def from_json(cls, text: str) -> Calibration:
        """:meth:`from_dict` of JSON text, read by :func:`omotion._io.loads_json` (size and depth caps)."""
        from ._io import loads_json
        from .errors import CalibrationError

        d = loads_json(text, where="calibration", what="calibration", error=CalibrationError)
        return cls.from_dict(d)


# --------------------------------------------------------------------------------------------------
# Orientation (DESIGN §7)
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Orientation:
    """One filter's estimate for every sample of a recording (N in, N out).

    ``quat``: (N, 4) wxyz, sensor → ENU.
    ``euler_deg``: (N, 3) roll, pitch, yaw in degrees (intrinsic z-y'-x''); yaw NaN when heading is
    unavailable (no magnetometer).
    ``sigma_deg``: (N, 3) 1σ of roll, pitch, yaw in degrees, or None when the filter has none.
    ``cov_rad2``: (N, 3, 3) attitude error covariance (rad², earth-frame small-angle error) or None.
    ``gyro_bias_rad_s``: (N, 3) bias estimate or None.
    ``flags``: (N,) bool arrays: ``mag_disturbed``, ``acc_rejected``, ``rest`` (those the filter
    produces). ``diagnostics``: further per-sample outputs (innovations, filtered signals, ...).
    """

    filter: str
    time_ns: np.ndarray
    quat: np.ndarray
    euler_deg: np.ndarray
    sigma_deg: np.ndarray | None = None
    cov_rad2: np.ndarray | None = None
    gyro_bias_rad_s: np.ndarray | None = None
    flags: dict[str, np.ndarray] = field(default_factory=dict)
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)
    heading_available: bool = True
    params: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.time_ns)
