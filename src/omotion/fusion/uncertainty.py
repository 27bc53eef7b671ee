"""Calibration of the smoother's reported uncertainty (σ): the rule, its inputs and its fit.

The estimates never depend on anything here: only the reported covariance (``cov_rad2``) and the
σ of the angles derived from it (``sigma_deg``) do.

The rule (:class:`SigmaModelParams`, the ``sigma_*`` keys of ``SmootherParams``)
-------------------------------------------------------------------------------
With ``C`` the filter's attitude covariance (earth frame, rad², already × ``sigma_scale``²; tilt =
the x, y block, heading = the z entry)::

    C' = D C D + (a ρ)² e_z e_zᵀ,       D = diag(c_t, c_t, c_h)

* ``c_h`` (``heading_scale``) and ``c_t`` (``tilt_scale``) rescale the heading and the tilt part
  apart: the two come from different passes with noise levels chosen for accuracy, not for
  consistency, and on BROAD they are wrong in opposite directions (heading 2σ several times the
  error, tilt σ at rest only the white acc noise).
* ``ρ`` is measured in the session itself: the local RMS (centred window ``window_s``) of the
  magnetometer heading residual, ``atan2(m_E, m_N)`` of the field rotated to the earth frame with
  the final estimate, on the samples the filter used, low-passed over ``lowpass_s`` (the sensor
  noise averages out; what remains is field error the filter did not model: inhomogeneity,
  a nearby magnet inside the disturbance tolerances). ``a`` (``residual_gain``) turns it into
  heading variance. Where the field was rejected or absent, ρ is what the window's used samples say
  (0 without any).

Per-session terms (measured on BROAD, **off by default**: ``b = g_h = g_t = 0``; see below)::

    C'_zz += b² + (g_h κ)²,      C'_xx, C'_yy += ½ (b² + (g_t ω_h)²)

* ``b`` (``floor_deg``) a σ floor on heading and tilt alike (calibration residuals the filter does
  not model).
* ``κ`` the local RMS (``correction_window_s``) of the backward pass's correction of the forward
  pass's heading (``diagnostics["heading_correction_rad"]``, rad): an observable of the heading
  error that needs no truth (where the field disagrees with what the forward pass predicted, the
  backward pass changes the heading); ``g_h`` (``correction_gain``) turns it into heading σ.
* ``ω_h`` the local RMS (``rate_window_s``) of the horizontal earth-frame rotation rate, rad/s;
  ``g_t`` (``tilt_rate_s``, s) a timing error (the sample delay's uncertainty) turned into tilt σ.

Both scales are positive and every added term is ≥ 0, so ``C'`` stays positive definite;
``c_h = c_t = 1, a = b = g_h = g_t = 0`` is ``C``.

Why the per-session terms are off: under leave-one-trial-out on the 14 shared BROAD trials the
heading term puts the heading coverage in 90-98 % on 10 of the 13 trials but 27 (the scales
alone: 1), with ``c_h`` ≈ 0.15 and ``g_h`` ≈ 1.6: the heading σ then rests on ``κ``. On the
product simulator's arm-raise session that collapses the heading coverage (100 % → 9-39 %: errors
the forward and backward passes share leave ``κ`` small) and the total (99 % → 37-46 %), where
today's wide heading σ hides a tilt under-covered at 44 %; the floor and the rate term do not move
the BROAD table by more than a trial and cost the simulated fast rotations their tilt coverage.
Numbers: ``docs/decisions.md``, "±2σ per session (issue 12 item 3)".

Fit (:func:`fit_sigma_model`) and judgement (:func:`leave_one_trial_out`)
--------------------------------------------------------------------------
The grids (:class:`SigmaGrids`) say which parameters are fitted; the default, :data:`SCALES_ONLY`,
fits the two scales (the default rule); ``SigmaGrids()`` fits the per-session terms too (the heading
part ``c_h, g_h`` and the tilt part ``c_t, g_t`` each on its own component for every floor ``b`` of
the grid, the floor whose two losses sum lowest). The band loss is flat inside the band, and the
first zero-loss grid point (the smallest scale) wins: the fit leans to the band's lower side.

Each scale is chosen on its own component: ``c_h`` on the heading coverage (heading error within
``2·sqrt(C'_zz)``), ``c_t`` on the inclination coverage (inclination error within
``2·sqrt(C'_xx + C'_yy)``), each on a grid minimising ``Σ_trials 4·max(91 − cov, 0)² +
max(cov − 97, 0)²`` minus its largest term (one trial with an error no statistic of the session
sees — a magnet fixed to the sensor — does not drag the others; under-coverage weighted 4×: a
too-small σ misleads, a too-large one only costs resolution). Fitting both on the coverage of the
total error instead does not identify them: the bound ``2·sqrt(trace)`` can trade heading for tilt
(on synthetic trials with known factors 0.5 and 2 that fit returned 0.1 and ~4; on BROAD it ran to
the grid's edge). ``a`` and the two windows are fixed (see ``docs/decisions.md``). The bench's
coverage (:mod:`omotion.fusion.metrics`: total error within ``2·sqrt(trace C')``) is what the
tables report; it is computed by the bench's own function. Leave-one-trial-out: fit on all trials
but one, score the one left out, for each.

Why the total coverage of a calibrated σ sits above 95 %: for a Gaussian error whose two
components each have their true σ, ``P(|e| ≤ 2·sqrt(trace))`` is 95.4 % when one component
dominates and up to 99.3 % when three contribute equally (χ²₃ ≤ 12), so a σ calibrated per
angle — what a clinician reads, roll/pitch/yaw ± 2σ — puts the bench's total coverage at
97-100 % on most trials. An upper limit of 98 % on the total can be met only by under-stating one
component.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields

import numpy as np

from ..conventions import quat_conj, quat_mul, quat_rotate, wrap_angle
from ..errors import FusionError
from ..records import Orientation
from .metrics import error_series_deg, total_coverage_2sigma_pct

__all__ = [
    "RULE_OFF",
    "SigmaModelParams",
    "heading_residual_rad",
    "residual_level_rad2",
    "heading_difference_rad",
    "correction_level_rad2",
    "horizontal_rate2",
    "calibrated_cov",
    "apply_sigma_model",
    "SigmaTrial",
    "sigma_trial",
    "coverage_pct",
    "component_coverage_pct",
    "orientation_component_coverage_pct",
    "SigmaGrids",
    "SCALES_ONLY",
    "SigmaFit",
    "fit_sigma_model",
    "LotoRow",
    "LotoResult",
    "leave_one_trial_out",
]

#: Smoother parameters that switch the σ rule off (the filter's own covariance): what the σ
#: benchmark caches and the rule's tests compare against.
RULE_OFF = {
    "sigma_heading_scale": 1.0,
    "sigma_tilt_scale": 1.0,
    "sigma_residual_gain": 0.0,
    "sigma_floor_deg": 0.0,
    "sigma_correction_gain": 0.0,
    "sigma_tilt_rate_s": 0.0,
}


@dataclass(frozen=True)
class SigmaModelParams:
    """Parameters of the σ rule (module docstring).

    Attributes
    ----------
    heading_scale
        ``c_h``, dimensionless factor on the heading σ of the filter.
    tilt_scale
        ``c_t``, dimensionless factor on the tilt σ of the filter.
    residual_gain
        ``a``, dimensionless: heading σ added per unit of the measured residual level ρ.
    residual_lowpass_s
        Centred moving-mean length applied to the heading residual before its level is taken, s.
    residual_window_s
        Centred window of the local RMS of the low-passed residual, s.
    floor_deg
        ``b``, deg: σ added (in quadrature) to the heading and to the tilt alike, the error level no
        term of the filter models (accelerometer and magnetometer calibration residuals, the
        reference's own alignment).
    correction_gain
        ``g_h``, dimensionless: heading σ added per unit of ``κ``, the local RMS of the backward
        pass's correction of the forward pass's heading (``diagnostics["heading_correction_rad"]``;
        0 without a backward pass).
    correction_window_s
        Centred window of that local RMS, s.
    tilt_rate_s
        ``g_t``, s: tilt σ added per unit of the horizontal earth-frame rotation rate (rad/s, local
        RMS): a timing error (sample delay, clock of the reference) of ``g_t`` seconds turns the
        rotation into that much attitude error.
    rate_window_s
        Centred window of the rate's local RMS, s.
    """

    heading_scale: float = 1.0
    tilt_scale: float = 1.0
    residual_gain: float = 0.0
    residual_lowpass_s: float = 5.0
    residual_window_s: float = 10.0
    floor_deg: float = 0.0
    correction_gain: float = 0.0
    correction_window_s: float = 10.0
    tilt_rate_s: float = 0.0
    rate_window_s: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
                raise FusionError(
                    "invalid parameter",
                    where=f"SigmaModelParams.{f.name}",
                    expected="a finite number",
                    found=repr(v),
                )
            zero_ok = f.name in _ZERO_OK
            if v < 0 or (v == 0 and not zero_ok):
                raise FusionError(
                    "invalid parameter",
                    where=f"SigmaModelParams.{f.name}",
                    expected=">= 0" if zero_ok else "> 0",
                    found=repr(v),
                )

    @property
    def identity(self) -> bool:
        """True when the rule leaves the covariance as the filter gave it."""
        return (
            self.heading_scale == 1.0
            and self.tilt_scale == 1.0
            and self.residual_gain == 0.0
            and self.floor_deg == 0.0
            and self.correction_gain == 0.0
            and self.tilt_rate_s == 0.0
        )


#: parameters of :class:`SigmaModelParams` that may be 0 (their term off)
_ZERO_OK = ("residual_gain", "floor_deg", "correction_gain", "tilt_rate_s")


def heading_residual_rad(quat: np.ndarray, mag: np.ndarray | None, used: np.ndarray | None) -> np.ndarray:
    """(N,) heading of the field rotated to the earth frame with ``quat`` (rad, 0 = north), NaN where
    ``used`` is False or the field is absent.

    Parameters
    ----------
    quat : (N, 4) wxyz sensor → ENU, the final estimate.
    mag : (N, 3) µT sensor frame (NaN rows where absent), or None.
    used : (N,) bool, the samples the filter's heading update used (``diagnostics["mag_used"]``).
    """
    n = len(quat)
    if mag is None or used is None:
        return np.full(n, np.nan)
    e = quat_rotate(quat, np.asarray(mag, dtype=float))
    r = wrap_angle(np.arctan2(e[:, 0], e[:, 1]))
    return np.where(np.asarray(used, dtype=bool) & np.isfinite(r), r, np.nan)


def _moving_nanmean(x: np.ndarray, w: int) -> np.ndarray:
    """Centred moving mean of (N,) over ``w`` samples ignoring NaN (NaN where the window has none)."""
    ok = np.isfinite(x)
    c = np.concatenate([[0.0], np.cumsum(np.where(ok, x, 0.0))])
    cn = np.concatenate([[0], np.cumsum(ok)])
    n = len(x)
    i = np.arange(n)
    lo = np.clip(i - w // 2, 0, n)
    hi = np.clip(i + w // 2 + 1, 0, n)
    cnt = cn[hi] - cn[lo]
    return np.where(cnt > 0, (c[hi] - c[lo]) / np.maximum(cnt, 1), np.nan)


def residual_level_rad2(
    residual_rad: np.ndarray, sample_rate_hz: float, params: SigmaModelParams
) -> np.ndarray:
    """(N,) ρ², rad²: local mean square (``residual_window_s``) of the residual after a centred moving
    mean of ``residual_lowpass_s``; 0 where no residual is available in the window.
    """
    lp = _moving_nanmean(residual_rad, max(1, int(round(params.residual_lowpass_s * sample_rate_hz))))
    ms = _moving_nanmean(lp * lp, max(1, int(round(params.residual_window_s * sample_rate_hz))))
    return np.nan_to_num(ms, nan=0.0)


def heading_difference_rad(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """(N,) rad in (-π, π]: the rotation about up of ``q_a ⊗ q_b⁻¹`` ((N, 4) wxyz sensor → ENU each),
    the heading by which ``q_a`` differs from ``q_b`` (as :func:`omotion.fusion.smoother.
    compose_heading_tilt` takes it).
    """
    d = quat_mul(np.asarray(q_a, dtype=float), quat_conj(np.asarray(q_b, dtype=float)))
    return wrap_angle(2.0 * np.arctan2(d[:, 3], d[:, 0]))


def correction_level_rad2(
    correction_rad: np.ndarray | None, n: int, sample_rate_hz: float, params: SigmaModelParams
) -> np.ndarray:
    """(N,) κ², rad²: local mean square (centred ``correction_window_s``) of the backward pass's
    heading correction (N,) rad; zeros when there is none (a forward-only run).
    """
    if correction_rad is None:
        return np.zeros(n)
    c = np.asarray(correction_rad, dtype=float)
    w = max(1, int(round(params.correction_window_s * sample_rate_hz)))
    return np.nan_to_num(_moving_nanmean(c * c, w), nan=0.0)


def horizontal_rate2(
    quat: np.ndarray,
    gyr: np.ndarray,
    bias: np.ndarray | None,
    sample_rate_hz: float,
    params: SigmaModelParams,
) -> np.ndarray:
    """(N,) (rad/s)²: local mean square (centred ``rate_window_s``) of the horizontal part of the
    earth-frame rotation rate ``R(q)(ω − b)`` (``gyr`` (N, 3) rad/s sensor frame, ``bias`` (N, 3) or
    (3,) rad/s or None), the rate that turns a timing error into a tilt error.
    """
    w = np.asarray(gyr, dtype=float)
    if bias is not None:
        w = w - np.asarray(bias, dtype=float)
    e = quat_rotate(np.asarray(quat, dtype=float), w)
    h2 = e[:, 0] ** 2 + e[:, 1] ** 2
    return np.nan_to_num(
        _moving_nanmean(h2, max(1, int(round(params.rate_window_s * sample_rate_hz)))), nan=0.0
    )


def calibrated_cov(
    cov_rad2: np.ndarray,
    rho2_rad2: np.ndarray | None,
    params: SigmaModelParams,
    kappa2_rad2: np.ndarray | None = None,
    rate2_rad2_s2: np.ndarray | None = None,
) -> np.ndarray:
    """(N, 3, 3) the rule's covariance (module docstring) from the filter's (N, 3, 3) ``C``: ``D C D``,
    heading variance + ``(a ρ)² + b² + (g_h κ)²``, tilt variance (x + y, added half to each) +
    ``b² + (g_t ω_h)²``. ``kappa2_rad2`` and ``rate2_rad2_s2`` (N,) are needed when their gains are
    not 0.
    """
    d = np.array([params.tilt_scale, params.tilt_scale, params.heading_scale])
    out = np.asarray(cov_rad2, dtype=float) * (d[:, None] * d[None, :])
    if rho2_rad2 is not None and params.residual_gain > 0.0:
        out[:, 2, 2] += params.residual_gain**2 * rho2_rad2
    if params.floor_deg == 0.0 and params.correction_gain == 0.0 and params.tilt_rate_s == 0.0:
        return out
    b2 = math.radians(params.floor_deg) ** 2
    head = np.full(len(out), b2)
    tilt = np.full(len(out), b2)
    for gain, level, name in (
        (params.correction_gain, kappa2_rad2, "kappa2_rad2"),
        (params.tilt_rate_s, rate2_rad2_s2, "rate2_rad2_s2"),
    ):
        if gain > 0.0 and level is None:
            raise FusionError(
                "the σ rule's term has no input", where="calibrated_cov", expected=name, found="None"
            )
    if params.correction_gain > 0.0:
        head += params.correction_gain**2 * kappa2_rad2
    if params.tilt_rate_s > 0.0:
        tilt += params.tilt_rate_s**2 * rate2_rad2_s2
    out[:, 2, 2] += head
    out[:, 0, 0] += 0.5 * tilt
    out[:, 1, 1] += 0.5 * tilt
    return out


#: samples per block of :func:`apply_sigma_model` (bounds its temporaries to a few MB)
SIGMA_BLOCK = 65536


def apply_sigma_model(
    orientation: Orientation,
    mag: np.ndarray | None,
    sample_rate_hz: float,
    params: SigmaModelParams,
    *,
    gyr: np.ndarray | None = None,
    in_place: bool = False,
) -> Orientation:
    """``orientation`` with ``cov_rad2`` and ``sigma_deg`` replaced by the rule's (estimates untouched).

    ``mag`` (N, 3) µT is the field the filter was given (NaN rows where absent, or None); ``gyr``
    (N, 3) rad/s its rates (needed when ``tilt_rate_s`` > 0; the bias is the record's). The rule is
    applied in blocks of :data:`SIGMA_BLOCK` samples (every step is per sample, so the result does not
    depend on it); with ``in_place`` the record's own ``cov_rad2`` and ``sigma_deg`` arrays (float64,
    C-contiguous) are overwritten instead of new ones allocated: for a caller that owns them (the
    smoother's fresh record), it saves the (N, 3, 3) and (N, 3) copies at the peak of a long session.
    """
    import dataclasses

    if orientation.cov_rad2 is None or params.identity:
        return orientation
    o = orientation
    terms = sigma_terms(
        o.quat, o.diagnostics, o.gyro_bias_rad_s, mag, sample_rate_hz, params, gyr=gyr,
        heading_available=o.heading_available,
    )  # fmt: skip
    n = len(o.quat)
    c_in = o.cov_rad2
    if in_place and o.sigma_deg is not None:
        cov, sig = c_in, o.sigma_deg
    else:
        cov, sig = np.empty((n, 3, 3)), np.empty((n, 3))
    for a in range(0, n, SIGMA_BLOCK):
        b = min(n, a + SIGMA_BLOCK)
        cov[a:b], sig[a:b] = sigma_block(terms, a, c_in[a:b], o.quat[a:b], o.euler_deg[a:b], params)
    if not o.heading_available:
        sig[:, 2] = np.nan
    return dataclasses.replace(orientation, cov_rad2=cov, sigma_deg=sig)


@dataclass(frozen=True)
class SigmaTerms:
    """The σ rule's per-sample levels of a whole estimate (:func:`sigma_terms`), each (N,) or None
    (term off): ``rho2`` the heading residual level, rad²; ``kappa2`` the correction level, rad²;
    ``rate2`` the horizontal rate ω_h², rad²/s². They need the whole estimate (windows, low-pass);
    the rule itself is then per sample (:func:`sigma_block`), so it can run block by block.
    """

    rho2: np.ndarray | None
    kappa2: np.ndarray | None
    rate2: np.ndarray | None


def sigma_terms(
    quat: np.ndarray,
    diagnostics: Mapping[str, np.ndarray],
    gyro_bias_rad_s: np.ndarray | None,
    mag: np.ndarray | None,
    sample_rate_hz: float,
    params: SigmaModelParams,
    *,
    gyr: np.ndarray | None = None,
    heading_available: bool = True,
) -> SigmaTerms:
    """The :class:`SigmaTerms` of an estimate (``quat`` (N, 4), its ``diagnostics``
    ``mag_used`` / ``heading_correction_rad`` and gyro bias) for :func:`apply_sigma_model`.
    """
    rho2 = None
    if params.residual_gain > 0.0 and heading_available:
        r = heading_residual_rad(quat, mag, diagnostics.get("mag_used"))
        rho2 = residual_level_rad2(r, sample_rate_hz, params)
    n = len(quat)
    fs = float(sample_rate_hz)
    kappa2 = rate2 = None
    if params.correction_gain > 0.0:
        kappa2 = correction_level_rad2(diagnostics.get("heading_correction_rad"), n, fs, params)
    if params.tilt_rate_s > 0.0:
        if gyr is None:
            raise FusionError(
                "the σ rule's rate term needs the gyroscope",
                where="apply_sigma_model",
                expected="gyr (N, 3) rad/s",
                found="None",
            )
        rate2 = horizontal_rate2(quat, gyr, gyro_bias_rad_s, fs, params)
    return SigmaTerms(rho2, kappa2, rate2)


def sigma_block(
    terms: SigmaTerms,
    lo: int,
    cov_rad2: np.ndarray,
    quat: np.ndarray,
    euler_deg: np.ndarray,
    params: SigmaModelParams,
) -> tuple[np.ndarray, np.ndarray]:
    """The rule on the samples ``lo .. lo + M - 1``: their covariance (M, 3, 3) rad² and Euler σ
    (M, 3) degrees from the filter's ``cov_rad2`` (M, 3, 3), ``quat`` (M, 4) and ``euler_deg``
    (M, 3) (per sample: any cut gives the same numbers; the yaw σ of a run without heading is the
    caller's to blank).
    """
    from .smoother import euler_sigma_deg

    hi = lo + len(cov_rad2)

    def part(x: np.ndarray | None) -> np.ndarray | None:
        return None if x is None else x[lo:hi]

    cov = calibrated_cov(cov_rad2, part(terms.rho2), params, part(terms.kappa2), part(terms.rate2))
    return cov, euler_sigma_deg(quat, cov, np.deg2rad(euler_deg))


# ------------------------------------------------------------------------------------------------
# fit and leave-one-trial-out
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SigmaTrial:
    """What the fit needs of one trial, on its scored samples (movement, finite truth), M of them.

    ``total_error_deg``, ``heading_error_deg``, ``inclination_error_deg`` (M,) the bench's errors
    (:func:`omotion.fusion.metrics.error_series_deg`); ``tilt_var_rad2``, ``heading_var_rad2`` (M,)
    the filter's tilt (x + y) and heading (z) variances, rule not applied; ``rho2_rad2`` (M,) the
    residual level ρ²; ``rmse_deg`` the total RMSE; ``kappa2_rad2`` (M,) the correction level κ²
    and ``rate2_rad2_s2`` (M,) the horizontal rate ω_h² (None: zeros). Every coverage needs only
    these: the rule changes the tilt variance to ``c_t² tilt + b² + g_t² ω_h²`` and the heading one
    to ``c_h² heading + a² ρ² + b² + g_h² κ²``.
    """

    name: str
    total_error_deg: np.ndarray
    heading_error_deg: np.ndarray
    inclination_error_deg: np.ndarray
    tilt_var_rad2: np.ndarray
    heading_var_rad2: np.ndarray
    rho2_rad2: np.ndarray
    rmse_deg: float
    kappa2_rad2: np.ndarray | None = None
    rate2_rad2_s2: np.ndarray | None = None


def sigma_trial(
    name: str,
    orientation: Orientation,
    q_true: np.ndarray,
    movement: np.ndarray | None,
    mag: np.ndarray | None,
    sample_rate_hz: float,
    params: SigmaModelParams,
    gyr: np.ndarray | None = None,
) -> SigmaTrial:
    """Collect a :class:`SigmaTrial` from a run with the rule not applied (``params`` gives the
    windows; ``gyr`` (N, 3) rad/s the rates, for the rate term: without them ω_h = 0).
    """
    if orientation.cov_rad2 is None:
        raise FusionError("the filter reports no covariance", where=name, expected="cov_rad2", found="None")
    e = error_series_deg(orientation.quat, q_true)
    tot = e["total"]
    m = np.isfinite(tot) & (np.ones(len(tot), bool) if movement is None else np.asarray(movement, bool))
    if not m.any():
        raise FusionError(
            "no movement sample with finite truth to score", where=name, expected="at least one", found="0"
        )
    n = len(tot)
    r = heading_residual_rad(orientation.quat, mag, orientation.diagnostics.get("mag_used"))
    rho2 = residual_level_rad2(r, sample_rate_hz, params)
    kappa2 = correction_level_rad2(
        orientation.diagnostics.get("heading_correction_rad"), n, sample_rate_hz, params
    )
    rate2 = (
        np.zeros(n)
        if gyr is None
        else horizontal_rate2(orientation.quat, gyr, orientation.gyro_bias_rad_s, sample_rate_hz, params)
    )
    c = orientation.cov_rad2[m]
    return SigmaTrial(
        name=name,
        total_error_deg=tot[m],
        heading_error_deg=e["heading"][m],
        inclination_error_deg=e["inclination"][m],
        tilt_var_rad2=c[:, 0, 0] + c[:, 1, 1],
        heading_var_rad2=c[:, 2, 2].copy(),
        rho2_rad2=rho2[m],
        rmse_deg=float(np.sqrt(np.mean(tot[m] ** 2))),
        kappa2_rad2=kappa2[m],
        rate2_rad2_s2=rate2[m],
    )


def _variances(trial: SigmaTrial, params: SigmaModelParams) -> tuple[np.ndarray, np.ndarray]:
    """(tilt, heading) variances (rad²) of ``trial`` under the rule."""
    b2 = math.radians(params.floor_deg) ** 2
    tilt = params.tilt_scale**2 * trial.tilt_var_rad2 + b2
    head = params.heading_scale**2 * trial.heading_var_rad2 + params.residual_gain**2 * trial.rho2_rad2 + b2
    if params.tilt_rate_s > 0.0 and trial.rate2_rad2_s2 is not None:
        tilt = tilt + params.tilt_rate_s**2 * trial.rate2_rad2_s2
    if params.correction_gain > 0.0 and trial.kappa2_rad2 is not None:
        head = head + params.correction_gain**2 * trial.kappa2_rad2
    return tilt, head


def coverage_pct(trial: SigmaTrial, params: SigmaModelParams) -> float:
    """The bench's 2σ coverage (%) of ``trial`` under the rule ``params``: total error within
    ``2·sqrt(trace cov)``, computed by the bench's own function
    (``metrics.total_coverage_2sigma_pct``) on a
    covariance with the rule's trace (diagonal: that coverage reads only the trace).
    """
    n = len(trial.total_error_deg)
    tilt, head = _variances(trial, params)
    cov = np.zeros((n, 3, 3))
    cov[:, 0, 0] = tilt
    cov[:, 2, 2] = head
    out = total_coverage_2sigma_pct(cov, trial.total_error_deg, np.ones(n, dtype=bool))
    return float("nan") if out is None else out


def component_coverage_pct(trial: SigmaTrial, params: SigmaModelParams) -> tuple[float, float]:
    """Per component (%): heading error within 2σ of the heading (``2·sqrt(cov_zz)``) and inclination
    error within 2σ of the tilt (``2·sqrt(cov_xx + cov_yy)``), on the same samples as the bench.
    """
    tilt, head = _variances(trial, params)
    return (
        float(100.0 * np.mean(trial.heading_error_deg <= 2.0 * np.rad2deg(np.sqrt(head)))),
        float(100.0 * np.mean(trial.inclination_error_deg <= 2.0 * np.rad2deg(np.sqrt(tilt)))),
    )


def orientation_component_coverage_pct(
    orientation: Orientation, q_true: np.ndarray, movement: np.ndarray | None = None
) -> tuple[float, float] | None:
    """Heading and inclination 2σ coverage (%) of a filter's output, on the bench's samples (movement,
    finite truth, finite covariance): heading error within ``2·sqrt(cov_zz)``, inclination error
    within ``2·sqrt(cov_xx + cov_yy)``. None without a covariance or without a sample.

    For the BROAD bench table beside the total coverage (``metrics.coverage_2sigma_pct``).
    """
    if orientation.cov_rad2 is None:
        return None
    e = error_series_deg(orientation.quat, q_true)
    c = orientation.cov_rad2
    head, tilt = c[:, 2, 2], c[:, 0, 0] + c[:, 1, 1]
    m = np.isfinite(e["total"]) & np.isfinite(head) & np.isfinite(tilt)
    if movement is not None:
        m &= np.asarray(movement, dtype=bool)
    if not m.any():
        return None
    two_h = 2.0 * np.rad2deg(np.sqrt(np.maximum(head[m], 0.0)))
    two_t = 2.0 * np.rad2deg(np.sqrt(np.maximum(tilt[m], 0.0)))
    return (
        float(100.0 * np.mean(e["heading"][m] <= two_h)),
        float(100.0 * np.mean(e["inclination"][m] <= two_t)),
    )


#: the grids of the fit (relative to the filter's covariance × ``sigma_scale``²)
HEADING_GRID = tuple(round(0.05 * i, 3) for i in range(2, 41))  # 0.10 … 2.00
TILT_GRID = (0.05, 0.1) + tuple(round(0.25 * i, 3) for i in range(1, 33))  # 0.05, 0.1, 0.25 … 8.00
CORRECTION_GRID = tuple(round(0.2 * i, 3) for i in range(0, 16))  # 0 … 3.0
RATE_GRID = tuple(round(0.0005 * i, 4) for i in range(0, 7))  # 0 … 3 ms
FLOOR_GRID = tuple(round(0.05 * i, 3) for i in range(0, 9))  # 0 … 0.4°
LOW_PCT, HIGH_PCT, UNDER_WEIGHT = 91.0, 97.0, 4.0


@dataclass(frozen=True)
class SigmaGrids:
    """The values the fit tries: the heading part on ``heading × correction`` and the tilt part on
    ``tilt × rate``, for each ``floor`` (shared). ``(grid,)`` of one value fixes that parameter.
    """

    heading: tuple[float, ...] = HEADING_GRID
    tilt: tuple[float, ...] = TILT_GRID
    correction: tuple[float, ...] = CORRECTION_GRID
    rate: tuple[float, ...] = RATE_GRID
    floor: tuple[float, ...] = FLOOR_GRID

    def heading_points(self) -> list[tuple[float, float, float]]:
        """(floor, heading_scale, correction_gain) in the fit's order."""
        return [(b, c, g) for b in self.floor for c in self.heading for g in self.correction]

    def tilt_points(self) -> list[tuple[float, float, float]]:
        """(floor, tilt_scale, tilt_rate_s) in the fit's order."""
        return [(b, c, g) for b in self.floor for c in self.tilt for g in self.rate]


#: the grids of the default rule: the two scales alone (no floor, no correction, no rate term); the
#: per-session terms are measured with ``SigmaGrids()`` and left off (``docs/decisions.md``)
SCALES_ONLY = SigmaGrids(correction=(0.0,), rate=(0.0,), floor=(0.0,))


@dataclass(frozen=True)
class SigmaFit:
    """The chosen parameters and, per trial fitted on, the coverages (%) under them: total (the
    bench's), heading, inclination.
    """

    params: SigmaModelParams
    coverage_pct: dict[str, tuple[float, float, float]]


def _loss(cov: np.ndarray) -> np.ndarray:
    """(T, G) coverages → (G,) trimmed asymmetric band loss (module docstring)."""
    h = UNDER_WEIGHT * np.maximum(LOW_PCT - cov, 0.0) ** 2 + np.maximum(cov - HIGH_PCT, 0.0) ** 2
    return h.sum(axis=0) - (h.max(axis=0) if len(cov) > 1 else 0.0)


def _component_grids(
    trials: Sequence[SigmaTrial], base: SigmaModelParams, grids: SigmaGrids
) -> tuple[np.ndarray, np.ndarray]:
    """(T, heading points) heading coverages and (T, tilt points) inclination coverages (%)."""
    gh = np.empty((len(trials), len(grids.heading_points())))
    gt = np.empty((len(trials), len(grids.tilt_points())))
    for i, t in enumerate(trials):
        z = np.zeros(len(t.heading_error_deg))
        kappa2 = z if t.kappa2_rad2 is None else t.kappa2_rad2
        rate2 = z if t.rate2_rad2_s2 is None else t.rate2_rad2_s2
        # 2σ ≥ e  ⇔  var ≥ (e/2)²: compare variances, no square root per grid point
        eh2 = np.deg2rad(t.heading_error_deg / 2.0) ** 2
        ei2 = np.deg2rad(t.inclination_error_deg / 2.0) ** 2
        head0 = base.residual_gain**2 * t.rho2_rad2
        for j, (b, c, g) in enumerate(grids.heading_points()):
            v = c * c * t.heading_var_rad2 + head0 + math.radians(b) ** 2 + g * g * kappa2
            gh[i, j] = 100.0 * np.mean(eh2 <= v)
        for j, (b, c, g) in enumerate(grids.tilt_points()):
            v = c * c * t.tilt_var_rad2 + math.radians(b) ** 2 + g * g * rate2
            gt[i, j] = 100.0 * np.mean(ei2 <= v)
    return gh, gt


def fit_sigma_model(
    trials: Sequence[SigmaTrial],
    base: SigmaModelParams,
    grids: SigmaGrids = SCALES_ONLY,
    *,
    _grids: tuple[np.ndarray, np.ndarray] | None = None,
) -> SigmaFit:
    """Choose the rule on ``trials`` (``base`` gives the rest): for each floor ``b`` of the grid, the
    heading part (``heading_scale``, ``correction_gain``) on the heading coverage and the tilt part
    (``tilt_scale``, ``tilt_rate_s``) on the inclination coverage, each by the band loss; the floor
    whose two losses sum lowest (the first on a tie: the smallest).
    """
    import dataclasses

    if not trials:
        raise FusionError("nothing to fit the σ rule on", expected="at least one trial", found="0")
    gh, gt = _component_grids(trials, base, grids) if _grids is None else _grids
    nf = len(grids.floor)
    lh = _loss(gh).reshape(nf, -1)
    lt = _loss(gt).reshape(nf, -1)
    f = int(np.argmin(lh.min(axis=1) + lt.min(axis=1)))
    _, ch, gc = grids.heading_points()[f * lh.shape[1] + int(np.argmin(lh[f]))]
    _, ct, gr = grids.tilt_points()[f * lt.shape[1] + int(np.argmin(lt[f]))]
    p = dataclasses.replace(
        base,
        heading_scale=ch,
        tilt_scale=ct,
        correction_gain=gc,
        tilt_rate_s=gr,
        floor_deg=grids.floor[f],
    )
    return SigmaFit(
        params=p, coverage_pct={t.name: (coverage_pct(t, p), *component_coverage_pct(t, p)) for t in trials}
    )


@dataclass(frozen=True)
class LotoRow:
    """One trial left out: the parameters fitted on the others and its coverages (%) under them."""

    trial: str
    rmse_deg: float
    params: SigmaModelParams
    coverage_pct: float
    heading_coverage_pct: float
    inclination_coverage_pct: float


@dataclass(frozen=True)
class LotoResult:
    """Leave-one-trial-out rows (input order) and the fit on all trials (what the defaults come from)."""

    rows: list[LotoRow]
    all_trials: SigmaFit


def leave_one_trial_out(
    trials: Sequence[SigmaTrial], base: SigmaModelParams, grids: SigmaGrids = SCALES_ONLY
) -> LotoResult:
    """For each trial: fit on all the others (:func:`fit_sigma_model`), score it with that fit (the
    component coverages of every trial at every grid point are computed once).
    """
    if len(trials) < 2:
        raise FusionError(
            "leave-one-trial-out needs two trials or more", expected=">= 2", found=str(len(trials))
        )
    gh, gt = _component_grids(trials, base, grids)
    rows = []
    for i, t in enumerate(trials):
        keep = [k for k in range(len(trials)) if k != i]
        fit = fit_sigma_model([trials[k] for k in keep], base, grids, _grids=(gh[keep], gt[keep]))
        ch, ci = component_coverage_pct(t, fit.params)
        rows.append(
            LotoRow(
                trial=t.name,
                rmse_deg=t.rmse_deg,
                params=fit.params,
                coverage_pct=coverage_pct(t, fit.params),
                heading_coverage_pct=ch,
                inclination_coverage_pct=ci,
            )
        )
    return LotoResult(rows=rows, all_trials=fit_sigma_model(trials, base, grids, _grids=(gh, gt)))
