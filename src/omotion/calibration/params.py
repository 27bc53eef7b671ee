"""Parameters of the calibration stage: one frozen dataclass per algorithm, validated once.

``configs/calibration.toml`` has one table per dataclass (``[magnetometer]``, ``[rest]``, ``[gate]``,
``[accelerometer]``);
:func:`load_params` reads it (built-in defaults when the file or a key is absent) and rejects unknown
keys, so that a typo never silently becomes a default.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from ..config import load_toml, reject_unknown_keys
from ..errors import ConfigError

METHODS = ("auto", "minmax", "sphere", "ellipsoid")


@dataclass(frozen=True)
class _Rule:
    """What a field must be: ``ok(value)`` and the words that say it in the error (``expected``)."""

    ok: Callable[[Any], bool]
    expected: str


def _above(low: float) -> _Rule:
    return _Rule(lambda v: v > low, f"> {low}")


def _at_least(low: float) -> _Rule:
    return _Rule(lambda v: v >= low, f">= {low}")


def _within(low: float, high: float, bounds: str = "[]") -> _Rule:
    """``low <= v <= high``, ``<`` on a side whose bracket in ``bounds`` is open (``(`` or ``)``)."""
    lo_open, hi_open = bounds[0] == "(", bounds[1] == ")"
    return _Rule(
        lambda v: (low < v if lo_open else low <= v) and (v < high if hi_open else v <= high),
        f"in {bounds[0]}{low}, {high}{bounds[1]}",
    )


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and math.isfinite(v)


def _integer_at_least(low: int, *, bool_ok: bool = True) -> _Rule:
    return _Rule(
        lambda v: isinstance(v, int) and (bool_ok or not isinstance(v, bool)) and v >= low,
        f"an integer >= {low}",
    )


_POSITIVE_NUMBER = _Rule(lambda v: _is_number(v) and v > 0, "a number > 0")
_NONNEGATIVE_NUMBER = _Rule(lambda v: _is_number(v) and v >= 0, "a number >= 0")


def _validate(obj: Any, rules: Iterable[tuple[str, _Rule]]) -> None:
    """Check the fields of ``obj`` by their rules, in order (a field may have more than one): the first
    that fails raises ConfigError "<Class>.<field> is invalid; expected <rule>, found <repr(value)>".
    """
    for name, rule in rules:
        value = getattr(obj, name)
        if not rule.ok(value):
            raise ConfigError(
                f"{type(obj).__name__}.{name} is invalid", expected=rule.expected, found=repr(value)
            )


def _each(names: Iterable[str], rule: _Rule) -> list[tuple[str, _Rule]]:
    return [(name, rule) for name in names]


@dataclass(frozen=True)
class MagFitParams:
    """Magnetometer fit parameters.

    Attributes
    ----------
    min_samples
        Fewest finite magnetometer samples a fit accepts.
    min_spread_ut
        Below this peak-to-peak range on every axis (µT) the field is "constant": the sensor did not
        rotate, or the magnetometer is stuck.
    min_planarity
        ``sqrt(λ_min / λ_max)`` of the covariance of the raw samples: below it the samples lie in a
        plane (a rotation about one axis only), which cannot determine a 3-D offset.
    min_fit_coverage_pct
        Sphere coverage (%) below which no fit is attempted at all (an error, not a gate verdict).
    field_strength_ut
        Reference field strength (µT, e.g. from a geomagnetic model). ``None``: the ellipsoid's
        FITTING is scaled to determinant 1 (volume preserving), so the calibrated field strength is
        the geometric mean of the raw ellipsoid's radii; sphere and minmax keep FITTING = I.
    robust
        Exclude magnetically disturbed samples by iterative trimming on the field-norm residual.
    outlier_mad_k
        A sample is excluded when ``| |M| − B − median | > k · 1.4826 · MAD`` of the residual.
    outlier_mad_k_low
        Hysteresis: a run of samples beyond this many robust standard deviations is excluded whole
        when it holds at least one sample beyond ``outlier_mad_k`` (a disturbance episode fades in and
        out through small residuals).
    outlier_floor_ut
        The exclusion threshold is never below this (µT): a near-perfect fit must not exclude noise.
    max_robust_iter
        Iterations of fit → residual → exclusion (stops earlier when the set no longer changes).
    max_excluded_pct
        More excluded samples than this (%) is an error: the session is mostly disturbed.
    fit_max_samples
        The algebraic fit and its refinement use at most this many samples (evenly spaced in time);
        the metrics always use every sample.
    robust_max_samples
        Longer sessions iterate the exclusion on this many evenly spaced samples, then make one
        exclusion pass over every sample and refit.
    span_merge_s
        Excluded samples closer than this (s) are reported as one span.
    exclusion_gap_fill_s, exclusion_margin_s
        Disturbances are episodes in time: samples between two excluded runs less than
        ``exclusion_gap_fill_s`` apart are excluded too (within an episode the disturbed norm can cross
        B, where the residual alone cannot see it), and every excluded run is widened by
        ``exclusion_margin_s`` on both sides (its ramps in and out); both in s.
    auto_margin_pct
        ``auto`` takes the ellipsoid over the sphere only when its residual is at least this much (%)
        smaller, or when the sphere fails the gate and the ellipsoid does not.
    max_condition_number
        ``auto`` does not take an ellipsoid whose fit condition number exceeds this.
    coverage_bands
        Sphere coverage uses ``coverage_bands × 2·coverage_bands`` equal-area bins of the unit sphere.
    dip_acc_tol_m_s2, dip_max_gyr_rad_s
        Samples used for the dip angle: ``| |a| − g |`` below ``dip_acc_tol_m_s2`` (m/s²) and ``|ω|`` below
        ``dip_max_gyr_rad_s`` (rad/s) (low motion).
    max_optimizer_evaluations
        Cap on the function evaluations of one nonlinear refinement (the sphere's or the ellipsoid's
        Levenberg–Marquardt): a fit that has not converged by then keeps its last iterate (the trimming
        loop warm-starts the next one), so a degenerate ellipsoid cannot take minutes.
    ellipsoid_min_coverage_pct
        ``auto`` does not try the ellipsoid when the sphere's coverage is below this (%): 9 shape
        parameters are not determined by a cap of the sphere (the fit then explains noise: residual
        below the noise, a condition number beyond ``max_condition_number``), and it is the slow path.
    """

    min_samples: int = 50
    min_spread_ut: float = 2.0
    min_planarity: float = 0.12
    min_fit_coverage_pct: float = 15.0
    field_strength_ut: float | None = None
    robust: bool = True
    outlier_mad_k: float = 5.0
    outlier_mad_k_low: float = 2.0
    outlier_floor_ut: float = 0.5
    max_robust_iter: int = 10
    max_excluded_pct: float = 50.0
    fit_max_samples: int = 20000
    robust_max_samples: int = 50000
    span_merge_s: float = 0.5
    exclusion_gap_fill_s: float = 1.0
    exclusion_margin_s: float = 0.1
    auto_margin_pct: float = 20.0
    max_condition_number: float = 1e4
    coverage_bands: int = 8
    dip_acc_tol_m_s2: float = 0.5
    dip_max_gyr_rad_s: float = 1.0
    max_optimizer_evaluations: int = 200
    ellipsoid_min_coverage_pct: float = 50.0

    def __post_init__(self) -> None:
        _validate(
            self,
            [
                ("min_samples", _at_least(10)),
                ("min_spread_ut", _above(0)),
                ("min_planarity", _within(0, 1, "[)")),
                ("min_fit_coverage_pct", _within(0, 100, "[)")),
                (
                    "field_strength_ut",
                    _Rule(lambda v: v is None or (math.isfinite(v) and v > 0), "None or > 0"),
                ),
                ("outlier_mad_k", _above(1)),
                ("outlier_mad_k_low", _Rule(lambda v: 1 <= v <= self.outlier_mad_k, "in [1, outlier_mad_k]")),
                ("outlier_floor_ut", _at_least(0)),
                ("max_robust_iter", _at_least(1)),
                ("max_excluded_pct", _within(0, 100, "()")),
                ("fit_max_samples", _at_least(100)),
                ("robust_max_samples", _at_least(1000)),
                ("span_merge_s", _at_least(0)),
                ("exclusion_gap_fill_s", _at_least(0)),
                ("exclusion_margin_s", _at_least(0)),
                ("auto_margin_pct", _at_least(0)),
                ("max_condition_number", _above(1)),
                ("coverage_bands", _within(2, 64)),
                ("dip_acc_tol_m_s2", _above(0)),
                ("dip_max_gyr_rad_s", _above(0)),
                ("max_optimizer_evaluations", _integer_at_least(10)),
                ("ellipsoid_min_coverage_pct", _within(0, 100)),
            ],
        )


@dataclass(frozen=True)
class ConsistencyParams:
    """Field consistency with the gyroscope (:mod:`omotion.calibration.consistency`): which samples the
    magnetometer fit may use, and whether a fitted calibration is adopted at all.

    Attributes
    ----------
    enabled
        Exclude inconsistent samples from the fit and judge the candidate on held-out blocks. False: the
        fit as before (norm trimming only) and always adopted.
    lag_s
        The direction residual compares ``w(t + lag_s)`` with ``w(t)`` (s): long enough for the sensor to
        turn (an offset error shows in proportion to the turn), short enough for the gyroscope's
        integration error (bias residual × lag) to stay below the magnetometer noise.
    smooth_s
        The per-sample direction residual is averaged over this window (s) before the mask: the noise is
        white, a disturbance lasts while the sensor is near the magnet.
    mad_k, mad_k_low
        A sample is inconsistent when its direction, norm or dip deviation exceeds ``mad_k`` robust
        standard deviations (1.4826·MAD) of the session's own; the run of samples beyond ``mad_k_low``
        around it goes with it (hysteresis, as the norm trimming), and the run is a time episode
        (gap filling and margin of :class:`MagFitParams`).
    max_iter
        Rounds of fit → consistency under that fit → exclusion → refit (stops when the mask is stable).
    block_s
        Held-out validation: the session is cut into blocks of this length (s), alternately in fold A and B;
        a candidate fitted on A is scored on B and vice versa.
    adopt_min_z
        A candidate is adopted only when its held-out direction consistency beats the incumbent's
        (identity or the stored calibration) by at least this many standard errors of the per-block
        paired difference.
    adopt_min_gain_deg
        ... and by at least this much RMS direction consistency (degrees, ``sqrt(mean |Δw|²) / B`` as an
        angle): a smaller gain is within what the fit's own biases produce (see docs/decisions.md).
    adopt_norm_tolerance_pct
        ... and when its held-out field-norm std is not worse than the incumbent's by more than this (%
        of the incumbent's).
    """

    enabled: bool = True
    lag_s: float = 1.0
    smooth_s: float = 0.5
    mad_k: float = 5.0
    mad_k_low: float = 3.0
    max_iter: int = 3
    block_s: float = 10.0
    adopt_min_z: float = 2.0
    adopt_min_gain_deg: float = 1.0
    adopt_norm_tolerance_pct: float = 5.0

    def __post_init__(self) -> None:
        _validate(
            self,
            [
                *_each(("lag_s", "smooth_s", "block_s", "mad_k", "mad_k_low"), _POSITIVE_NUMBER),
                ("mad_k_low", _Rule(lambda v: v <= self.mad_k, "<= mad_k")),
                ("max_iter", _integer_at_least(1)),
                *_each(
                    ("adopt_min_z", "adopt_min_gain_deg", "adopt_norm_tolerance_pct"), _NONNEGATIVE_NUMBER
                ),
            ],
        )


@dataclass(frozen=True)
class StoreParams:
    """Checks of a stored calibration against a session (:mod:`omotion.calibration.store`).

    A stored calibration is refused for a session when, applied to it, the session's mean field norm is
    off the stored field strength by more than ``max_field_dev_pct`` (%), its field-norm std exceeds
    ``max_norm_std_pct`` (% of B), or its mean dip differs from the stored dip by more than
    ``max_dip_dev_deg`` (degrees): the device was dropped, a magnet glued on, or it is elsewhere.

    Attributes
    ----------
    max_field_dev_pct
        Largest deviation of the session's mean field norm from the stored field strength, % of the
        stored strength (default 5).
    max_norm_std_pct
        Largest std of the session's field norm under the stored calibration, % of B (default 5).
    max_dip_dev_deg
        Largest difference of the session's mean dip from the stored dip, degrees (default 3).
    """

    max_field_dev_pct: float = 5.0
    max_norm_std_pct: float = 5.0
    max_dip_dev_deg: float = 3.0

    def __post_init__(self) -> None:
        _validate(self, _each((f.name for f in dataclasses.fields(self)), _POSITIVE_NUMBER))


@dataclass(frozen=True)
class RestParams:
    """Rest detection (gyroscope bias, accelerometer check).

    A sample is at rest when, over a centred window of ``window_s``, the standard deviation of every
    gyroscope axis is below ``gyr_std_max_rad_s``, that of every accelerometer axis below
    ``acc_std_max_m_s2``, and the mean rate below ``gyr_mean_max_rad_s`` (a steady slow rotation
    about the vertical has low variance on both sensors; a rate above any plausible bias is not rest).
    Runs shorter than ``min_duration_s`` are not used.

    Attributes
    ----------
    window_s
        Length of the centred window the standard deviations and the mean rate are taken over, s
        (default 0.5).
    gyr_std_max_rad_s
        Largest standard deviation of each gyroscope axis in the window, rad/s (default 0.03).
    acc_std_max_m_s2
        Largest standard deviation of each accelerometer axis in the window, m/s² (default 0.1).
    gyr_mean_max_rad_s
        Largest mean rotation rate in the window (bias included), rad/s (default 0.15).
    min_duration_s
        Shortest run of rest samples that is used, s (default 1).
    """

    window_s: float = 0.5
    gyr_std_max_rad_s: float = 0.03
    acc_std_max_m_s2: float = 0.1
    gyr_mean_max_rad_s: float = 0.15
    min_duration_s: float = 1.0

    def __post_init__(self) -> None:
        finite_positive = _Rule(lambda v: math.isfinite(v) and v > 0, "a finite number > 0")
        _validate(
            self,
            _each(
                ("window_s", "gyr_std_max_rad_s", "acc_std_max_m_s2", "gyr_mean_max_rad_s", "min_duration_s"),
                finite_positive,
            ),
        )


@dataclass(frozen=True)
class GateThresholds:
    """Quality gate thresholds (pass / warn / fail).

    Residual RMS of ``|M| − B``: pass below ``residual_ut`` (the paper's "residual below 1", IV.A),
    warn below ``residual_ut_warn``, else fail. Field-norm std (% of B): pass ≤ ``norm_std_pct_pass``,
    warn ≤ ``norm_std_pct_warn``, else fail. Sphere coverage (%): pass ≥ ``coverage_pct_pass``, warn ≥
    ``coverage_pct_warn``, else fail. Dip-angle std above ``dip_std_deg_warn`` warns. The accelerometer
    norm at rest off g by more than ``acc_norm_tol_pct`` warns; no rest segment warns (bias unknown).
    With a separate sweep, the session's own field under the sweep's fit warns when its mean is off B
    by more than ``session_field_dev_pct_warn`` % (the sweep was made elsewhere, or on another
    device) or its norm std exceeds ``session_norm_std_pct_warn`` % of B (a disturbed session).

    Attributes
    ----------
    residual_ut
        Residual RMS of ``|M| − B`` below which the fit passes, µT (default 1).
    residual_ut_warn
        Residual RMS below which it warns (above: fail), µT (default 2); at least ``residual_ut``.
    norm_std_pct_pass
        Field-norm std at or below which the fit passes, % of B (default 2).
    norm_std_pct_warn
        Field-norm std at or below which it warns (above: fail), % of B (default 3.5).
    coverage_pct_pass
        Sphere coverage at or above which the fit passes, % (default 50).
    coverage_pct_warn
        Sphere coverage at or above which it warns (below: fail), % (default 30).
    dip_std_deg_warn
        Dip-angle std above which the gate warns, degrees (default 5).
    acc_norm_tol_pct
        Deviation of the accelerometer norm at rest from g above which the gate warns, % of g
        (default 3).
    session_field_dev_pct_warn
        With a separate sweep: deviation of the session's mean field from B above which the gate
        warns, % of B (default 5).
    session_norm_std_pct_warn
        With a separate sweep: session field-norm std above which the gate warns, % of B (default 5).
    """

    residual_ut: float = 1.0
    residual_ut_warn: float = 2.0
    norm_std_pct_pass: float = 2.0
    norm_std_pct_warn: float = 3.5
    coverage_pct_pass: float = 50.0
    coverage_pct_warn: float = 30.0
    dip_std_deg_warn: float = 5.0
    acc_norm_tol_pct: float = 3.0
    session_field_dev_pct_warn: float = 5.0
    session_norm_std_pct_warn: float = 5.0

    def __post_init__(self) -> None:
        _validate(
            self,
            [
                *_each((f.name for f in dataclasses.fields(self)), _POSITIVE_NUMBER),
                ("residual_ut", _Rule(lambda v: v <= self.residual_ut_warn, "<= residual_ut_warn")),
                ("norm_std_pct_pass", _Rule(lambda v: v <= self.norm_std_pct_warn, "<= norm_std_pct_warn")),
                (
                    "coverage_pct_pass",
                    _Rule(
                        lambda v: self.coverage_pct_warn <= v <= 100,
                        "coverage_pct_warn <= coverage_pct_pass <= 100",
                    ),
                ),
            ],
        )

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in dataclasses.asdict(self).items()}


@dataclass(frozen=True)
class AccFitParams:
    """Accelerometer multi-position fit (:mod:`omotion.calibration.accelerometer`).

    Attributes
    ----------
    min_positions
        Fewest static positions (rest segments) a fit is attempted with; fewer: no accelerometer
        calibration (reported, not an error of the stage).
    min_segment_s
        Shortest rest segment that counts as a static position, s.
    position_noise_m_s2
        1σ of one position's ``|a| − g`` after calibration (averaging noise, residual motion), m/s².
    bias_prior_m_s2, scale_prior, misalignment_prior_rad
        1σ of the priors on the bias (m/s²), the scale factors (fraction) and the axis
        non-orthogonality (rad): what a consumer MEMS accelerometer may have after its factory trim.
    gravity_m_s2
        Gravity the calibrated norm is fitted to, m/s² (its exact local value does not change directions).
    """

    min_positions: int = 4
    min_segment_s: float = 1.0
    position_noise_m_s2: float = 0.01
    bias_prior_m_s2: float = 0.2
    scale_prior: float = 0.03
    misalignment_prior_rad: float = 0.02
    gravity_m_s2: float = 9.80665

    def __post_init__(self) -> None:
        _validate(
            self,
            [
                ("min_positions", _integer_at_least(2, bool_ok=False)),
                *_each(
                    (
                        "min_segment_s",
                        "position_noise_m_s2",
                        "bias_prior_m_s2",
                        "scale_prior",
                        "misalignment_prior_rad",
                        "gravity_m_s2",
                    ),
                    _POSITIVE_NUMBER,
                ),
            ],
        )


@dataclass(frozen=True)
class CalibrationParams:
    """Everything :func:`omotion.calibration.calibrate` is tuned by.

    Attributes
    ----------
    mag
        Magnetometer fit (:class:`MagFitParams`, table ``[magnetometer]``).
    rest
        Rest detection (:class:`RestParams`, table ``[rest]``).
    gate
        Quality gate thresholds (:class:`GateThresholds`, table ``[gate]``).
    acc
        Accelerometer fit (:class:`AccFitParams`, table ``[accelerometer]``).
    consistency
        Field consistency with the gyroscope (:class:`ConsistencyParams`, table ``[consistency]``).
    store
        Checks of a stored calibration (:class:`StoreParams`, table ``[store]``).
    """

    mag: MagFitParams = field(default_factory=MagFitParams)
    rest: RestParams = field(default_factory=RestParams)
    gate: GateThresholds = field(default_factory=GateThresholds)
    acc: AccFitParams = field(default_factory=AccFitParams)
    consistency: ConsistencyParams = field(default_factory=ConsistencyParams)
    store: StoreParams = field(default_factory=StoreParams)


def _from_table(cls: type, table: dict[str, Any], where: str, source: str | None = None) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"[{where}] must be a table", found=type(table).__name__)
    reject_unknown_keys(
        table,
        (f.name for f in dataclasses.fields(cls)),
        where=source,
        error=ConfigError,
        section=f"[{where}]",
    )
    try:
        return cls(**table)
    except TypeError as exc:
        raise ConfigError(f"[{where}]: {exc}") from exc


def params_from_dict(d: dict[str, Any], *, where: str | None = None) -> CalibrationParams:
    """:class:`CalibrationParams` from a dict with optional ``magnetometer``, ``rest``, ``gate``,
    ``accelerometer``, ``consistency``, ``store`` tables (``where``: the file it came from, named in
    errors).
    """
    reject_unknown_keys(
        d,
        ("magnetometer", "rest", "gate", "accelerometer", "consistency", "store"),
        where=where,
        error=ConfigError,
        section="calibration config",
        noun="table",
    )
    return CalibrationParams(
        mag=_from_table(MagFitParams, d.get("magnetometer", {}), "magnetometer", where),
        rest=_from_table(RestParams, d.get("rest", {}), "rest", where),
        gate=_from_table(GateThresholds, d.get("gate", {}), "gate", where),
        acc=_from_table(AccFitParams, d.get("accelerometer", {}), "accelerometer", where),
        consistency=_from_table(ConsistencyParams, d.get("consistency", {}), "consistency", where),
        store=_from_table(StoreParams, d.get("store", {}), "store", where),
    )


def load_params(path: str | os.PathLike[str] | None = None) -> CalibrationParams:
    """Parameters from ``path`` (required to exist when given) or ``configs/calibration.toml``
    (built-in defaults when absent).
    """
    if path is None:
        d = load_toml("calibration.toml")
    else:
        d = load_toml(path, required=True)
    return params_from_dict(d, where="calibration.toml" if path is None else str(path))
