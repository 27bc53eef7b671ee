"""Quality metrics of a magnetometer calibration (all vectorised numpy), and the typed records of
what the magnetometer fit and the accelerometer and gyroscope checks report (:class:`MagMetrics`,
:class:`AccCheck`, :class:`GyroCheck`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np


def norm3(v: np.ndarray) -> np.ndarray:
    """Row norms of an (N, 3) array (faster than ``np.linalg.norm(v, axis=1)``)."""
    return np.sqrt(np.einsum("ij,ij->i", v, v))


def sphere_coverage_pct(directions: np.ndarray, bands: int = 8, min_count: int = 1) -> float:
    """Percentage of equal-area bins of the unit sphere hit by ``directions``.

    The sphere is cut into ``bands`` bands of equal height in ``z`` (equal height means equal area,
    Archimedes) and each band into ``2·bands`` equal sectors of azimuth, so every bin has the area
    ``4π / (2·bands²)``.

    Parameters
    ----------
    directions
        (N, 3) vectors (any length > 0; normalised here), e.g. calibrated field directions, sensor frame.
    bands
        Number of z bands.
    min_count
        A bin counts as covered with at least this many samples.

    Returns
    -------
    float
        Coverage in % (0–100).
    """
    return coverage_pct_of(sphere_bin_counts(directions, bands), min_count)


def sphere_bin_counts(directions: np.ndarray, bands: int = 8) -> np.ndarray:
    """The samples of ``directions`` ((N, 3), any length > 0; zero and non-finite rows skipped) in each
    bin of :func:`sphere_coverage_pct`, ``(2·bands²,)`` int: additive over blocks of rows.
    """
    sectors = 2 * bands
    d = np.asarray(directions, dtype=float)
    if d.size == 0:
        return np.zeros(bands * sectors, dtype=np.intp)
    n = norm3(d)
    ok = np.isfinite(n) & (n > 0)
    if not ok.all():
        d, n = d[ok], n[ok]
    zb = ((d[:, 2] / n + 1.0) * (0.5 * bands)).astype(np.intp)
    np.clip(zb, 0, bands - 1, out=zb)
    ab = ((np.arctan2(d[:, 1], d[:, 0]) + np.pi) * (sectors / (2 * np.pi))).astype(np.intp)
    np.clip(ab, 0, sectors - 1, out=ab)
    return np.bincount(zb * sectors + ab, minlength=bands * sectors)


def coverage_pct_of(counts: np.ndarray, min_count: int = 1) -> float:
    """:func:`sphere_coverage_pct` from the bins' counts (:func:`sphere_bin_counts`)."""
    return float(100.0 * np.count_nonzero(counts >= max(min_count, 1)) / counts.size)


def dip_angles_deg(mag: np.ndarray, acc: np.ndarray) -> np.ndarray:
    """Magnetic dip (inclination) per sample, degrees, positive when the field points below horizontal.

    Parameters
    ----------
    mag
        (N, 3) calibrated field, µT, sensor frame.
    acc
        (N, 3) specific force, m/s², sensor frame (at rest it points up).

    Returns
    -------
    numpy.ndarray
        (N,) ``asin(−M·a / (|M||a|))`` in degrees.
    """
    m = np.asarray(mag, dtype=float)
    a = np.asarray(acc, dtype=float)
    c = -np.einsum("ij,ij->i", m, a) / (norm3(m) * norm3(a))
    return np.rad2deg(np.arcsin(np.clip(c, -1.0, 1.0)))


# --------------------------------------------------------------------------------------------------
# The typed records of what the fit and the checks report (issue 10 item 6)
# --------------------------------------------------------------------------------------------------
#
# Each record keeps today's JSON keys (its field names, in the order of the fields) and writes only
# the fields that are set: a field that is None is absent from the file, as a metric that was not
# computed (or not finite: strict JSON has no NaN) always was. ``from_dict`` refuses an unknown key
# (a typo must never be silently dropped), a missing required key and a value of the wrong kind,
# naming the key, with the project's message shape (``where: what; expected ..., found ...``).

#: The kinds of value a record field holds, and what the message says is expected.
_EXPECTED = {
    "float": "a finite number",
    "int": "an integer",
    "bool": "true or false",
    "str": "a string",
    "vec3": "3 finite numbers",
    "spans": "a list of [start, end] numbers (s)",
    "dip": "null or a number in [-90, 90] (degrees)",
}


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 80 else text[:77] + "..."


def _check_value(section: str, key: str, kind: str, v: Any, where: str | None) -> None:
    """Raise CalibrationError unless ``v`` is of ``kind`` (:data:`_EXPECTED`)."""
    from ..errors import CalibrationError

    name = f"{section}.{key}"
    if _is_number(v) and kind in ("float", "dip", "int"):
        try:
            x = float(v)
        except OverflowError:  # an integer beyond a float's range: float() in a report would crash
            raise CalibrationError(
                f"{name} is not a number a report can show",
                where=where,
                expected="a number within the float range",
                found=f"an integer of {len(str(abs(v)))} digits",
            ) from None
        if kind == "dip":
            ok = -90.0 <= x <= 90.0
        elif kind == "int":
            ok = isinstance(v, int)
        else:
            ok = math.isfinite(x)
    elif kind == "bool":
        ok = isinstance(v, bool)
    elif kind == "str":
        ok = isinstance(v, str)
    elif kind == "vec3":
        ok = (
            isinstance(v, list | tuple)
            and len(v) == 3
            and all(_is_number(x) and math.isfinite(float(x)) for x in v)
        )
    elif kind == "spans":
        ok = isinstance(v, list | tuple) and all(
            isinstance(s, list | tuple) and len(s) == 2 and all(_is_number(x) for x in s) for s in v
        )
    else:
        ok = False
    if not ok:
        what = "is not a dip angle" if kind == "dip" else "is malformed"
        raise CalibrationError(f"{name} {what}", where=where, expected=_EXPECTED[kind], found=_short(v))


def _frozen(kind: str, v: Any) -> Any:
    """``v`` as the record holds it: spans and vectors as tuples (the record is immutable)."""
    if kind == "spans":
        return tuple(tuple(s) for s in v)
    if kind == "vec3":
        return tuple(v)
    return v


def _plain(kind: str, v: Any) -> Any:
    """``v`` as JSON writes it: spans and vectors as lists (the bytes of the dictionaries before)."""
    if kind == "spans":
        return [list(s) for s in v]
    if kind == "vec3":
        return list(v)
    return v


#: The kind of a field by its annotation (``| None`` aside): what ``_check_value`` accepts and
#: ``_frozen`` / ``_plain`` convert.
_KIND_OF_TYPE = {
    "int": "int",
    "float": "float",
    "bool": "bool",
    "str": "str",
    "tuple[tuple[float, float], ...]": "spans",
    "tuple[float, float, float]": "vec3",
}


def _kinds(cls: type, **special: str) -> dict[str, str]:
    """Field → kind of a record class, from its annotations, in field order; ``special`` names the
    fields whose kind is not their type's (``dip_deg="dip"``).
    """
    return {
        f.name: special.get(f.name) or _KIND_OF_TYPE[str(f.type).removesuffix(" | None")]
        for f in dataclasses.fields(cls)
    }


class _Record:
    """What the three records share: a kind per field, required keys, checked construction,
    ``to_dict`` / ``from_dict``. A subclass is a frozen dataclass with every field defaulting to None
    but its required ones, and sets ``_SECTION`` (the JSON object it is: ``metrics``, ``acc_check``,
    ``gyro_check``), ``_KINDS`` (field → kind) and ``_REQUIRED``.
    """

    _SECTION: ClassVar[str]
    _KINDS: ClassVar[dict[str, str]]
    _REQUIRED: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}  # type: ignore[arg-type]
        self._check(values, None)
        for k, v in values.items():
            if v is not None:
                object.__setattr__(self, k, _frozen(self._KINDS[k], v))

    @classmethod
    def _required(cls, values: Mapping[str, Any]) -> tuple[str, ...]:
        """The keys a record with ``values`` must have (a subclass adds those another value requires)."""
        return cls._REQUIRED

    @classmethod
    def _check(cls, values: Mapping[str, Any], where: str | None) -> None:
        """Raise CalibrationError for a missing required key or a value of the wrong kind."""
        from ..errors import CalibrationError

        required = cls._required(values)
        missing = [k for k in required if values.get(k) is None]
        if missing:
            present = [k for k in cls._KINDS if values.get(k) is not None]
            raise CalibrationError(
                f"{cls._SECTION} lacks {', '.join(missing)}",
                where=where,
                expected="the keys " + ", ".join(required),
                found="keys " + (", ".join(present) or "(none)"),
            )
        for k, v in values.items():
            if v is not None:
                _check_value(cls._SECTION, k, cls._KINDS[k], v, where)

    def __repr__(self) -> str:  # the fields that are set (a record has up to 28, most often ~20)
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self.to_dict().items())})"

    def to_dict(self) -> dict[str, Any]:
        """The JSON object: the fields that are set, in field order, spans and vectors as lists."""
        return {
            f.name: _plain(self._KINDS[f.name], v)
            for f in dataclasses.fields(self)  # type: ignore[arg-type]
            if (v := getattr(self, f.name)) is not None
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, where: str | None = None) -> Any:
        """The record of a parsed JSON object (``null`` values count as absent).

        Raises
        ------
        CalibrationError
            ``d`` is not an object, has a key that is not a field, lacks a required key, or has a
            value of the wrong kind (the key is named).
        """
        from ..config import reject_unknown_keys
        from ..errors import CalibrationError

        if not isinstance(d, Mapping):
            raise CalibrationError(
                f"{cls._SECTION} is malformed", where=where, expected="a JSON object", found=_short(d)
            )
        reject_unknown_keys(
            d, cls._KINDS, where=where, error=CalibrationError, section=cls._SECTION, noun="key"
        )
        values = {k: d.get(k) for k in cls._KINDS}
        cls._check(values, where)
        return cls(**values)


@dataclass(frozen=True, repr=False)
class MagMetrics(_Record):
    """What a magnetometer model reports on the samples it was fitted (or scored) on.

    Every field is optional (None: not computed, or not finite, so left out of the file), because the
    metrics a record has depend on the path that made it: a fit has the first group, ``auto`` adds
    its candidates, the consistency check its counts, a sweep the session's field, a stored
    calibration the session's own coverage, and a model given by hand may have none. The keys are the
    JSON keys of ``calibration.json``'s ``metrics``, written in this order.

    Attributes
    ----------
    norm_mean_ut, norm_std_ut
        Mean and std of ``|M|`` over the inliers, µT.
    norm_std_pct
        ``norm_std_ut`` in % of B (``field_ut``): the field-norm constancy the gate judges.
    residual_ut
        RMS of ``|M| − B`` over the inliers, µT (the gate's residual).
    residual_all_ut
        The same over every sample, outliers included, µT.
    coverage_pct
        Sphere coverage of the calibrated directions, % of equal-area bins
        (:func:`sphere_coverage_pct`); for a stored model, its sweep's.
    condition_number
        Condition number of the fit (axis ratio of the raw field ellipsoid).
    samples_used, samples_excluded
        Inliers, and samples excluded (norm outliers, gyroscope-inconsistent).
    excluded_pct
        ``samples_excluded`` in % of the samples.
    fit_samples
        Samples the final fit was solved on (a long session is subsampled).
    robust_iterations
        Rounds of the robust trimming.
    dip_samples
        Low-motion samples the dip is taken on.
    dip_deg, dip_std_deg
        Mean and std of the magnetic dip at those samples, degrees (set with at least 10); ``dip_deg``
        is used by the filters, so it must lie in [−90, 90].
    auto_sphere_residual_ut, auto_ellipsoid_residual_ut
        ``auto``: the two candidates' residuals, µT.
    auto_samples_judged
        ``auto``: the samples the candidates were judged on.
    auto_ellipsoid_skipped, auto_ellipsoid_failed
        ``auto``: 1 when the ellipsoid was not tried (too little coverage) or was degenerate.
    optimizer_evaluations
        Evaluations of the nonlinear optimizer (0 on the fast path).
    inconsistent_samples, inconsistent_episodes
        Samples (and their time episodes) excluded as inconsistent with the gyroscope.
    consistency_rounds
        Fits of the consistency loop.
    session_coverage_pct
        A stored model used: the session's own coverage (``coverage_pct`` is the stored sweep's).
    session_norm_mean_ut, session_norm_std_pct, session_residual_ut
        A sweep's model: the session's field norm under it (mean µT, std in % of B, RMS of ``|M| − B``
        µT), the check for disturbances in the session.
    """

    norm_mean_ut: float | None = None
    norm_std_ut: float | None = None
    norm_std_pct: float | None = None
    residual_ut: float | None = None
    residual_all_ut: float | None = None
    coverage_pct: float | None = None
    condition_number: float | None = None
    samples_used: int | None = None
    samples_excluded: int | None = None
    excluded_pct: float | None = None
    fit_samples: int | None = None
    robust_iterations: int | None = None
    dip_samples: int | None = None
    dip_deg: float | None = None
    dip_std_deg: float | None = None
    auto_sphere_residual_ut: float | None = None
    auto_samples_judged: int | None = None
    auto_ellipsoid_skipped: int | None = None
    auto_ellipsoid_failed: int | None = None
    auto_ellipsoid_residual_ut: float | None = None
    optimizer_evaluations: int | None = None
    inconsistent_samples: int | None = None
    inconsistent_episodes: int | None = None
    consistency_rounds: int | None = None
    session_coverage_pct: float | None = None
    session_norm_mean_ut: float | None = None
    session_norm_std_pct: float | None = None
    session_residual_ut: float | None = None

    _SECTION: ClassVar[str] = "metrics"
    _KINDS: ClassVar[dict[str, str]] = {}  # filled below from the annotations (_kinds)


MagMetrics._KINDS = _kinds(MagMetrics, dip_deg="dip")


@dataclass(frozen=True, repr=False)
class AccCheck(_Record):
    """The accelerometer check: ``|a|`` at rest against standard gravity
    (:func:`omotion.calibration.gyro.check_accelerometer`), and what was done about calibrating it.

    Attributes
    ----------
    rest_samples
        Samples at rest the check is taken on (0: not checked).
    tolerance_pct
        The tolerance of ``|error|``, % of g (``GateThresholds.acc_norm_tol_pct``).
    flagged
        ``|norm_error_pct|`` above the tolerance (a gate warning).
    norm_mean_m_s2, norm_std_m_s2
        Mean and std of ``|a|`` at rest, m/s² (required when ``rest_samples > 0``).
    norm_error_pct
        ``(norm_mean − g) / g``, signed, % (required when ``rest_samples > 0``).
    calibration
        The sentence saying whether the accelerometer calibration was fitted, and from what (set by
        :func:`omotion.calibration.calibrate`).
    calibrated_norm_error_pct
        The same error after the accelerometer calibration, % (when one was fitted).
    """

    rest_samples: int
    tolerance_pct: float
    flagged: bool
    norm_mean_m_s2: float | None = None
    norm_std_m_s2: float | None = None
    norm_error_pct: float | None = None
    calibration: str | None = None
    calibrated_norm_error_pct: float | None = None

    _SECTION: ClassVar[str] = "acc_check"
    _KINDS: ClassVar[dict[str, str]] = {}  # filled below from the annotations (_kinds)
    _REQUIRED: ClassVar[tuple[str, ...]] = ("rest_samples", "tolerance_pct", "flagged")

    @classmethod
    def _required(cls, values: Mapping[str, Any]) -> tuple[str, ...]:
        n = values.get("rest_samples")
        if _is_number(n) and n > 0:
            return cls._REQUIRED + ("norm_mean_m_s2", "norm_std_m_s2", "norm_error_pct")
        return cls._REQUIRED


AccCheck._KINDS = _kinds(AccCheck)


@dataclass(frozen=True, repr=False)
class GyroCheck(_Record):
    """How the gyroscope bias was estimated (:func:`omotion.calibration.gyro.estimate_gyro_bias`).

    Attributes
    ----------
    estimated
        A rest segment was found (else the bias is 0, a gate warning).
    rest_samples, segments
        Samples at rest, and the rest segments they are in.
    rest_spans_s
        ``(start_s, end_s)`` of those segments, s since the first sample.
    min_duration_s
        The shortest rest segment counted, s (``RestParams.min_duration_s``).
    noise_std_rad_s
        (3,) the rate's std at rest, rad/s (required when ``estimated``).
    bias_std_rad_s
        (3,) spread of the segments' means, rad/s (when there are several segments).
    """

    estimated: bool
    rest_samples: int
    segments: int
    rest_spans_s: tuple[tuple[float, float], ...]
    min_duration_s: float
    noise_std_rad_s: tuple[float, float, float] | None = None
    bias_std_rad_s: tuple[float, float, float] | None = None

    _SECTION: ClassVar[str] = "gyro_check"
    _KINDS: ClassVar[dict[str, str]] = {}  # filled below from the annotations (_kinds)
    _REQUIRED: ClassVar[tuple[str, ...]] = (
        "estimated",
        "rest_samples",
        "segments",
        "rest_spans_s",
        "min_duration_s",
    )

    @classmethod
    def _required(cls, values: Mapping[str, Any]) -> tuple[str, ...]:
        return cls._REQUIRED + (("noise_std_rad_s",) if values.get("estimated") is True else ())


GyroCheck._KINDS = _kinds(GyroCheck)
