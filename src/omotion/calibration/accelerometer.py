"""Accelerometer bias, scale and axis misalignment from the static positions of a recording.

Model: ``a_cal = U · (a − b)`` with ``b`` (3,) m/s² the bias and ``U`` symmetric,

    U = [[1 + s_x, m_xy,    m_xz],
         [m_xy,    1 + s_y, m_yz],
         [m_xz,    m_yz,    1 + s_z]],

the scale factors ``s`` and the cross-axis terms ``m`` of the sensing axes. At rest the calibrated
specific force has the norm of gravity whatever the orientation, so every static position ``a_i`` (the
mean of one rest segment) gives one equation ``|U (a_i − b)| = g`` (the multi-position method of
Tedaldi, Pretto and Menegatti, ICRA 2014, without its gyroscope part). Nine unknowns need at least nine
well spread positions to be determined by the data alone; real sessions often have fewer, or all in
one plane (the paper's protocol pitches about one axis only), so the fit is a *regularised* least
squares: each parameter has a prior (zero bias, unit scale, orthogonal axes, with the 1σ of
:class:`~omotion.calibration.params.AccFitParams`), and the data move only what they determine. The
posterior 1σ of every parameter is reported, and a parameter counts as *estimated* when the data
shrink its prior σ at least by half; the fit is then repeated with only those free, the others held
at their prior (zero): left free, a parameter the positions cannot see would absorb, through its
correlations, part of the others' errors (a cross-axis term on an unseen axis tilts every roll).

Why it matters: a 0.05 m/s² bias or a 1 % scale difference between axes tilts the measured gravity by
~0.3°, and a tilt error becomes a heading error of about ``tan(dip)`` times as much in the
tilt-compensated compass (×2.6 at a dip of 69°).

What no accelerometer-only method can give: ``U`` is defined up to a rotation (``|Q U (a − b)|`` is
the same for every rotation ``Q``). The symmetric form fixes it the way that assumes least: the
correction has no net rotation (any matrix is a rotation times a symmetric one, its polar
decomposition), so the calibrated axes stay, on average, where the raw axes are. An upper-triangular
form would instead keep one raw axis exactly and turn the others around it, carrying that axis's own
misalignment into every tilt (seen on simulated sensors: 0.9° of pitch). A constant rotation between
the accelerometer's axes and the gyroscope's remains either way.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._spill import release_rows
from ..errors import CalibrationError
from ..records import AccCalibration, Calibration, Recording
from ..spans import runs
from .blocks import seconds
from .params import AccFitParams

__all__ = ["static_positions", "fit_accelerometer", "correction_matrix", "describe"]

_NAMES = (
    "bias_x",
    "bias_y",
    "bias_z",
    "scale_x",
    "scale_y",
    "scale_z",
    "misalign_xy",
    "misalign_xz",
    "misalign_yz",
)


def correction_matrix(theta: np.ndarray) -> np.ndarray:
    """(3, 3) symmetric ``U`` from the parameter vector ``[b (3), s (3), m_xy, m_xz, m_yz]``."""
    s = theta[3:6]
    m = theta[6:9]
    return np.array([[1.0 + s[0], m[0], m[1]], [m[0], 1.0 + s[1], m[2]], [m[1], m[2], 1.0 + s[2]]])


def static_positions(
    recording: Recording, rest_mask: np.ndarray, min_duration_s: float = 1.0, max_change_deg: float = 1.0
) -> tuple[np.ndarray, np.ndarray, list[list[float]]]:
    """The mean specific force of every static position: each rest segment, split where the
    direction of the specific force moves (a slow turn between two holds can pass the rest detector).

    Parameters
    ----------
    recording
        ``acc`` (N, 3) m/s², sensor frame.
    rest_mask
        (N,) bool, the rest samples (:func:`omotion.calibration.detect_rest`).
    min_duration_s
        Shortest position kept, s.
    max_change_deg
        A new position starts when the direction of the 0.25 s mean specific force is more than this
        far from the mean direction of the current position's first 0.25 s.

    Returns
    -------
    positions : (M, 3) m/s²; counts : (M,) samples per position; spans : M ``[start_s, end_s]``.
    """
    acc = np.asarray(recording.acc, dtype=float)
    time_ns = np.asarray(recording.time_ns)
    w = max(1, int(round(0.25 * recording.sample_rate_hz))) if len(time_ns) > 1 else 1
    cos_max = np.cos(np.deg2rad(max_change_deg))
    pos, cnt, spans = [], [], []

    def keep(s: int, e: int) -> None:
        seg = acc[s:e]
        seg = seg[np.isfinite(seg).all(axis=1)]
        t0, t1 = seconds(time_ns, s), seconds(time_ns, e - 1)
        if len(seg) >= 2 and t1 - t0 >= min_duration_s:
            pos.append(seg.mean(axis=0))
            cnt.append(len(seg))
            spans.append([round(float(t0), 4), round(float(t1), 4)])

    for s, e in zip(*runs(rest_mask), strict=True):
        seg = acc[s:e]
        ok = np.isfinite(seg).all(axis=1)
        c = np.cumsum(np.vstack([np.zeros(3), np.where(ok[:, None], seg, 0.0)]), axis=0)
        k = np.cumsum(np.concatenate([[0], ok.astype(int)]))
        start = 0
        while start < len(seg):
            ref = c[min(start + w, len(seg))] - c[start]
            ref /= max(np.linalg.norm(ref), 1e-12)
            stop = len(seg)
            for j in range(start + w, len(seg) - w + 1, w):  # block means, one per 0.25 s
                m = c[j + w] - c[j]
                nm = np.linalg.norm(m)
                if k[j + w] - k[j] > 0 and nm > 0 and m @ ref / nm < cos_max:
                    stop = j
                    break
            keep(s + start, s + stop)
            start = stop
        release_rows(acc, s, e)  # the segment's pages out of the process (a spilled recording)
    return np.reshape(np.array(pos, dtype=float), (-1, 3)), np.array(cnt, dtype=int), spans


def _spread(positions: np.ndarray) -> float:
    """Smallest eigenvalue of the mean outer product of the unit directions, × 3: 1 for directions
    spread evenly over the sphere, 0 when they all lie in one plane.
    """
    u = positions / np.linalg.norm(positions, axis=1, keepdims=True)
    return float(3.0 * np.linalg.eigvalsh(u.T @ u / len(u))[0])


def fit_accelerometer(
    positions: np.ndarray, params: AccFitParams | None = None, spans_s: list[list[float]] | None = None
) -> AccCalibration:
    """Regularised multi-position fit of ``b`` and ``U`` (module docstring).

    Parameters
    ----------
    positions
        (M, 3) mean specific force of M static positions, m/s², sensor frame.
    params
        :class:`AccFitParams` (defaults when None).
    spans_s
        The rest segments the positions come from (reported in the metrics).

    Returns
    -------
    AccCalibration
        ``bias_m_s2`` (3,), ``matrix`` (3, 3) and ``metrics``: ``positions``, ``spread`` (0 planar …
        1 even), ``norm_rms_before_m_s2`` / ``norm_rms_after_m_s2`` (RMS of ``|a| − g`` over the
        positions), ``sigma`` (posterior 1σ per parameter, same units: m/s², fraction, rad),
        ``estimated`` (the parameters the data determine), ``gravity_m_s2``, ``spans_s``.

    Raises
    ------
    CalibrationError
        Fewer than ``params.min_positions`` positions, or non-finite / zero positions.
    """
    p = params or AccFitParams()
    a = np.asarray(positions, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise CalibrationError("static positions must be (M, 3)", expected="(M, 3) m/s²", found=str(a.shape))
    if len(a) < p.min_positions:
        raise CalibrationError(
            "too few static positions for the accelerometer fit",
            expected=f"at least {p.min_positions} rest segments in distinct orientations",
            found=f"{len(a)}",
        )
    norms = np.linalg.norm(a, axis=1)
    if not (np.isfinite(a).all() and (norms > 0.5 * p.gravity_m_s2).all()):
        raise CalibrationError(
            "unusable static positions",
            expected=f"finite, |a| near {p.gravity_m_s2} m/s²",
            found=f"norms {np.round(norms, 3).tolist()}",
        )
    g = p.gravity_m_s2
    prior = np.array([p.bias_prior_m_s2] * 3 + [p.scale_prior] * 3 + [p.misalignment_prior_rad] * 3)

    def solve(free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """MAP estimate with the parameters outside ``free`` held at their prior (0); the posterior
        1σ of the free ones (0 for the others).
        """

        def residuals(x: np.ndarray) -> np.ndarray:
            theta = np.zeros(9)
            theta[free] = x
            c = (a - theta[:3]) @ correction_matrix(theta).T
            return np.concatenate([(np.linalg.norm(c, axis=1) - g) / p.position_noise_m_s2, x / prior[free]])

        from scipy.optimize import least_squares  # here: ~1 s of CPU to import, a report needs none

        sol = least_squares(residuals, np.zeros(int(free.sum())), method="lm", xtol=1e-12, ftol=1e-12)
        theta = np.zeros(9)
        theta[free] = sol.x
        sigma = np.zeros(9)
        sigma[free] = np.sqrt(np.clip(np.diag(np.linalg.inv(sol.jac.T @ sol.jac)), 0.0, None))
        return theta, sigma

    # every parameter free first, to see which ones the data determine; then only those: a parameter
    # the positions cannot see is held at its prior instead of absorbing, through its correlations,
    # part of the others' errors (a cross-axis term on the unseen axis would tilt every roll)
    theta, sigma = solve(np.ones(9, dtype=bool))
    determined = sigma < 0.5 * prior
    if determined.any() and not determined.all():
        theta, _ = solve(determined)
    elif not determined.any():
        theta = np.zeros(9)
    U = correction_matrix(theta)
    after = np.linalg.norm((a - theta[:3]) @ U.T, axis=1) - g
    metrics: dict[str, Any] = {
        "positions": int(len(a)),
        "spread": _spread(a),
        "norm_rms_before_m_s2": float(np.sqrt(np.mean((norms - g) ** 2))),
        "norm_rms_after_m_s2": float(np.sqrt(np.mean(after**2))),
        "sigma": {k: float(v) for k, v in zip(_NAMES, sigma, strict=True)},
        "estimated": [k for k, d in zip(_NAMES, determined, strict=True) if d],
        "gravity_m_s2": g,
        "spans_s": list(spans_s or []),
    }
    return AccCalibration(bias_m_s2=theta[:3].copy(), matrix=U, metrics=metrics)


def describe(calibration: Calibration) -> str:
    """The accelerometer calibration of ``calibration`` in one sentence, or why there is none
    (what ``omotion calibrate`` and the report show); "" when there is nothing to say.
    """
    a = calibration.acc
    if a is None:
        check = calibration.acc_check
        return "" if check is None or check.calibration is None else check.calibration
    m = a.metrics
    bias = ", ".join(f"{v:.3f}" for v in a.bias_m_s2)
    scale = ", ".join(f"{v:.4f}" for v in np.diag(a.matrix))
    est = ", ".join(m.get("estimated", [])) or "none"
    before, after = m.get("norm_rms_before_m_s2", np.nan), m.get("norm_rms_after_m_s2", np.nan)
    return (
        f"bias [{bias}] m/s², scale [{scale}] from {m.get('positions', 0)} static positions "
        f"(|a| − g {before:.3f} → {after:.3f} m/s² RMS); determined by the data: {est}"
    )
