"""Orientation error metrics against a known truth (BROAD's definitions) and the 2σ coverage.

BROAD (Laidig et al. 2021): error quaternion in the earth frame ``q_err = q_est ⊗ q_true⁻¹``;
total ``2·acos|w|``, heading ``2·atan|z/w|``, inclination ``2·acos√(w²+z²)``
(:func:`omotion.conventions.orientation_errors_deg`); RMSE over the movement samples, samples with
NaN truth skipped.

Coverage: the share of movement samples (finite truth and covariance) whose true total error is
at most the filter's reported 2σ total, ``2·sqrt(trace(cov_rad2))`` in degrees. An honest filter
has a coverage near 95 % (the 2σ of a 3-D error is a loose bound, so higher is also plausible);
a much lower coverage means overconfident σ. None for filters without a covariance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..conventions import orientation_errors_deg
from ..errors import FusionError
from ..records import Orientation


@dataclass(frozen=True)
class ErrorSummary:
    """RMSE (degrees) over the movement samples with finite truth; coverage in % or None."""

    total_rmse_deg: float
    heading_rmse_deg: float
    inclination_rmse_deg: float
    coverage_2sigma_pct: float | None
    samples: int


def _mask(q_true: np.ndarray, movement: np.ndarray | None, n: int) -> np.ndarray:
    if q_true.shape != (n, 4):
        raise FusionError(
            "truth does not match the estimate", expected=f"truth shape ({n}, 4)", found=f"{q_true.shape}"
        )
    m = np.ones(n, dtype=bool) if movement is None else np.asarray(movement, dtype=bool)
    if m.shape != (n,):
        raise FusionError(
            "movement mask does not match the estimate", expected=f"shape ({n},)", found=f"{m.shape}"
        )
    return m & np.isfinite(q_true).all(axis=1)


def error_series_deg(q_est: np.ndarray, q_true: np.ndarray) -> dict[str, np.ndarray]:
    """Per-sample total/heading/inclination error (degrees), NaN where the truth is NaN."""
    qt = np.where(np.isfinite(q_true), q_true, 1.0)
    e = orientation_errors_deg(q_est, qt)
    bad = ~np.isfinite(q_true).all(axis=1)
    for v in e.values():
        v[bad] = np.nan
    return e


def coverage_2sigma_pct(
    orientation: Orientation, q_true: np.ndarray, movement: np.ndarray | None = None
) -> float | None:
    """Share (%) of movement samples whose total error ≤ 2·sqrt(trace(cov_rad2)) (deg); None without cov."""
    if orientation.cov_rad2 is None:
        return None
    m = _mask(q_true, movement, len(orientation))
    total = error_series_deg(orientation.quat, q_true)["total"]
    return total_coverage_2sigma_pct(orientation.cov_rad2, total, m)


def total_coverage_2sigma_pct(cov_rad2: np.ndarray, total_deg: np.ndarray, m: np.ndarray) -> float | None:
    """Coverage (%) from the (N, 3, 3) covariance, the (N,) total error (deg) and the sample mask."""
    tr = np.trace(cov_rad2, axis1=1, axis2=2)
    m = m & np.isfinite(tr)
    if not m.any():
        return None
    bound = 2.0 * np.rad2deg(np.sqrt(np.maximum(tr, 0.0)))
    return float(100.0 * np.mean(total_deg[m] <= bound[m]))


def summarize_errors(
    orientation: Orientation, q_true: np.ndarray, movement: np.ndarray | None = None
) -> ErrorSummary:
    """BROAD RMSEs (degrees) and the 2σ coverage of one filter's estimate against the truth."""
    n = len(orientation)
    m = _mask(q_true, movement, n)
    if not m.any():
        raise FusionError("no movement sample with finite truth to score", expected="at least one", found="0")
    e = error_series_deg(orientation.quat, q_true)

    def rmse(v):
        return float(np.sqrt(np.mean(v[m] ** 2)))

    return ErrorSummary(
        total_rmse_deg=rmse(e["total"]),
        heading_rmse_deg=rmse(e["heading"]),
        inclination_rmse_deg=rmse(e["inclination"]),
        coverage_2sigma_pct=None
        if orientation.cov_rad2 is None
        else total_coverage_2sigma_pct(orientation.cov_rad2, e["total"], m),
        samples=int(m.sum()),
    )
