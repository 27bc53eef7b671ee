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

Both scales are positive, so ``C'`` stays positive definite; ``c_h = c_t = 1, a = 0`` is ``C``.

Fit (:func:`fit_sigma_model`) and judgement (:func:`leave_one_trial_out`)
--------------------------------------------------------------------------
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
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from ..conventions import quat_rotate, wrap_angle
from ..errors import FusionError
from ..records import Orientation
from .metrics import error_series_deg, total_coverage_2sigma_pct

__all__ = [
    "SigmaModelParams",
    "heading_residual_rad",
    "residual_level_rad2",
    "calibrated_cov",
    "apply_sigma_model",
    "SigmaTrial",
    "sigma_trial",
    "coverage_pct",
    "component_coverage_pct",
    "orientation_component_coverage_pct",
    "SigmaFit",
    "fit_sigma_model",
    "LotoRow",
    "LotoResult",
    "leave_one_trial_out",
]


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
    """

    heading_scale: float = 1.0
    tilt_scale: float = 1.0
    residual_gain: float = 0.0
    residual_lowpass_s: float = 5.0
    residual_window_s: float = 10.0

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
            zero_ok = f.name == "residual_gain"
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
        return self.heading_scale == 1.0 and self.tilt_scale == 1.0 and self.residual_gain == 0.0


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


def calibrated_cov(
    cov_rad2: np.ndarray, rho2_rad2: np.ndarray | None, params: SigmaModelParams
) -> np.ndarray:
    """(N, 3, 3) ``D C D + (a ρ)² e_z e_zᵀ`` (module docstring) from the filter's (N, 3, 3) ``C``."""
    d = np.array([params.tilt_scale, params.tilt_scale, params.heading_scale])
    out = np.asarray(cov_rad2, dtype=float) * (d[:, None] * d[None, :])
    if rho2_rad2 is not None and params.residual_gain > 0.0:
        out[:, 2, 2] += params.residual_gain**2 * rho2_rad2
    return out


#: samples per block of :func:`apply_sigma_model` (bounds its temporaries to a few MB)
SIGMA_BLOCK = 65536


def apply_sigma_model(
    orientation: Orientation,
    mag: np.ndarray | None,
    sample_rate_hz: float,
    params: SigmaModelParams,
    *,
    in_place: bool = False,
) -> Orientation:
    """``orientation`` with ``cov_rad2`` and ``sigma_deg`` replaced by the rule's (estimates untouched).

    ``mag`` (N, 3) µT is the field the filter was given (NaN rows where absent, or None). The rule is
    applied in blocks of :data:`SIGMA_BLOCK` samples (every step is per sample, so the result does not
    depend on it); with ``in_place`` the record's own ``cov_rad2`` and ``sigma_deg`` arrays (float64,
    C-contiguous) are overwritten instead of new ones allocated: for a caller that owns them (the
    smoother's fresh record), it saves the (N, 3, 3) and (N, 3) copies at the peak of a long session.
    """
    import dataclasses

    from .smoother import euler_sigma_deg

    if orientation.cov_rad2 is None or params.identity:
        return orientation
    rho2 = None
    if params.residual_gain > 0.0 and orientation.heading_available:
        r = heading_residual_rad(orientation.quat, mag, orientation.diagnostics.get("mag_used"))
        rho2 = residual_level_rad2(r, sample_rate_hz, params)
    n = len(orientation.quat)
    c_in = orientation.cov_rad2
    if in_place and orientation.sigma_deg is not None:
        cov, sig = c_in, orientation.sigma_deg
    else:
        cov, sig = np.empty((n, 3, 3)), np.empty((n, 3))
    for a in range(0, n, SIGMA_BLOCK):
        b = min(n, a + SIGMA_BLOCK)
        cov[a:b] = calibrated_cov(c_in[a:b], None if rho2 is None else rho2[a:b], params)
        sig[a:b] = euler_sigma_deg(orientation.quat[a:b], cov[a:b], np.deg2rad(orientation.euler_deg[a:b]))
    if not orientation.heading_available:
        sig[:, 2] = np.nan
    return dataclasses.replace(orientation, cov_rad2=cov, sigma_deg=sig)


# ------------------------------------------------------------------------------------------------
# fit and leave-one-trial-out
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SigmaTrial:
    """What the fit needs of one trial, on its scored samples (movement, finite truth), M of them.

    ``total_error_deg``, ``heading_error_deg``, ``inclination_error_deg`` (M,) the bench's errors
    (:func:`omotion.fusion.metrics.error_series_deg`); ``tilt_var_rad2``, ``heading_var_rad2`` (M,)
    the filter's tilt (x + y) and heading (z) variances, rule not applied; ``rho2_rad2`` (M,) the
    residual level ρ²; ``rmse_deg`` the total RMSE. Every coverage needs only these: the rule
    changes the tilt variance to ``c_t² tilt`` and the heading one to ``c_h² heading + a² ρ²``.
    """

    name: str
    total_error_deg: np.ndarray
    heading_error_deg: np.ndarray
    inclination_error_deg: np.ndarray
    tilt_var_rad2: np.ndarray
    heading_var_rad2: np.ndarray
    rho2_rad2: np.ndarray
    rmse_deg: float


def sigma_trial(
    name: str,
    orientation: Orientation,
    q_true: np.ndarray,
    movement: np.ndarray | None,
    mag: np.ndarray | None,
    sample_rate_hz: float,
    params: SigmaModelParams,
) -> SigmaTrial:
    """Collect a :class:`SigmaTrial` from a run with the rule not applied (``params`` gives the
    residual windows).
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
    r = heading_residual_rad(orientation.quat, mag, orientation.diagnostics.get("mag_used"))
    rho2 = residual_level_rad2(r, sample_rate_hz, params)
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
    )


def _variances(trial: SigmaTrial, params: SigmaModelParams) -> tuple[np.ndarray, np.ndarray]:
    """(tilt, heading) variances (rad²) of ``trial`` under the rule."""
    return (
        params.tilt_scale**2 * trial.tilt_var_rad2,
        params.heading_scale**2 * trial.heading_var_rad2 + params.residual_gain**2 * trial.rho2_rad2,
    )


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
TILT_GRID = tuple(round(0.25 * i, 3) for i in range(2, 33))  # 0.50 … 8.00
LOW_PCT, HIGH_PCT, UNDER_WEIGHT = 91.0, 97.0, 4.0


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
    trials: Sequence[SigmaTrial],
    base: SigmaModelParams,
    heading_grid: Sequence[float],
    tilt_grid: Sequence[float],
) -> tuple[np.ndarray, np.ndarray]:
    """(T, len(heading_grid)) heading coverages and (T, len(tilt_grid)) inclination coverages."""
    import dataclasses

    gh = np.array(
        [
            [component_coverage_pct(t, dataclasses.replace(base, heading_scale=h))[0] for h in heading_grid]
            for t in trials
        ]
    )
    gt = np.array(
        [
            [component_coverage_pct(t, dataclasses.replace(base, tilt_scale=c))[1] for c in tilt_grid]
            for t in trials
        ]
    )
    return gh, gt


def fit_sigma_model(
    trials: Sequence[SigmaTrial],
    base: SigmaModelParams,
    heading_grid: Sequence[float] = HEADING_GRID,
    tilt_grid: Sequence[float] = TILT_GRID,
    *,
    _grids: tuple[np.ndarray, np.ndarray] | None = None,
) -> SigmaFit:
    """Choose ``heading_scale`` on the heading coverage and ``tilt_scale`` on the inclination coverage
    of ``trials``, each on its grid by the band loss (``base`` gives the rest).
    """
    import dataclasses

    if not trials:
        raise FusionError("nothing to fit the σ rule on", expected="at least one trial", found="0")
    gh, gt = _component_grids(trials, base, heading_grid, tilt_grid) if _grids is None else _grids
    p = dataclasses.replace(
        base,
        heading_scale=heading_grid[int(np.argmin(_loss(gh)))],
        tilt_scale=tilt_grid[int(np.argmin(_loss(gt)))],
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
    trials: Sequence[SigmaTrial],
    base: SigmaModelParams,
    heading_grid: Sequence[float] = HEADING_GRID,
    tilt_grid: Sequence[float] = TILT_GRID,
) -> LotoResult:
    """For each trial: fit on all the others (:func:`fit_sigma_model`), score it with that fit (the
    component coverages of every trial at every grid point are computed once).
    """
    if len(trials) < 2:
        raise FusionError(
            "leave-one-trial-out needs two trials or more", expected=">= 2", found=str(len(trials))
        )
    gh, gt = _component_grids(trials, base, heading_grid, tilt_grid)
    rows = []
    for i, t in enumerate(trials):
        keep = [k for k in range(len(trials)) if k != i]
        fit = fit_sigma_model(
            [trials[k] for k in keep], base, heading_grid, tilt_grid, _grids=(gh[keep], gt[keep])
        )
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
    return LotoResult(
        rows=rows, all_trials=fit_sigma_model(trials, base, heading_grid, tilt_grid, _grids=(gh, gt))
    )
