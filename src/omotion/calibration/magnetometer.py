"""Magnetometer hard- and soft-iron calibration: ``M = FITTING · (m − OFFSET)`` in µT.

The model
---------
A magnetometer rotated through every orientation in a uniform field of strength B measures, without
errors, points on a sphere of radius B. Hard iron (a field fixed to the sensor) moves the sphere's
centre to OFFSET; soft iron and the sensor's own scale and misalignment errors (the paper's eq. 2–3,
FITTING = A·S) deform it into an ellipsoid. The calibration maps the raw field ``m`` back onto the
sphere::

    M = FITTING · (m − OFFSET)          (µT, sensor frame)

The paper's eq. 4 writes ``M = FITTING·m − OFFSET'``; it is the same affine model with the offset
re-expressed, ``OFFSET' = FITTING·OFFSET``. The form above is what is stored, because OFFSET then is
the hard-iron field itself, in the raw sensor's µT, independent of FITTING.

Methods
-------
``minmax``
    The paper's eq. 1. It is printed there as ``B_x = x_max − x_min/2``, a typesetting slip: the centre
    of the range is ``(x_max + x_min)/2``, which is what is used. FITTING = I, B = mean ``|m − OFFSET|``.
``sphere``
    Hard iron and field strength (4 parameters): a linear least-squares sphere fit
    (``|m|² = 2 m·c + B² − |c|²``), refined by minimising ``Σ(|m − c| − B)²``.
``ellipsoid``
    Hard iron and a symmetric soft-iron FITTING (10 parameters of a quadric): the algebraic
    ellipsoid-specific fit of Li & Griffiths (2004), then a refinement minimising ``Σ(|W(m − c)| − 1)²``
    over the symmetric W and the centre. The symmetric choice fixes the rotation FITTING cannot be
    determined up to (any rotation of a sphere is a sphere) as the smallest one. FITTING = B·W with
    B = det(W)^(-1/3), so det(FITTING) = 1 and the calibrated field strength is the geometric mean of
    the raw ellipsoid's radii; with a reference ``field_strength_ut`` B is that value instead.
``auto``
    The sphere, unless the ellipsoid really fits better: its gate verdict is better, or its residual
    is at least ``auto_margin_pct`` smaller (and its conditioning acceptable). ``minmax`` is never
    chosen by ``auto``: it models the same as the sphere with a worse estimator (the extremes only); it
    is there to reproduce the paper.

Robustness
----------
Every method runs inside a trimming loop: fit, residual ``|M| − B`` of every sample, exclusion, refit,
until the excluded set no longer changes. A sample beyond ``outlier_mad_k`` robust standard deviations
(1.4826·MAD) starts an exclusion; the run of adjacent samples beyond ``outlier_mad_k_low`` around it is
excluded with it (hysteresis: a disturbance fades in and out), runs closer than
``exclusion_gap_fill_s`` are joined and each is widened by ``exclusion_margin_s`` (a disturbance is an
episode in time; inside it the disturbed norm can cross B, where the residual alone cannot see it).
The ellipsoid starts from the sphere's inliers. The excluded samples are reported (count and time
spans, seconds since the recording's first sample).

Long sessions: the fits use at most ``fit_max_samples`` samples (evenly spaced in time among the
inliers); the trimming iterates on at most ``robust_max_samples`` evenly spaced samples, then makes one
exclusion pass over every sample and refits; ``auto`` judges its candidates on those samples and
finishes only the chosen one on every sample. The reported metrics always use every sample.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from .._spill import release_rows
from ..conventions import STANDARD_GRAVITY
from ..errors import CalibrationError
from ..records import MagCalibration, Recording
from ..spans import runs, spans_s
from .blocks import finite_rows, spans
from .gate import evaluate_gate
from .metrics import (
    MagMetrics,
    coverage_pct_of,
    dip_angles_deg,
    norm3,
    sphere_bin_counts,
    sphere_coverage_pct,
)
from .params import METHODS, GateThresholds, MagFitParams

_VERDICT_RANK = {"pass": 0, "warn": 1, "fail": 2}


@dataclass(frozen=True)
class _Fit:
    """A unit-sphere model in raw units: ``|W (m − c)| = 1`` on the fitted surface."""

    c: np.ndarray  # (3,) µT
    W: np.ndarray  # (3, 3) 1/µT, symmetric positive definite
    cond: float


# --------------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MagSamples:
    """The finite magnetometer rows of a recording with the other channels at the same rows.

    ``index`` (K,) row indices into the recording; ``t_s`` (K,) s since the recording's first sample;
    ``mag`` (K, 3) µT raw; ``acc`` (K, 3) m/s²; ``gyr`` (K, 3) rad/s.
    """

    index: np.ndarray
    t_s: np.ndarray
    mag: np.ndarray
    acc: np.ndarray
    gyr: np.ndarray


def _where(recording: Recording) -> str:
    return f"session {recording.info.session!r}" if recording.info.session else "recording"


def mag_samples(recording: Recording, params: MagFitParams | None = None) -> MagSamples:
    """Check a recording's magnetometer channel and return its finite rows.

    Raises
    ------
    CalibrationError
        No magnetometer channel; rows with some axes NaN/inf; fewer than ``min_samples`` samples; a
        constant field; samples in a plane (rotation about one axis only).
    """
    p = params or MagFitParams()
    where = _where(recording)
    if recording.mag is None:
        raise CalibrationError(
            "no magnetometer channel",
            where=where,
            expected="a recording with magnetometer samples (mag)",
            found="none",
        )
    m = np.asarray(recording.mag, dtype=float)
    fin = np.isfinite(m)
    partial = fin.any(axis=1) & ~fin.all(axis=1)
    if partial.any():
        i = int(np.flatnonzero(partial)[0])
        raise CalibrationError(
            f"magnetometer has NaN/inf on some axes in {int(partial.sum())} rows (first at sample {i})",
            where=where,
            expected="each row either all finite or all NaN (no sample)",
        )
    if np.isinf(m).any():
        i = int(np.flatnonzero(np.isinf(m).any(axis=1))[0])
        raise CalibrationError("magnetometer value is infinite", where=f"{where}, sample {i}")
    ok = fin.all(axis=1)
    k = int(ok.sum())
    if k == 0:
        raise CalibrationError(
            "magnetometer channel has no finite sample (all NaN)",
            where=where,
            expected=f">= {p.min_samples} finite samples",
            found="0",
        )
    if k < p.min_samples:
        raise CalibrationError(
            "too few magnetometer samples to fit a calibration",
            where=where,
            expected=f">= {p.min_samples} finite samples",
            found=str(k),
        )
    mk = m if k == len(m) else m[ok]
    spread = mk.max(axis=0) - mk.min(axis=0)
    if float(spread.max()) < p.min_spread_ut:
        raise CalibrationError(
            "magnetometer field is constant: the sensor did not rotate or the magnetometer is stuck",
            where=where,
            expected=f"a peak-to-peak range >= {p.min_spread_ut} µT on some axis",
            found=f"ranges {np.array2string(spread, precision=3)} µT",
        )
    ev = np.linalg.eigvalsh(np.cov(mk[_subsample(np.arange(k), p.robust_max_samples)].T))
    planarity = float(np.sqrt(max(ev[0], 0.0) / ev[-1]))
    if planarity < p.min_planarity:
        raise CalibrationError(
            "magnetometer samples lie in a plane (a rotation about one axis only): the offset is not "
            "determined; rotate the sensor through more orientations, or pass --sweep",
            where=where,
            expected=f"thickness ratio sqrt(λmin/λmax) >= {p.min_planarity}",
            found=f"{planarity:.3f}",
        )
    acc = np.asarray(recording.acc, dtype=float)
    gyr = np.asarray(recording.gyr, dtype=float)
    if k == len(m):  # every row has a sample: views, no copies
        idx = np.arange(k)
        return MagSamples(
            index=idx, t_s=(recording.time_ns - recording.time_ns[0]) / 1e9, mag=m, acc=acc, gyr=gyr
        )
    idx = np.flatnonzero(ok)
    t_s = (recording.time_ns[idx] - recording.time_ns[0]) / 1e9
    return MagSamples(index=idx, t_s=t_s, mag=mk, acc=acc[idx], gyr=gyr[idx])


# --------------------------------------------------------------------------------------------------
# The fits (on normalised coordinates: (m − mean) / scale, for conditioning)
# --------------------------------------------------------------------------------------------------


def _affine(m: np.ndarray, c: np.ndarray, A: np.ndarray) -> np.ndarray:
    """``A · (m − c)`` per row, (N, 3) (einsum: no BLAS threads for this skinny product)."""
    return np.einsum("ij,kj->ik", m - c, A)


def _scaled_cond(J: np.ndarray) -> float:
    norms = np.linalg.norm(J, axis=0)
    if not np.all(norms > 0):
        return float("inf")
    s = np.linalg.svd(J / norms, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else float("inf")


def _sphere_jac(x: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    u = x - c
    n = norm3(u)
    return n, np.column_stack([-u / n[:, None], -np.ones(len(x))])


def _fit_minmax(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c = 0.5 * (x.max(axis=0) + x.min(axis=0))
    n, J = _sphere_jac(x, c)
    return c, np.eye(3) / n.mean(), J


#: Function evaluations of the nonlinear refinements of this fit (a counter the caller resets; the
#: metrics report it as ``optimizer_evaluations``, which is how a test sees that the slow path was
#: skipped without timing anything).
_EVALS = [0]
_MAX_NFEV = [200]


def _lm(fun, p0, jac):
    # imported here: scipy.optimize is ~0.2 CPU-s to import beside what a session imports anyway, and
    # a session whose magnetometer is not fitted (refused before the refinement: a planar movement)
    # never calls it (docs/decisions.md, "Two jobs, f and S")
    from scipy.optimize import least_squares

    res = least_squares(fun, p0, jac=jac, method="lm", max_nfev=_MAX_NFEV[0])
    _EVALS[0] += int(res.nfev)
    return res


def _fit_sphere(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    A = np.column_stack([2.0 * x, np.ones(len(x))])
    sol, *_ = np.linalg.lstsq(A, np.einsum("ij,ij->i", x, x), rcond=None)
    c0 = sol[:3]
    r0 = float(np.sqrt(max(sol[3] + c0 @ c0, 1e-12)))

    def fun(p):
        return norm3(x - p[:3]) - p[3]

    def jac(p):
        return _sphere_jac(x, p[:3])[1]

    res = _lm(fun, np.r_[c0, r0], jac)
    c, r = res.x[:3], abs(res.x[3])
    return c, np.eye(3) / r, _sphere_jac(x, c)[1]


_SYM = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))


def _w_from(p: np.ndarray) -> np.ndarray:
    W = np.empty((3, 3))
    for k, (i, j) in enumerate(_SYM):
        W[i, j] = W[j, i] = p[k]
    return W


def _ellipsoid_jac(x: np.ndarray, c: np.ndarray, W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    u = x - c
    v = u @ W  # W symmetric
    n = norm3(v)
    cols = [v[:, i] * u[:, i] if i == j else v[:, i] * u[:, j] + v[:, j] * u[:, i] for i, j in _SYM]
    J = np.column_stack([-(v @ W) / n[:, None], *[col / n for col in cols]])
    return n, J


def _li_griffiths(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ellipsoid-specific algebraic fit (Li & Griffiths 2004, k = 4): centre and ``A/k`` of the quadric."""
    X, Y, Z = x.T
    D = np.column_stack(
        [X * X, Y * Y, Z * Z, 2 * Y * Z, 2 * X * Z, 2 * X * Y, 2 * X, 2 * Y, 2 * Z, np.ones(len(x))]
    )
    S = D.T @ D
    S11, S12, S22 = S[:6, :6], S[:6, 6:], S[6:, 6:]
    k = 4.0
    C = np.zeros((6, 6))
    C[:3, :3] = k / 2.0 - 1.0
    np.fill_diagonal(C[:3, :3], -1.0)
    C[3:, 3:] = -k * np.eye(3)
    try:
        S22_inv_S21 = np.linalg.solve(S22, S12.T)
        M = np.linalg.solve(C, S11 - S12 @ S22_inv_S21)
    except np.linalg.LinAlgError as exc:
        raise CalibrationError(
            "the ellipsoid fit is singular: the samples do not determine an ellipsoid"
        ) from exc
    w, V = np.linalg.eig(M)
    w, V = np.real(w), np.real(V)
    i = int(np.argmax(w))
    if not w[i] > 0:
        raise CalibrationError("the ellipsoid fit found no ellipsoid (no positive eigenvalue)")
    v1 = V[:, i]
    v2 = -S22_inv_S21 @ v1
    a, b, cc, f, g, h = v1
    p, q, r, d = v2
    A = np.array([[a, h, g], [h, b, f], [g, f, cc]])
    centre = -np.linalg.solve(A, np.array([p, q, r]))
    kk = float(centre @ A @ centre - d)
    Q = A / kk
    return centre, Q


def _sqrtm_spd(Q: np.ndarray) -> np.ndarray:
    e, U = np.linalg.eigh(0.5 * (Q + Q.T))
    if not np.all(e > 0):
        raise CalibrationError(
            "the ellipsoid fit is not positive definite (the samples do not "
            "determine an ellipsoid); rotate the sensor through more orientations",
            found=f"eigenvalues {np.array2string(e, precision=4)}",
        )
    return (U * np.sqrt(e)) @ U.T


def _fit_ellipsoid(
    x: np.ndarray, start: tuple[np.ndarray, np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Li–Griffiths, then the geometric refinement; ``start`` (centre, W) replaces the algebraic step
    (warm start inside the trimming loop, where the previous iteration's fit is close).
    """
    if start is None:
        c0, Q = _li_griffiths(x)
        W0 = _sqrtm_spd(Q)
    else:
        c0, W0 = start
    p0 = np.r_[c0, [W0[i, j] for i, j in _SYM]]

    def fun(p):
        return norm3((x - p[:3]) @ _w_from(p[3:])) - 1.0

    def jac(p):
        return _ellipsoid_jac(x, p[:3], _w_from(p[3:]))[1]

    res = _lm(fun, p0, jac)
    c, W = res.x[:3], _w_from(res.x[3:])
    W = _sqrtm_spd(W @ W)  # the symmetric positive-definite root (W and −W fit equally)
    return c, W, _ellipsoid_jac(x, c, W)[1]


_FITTERS = {"minmax": _fit_minmax, "sphere": _fit_sphere, "ellipsoid": _fit_ellipsoid}


def _fit_raw(method: str, m: np.ndarray, start: _Fit | None = None) -> _Fit:
    mu = m.mean(axis=0)
    s = float(np.sqrt(np.mean(np.sum((m - mu) ** 2, axis=1))))
    x = (m - mu) / s
    if method == "ellipsoid" and start is not None:
        c, W, J = _fit_ellipsoid(x, ((start.c - mu) / s, start.W * s))
    else:
        c, W, J = _FITTERS[method](x)
    return _Fit(c=mu + s * c, W=W / s, cond=_scaled_cond(J))


def _subsample(idx: np.ndarray, n_max: int) -> np.ndarray:
    if len(idx) <= n_max:
        return idx
    return idx[np.linspace(0, len(idx) - 1, n_max).round().astype(int)]


def _hysteresis(strong: np.ndarray, weak: np.ndarray) -> np.ndarray:
    """The runs of ``weak`` that contain at least one ``strong`` sample (``strong`` implies ``weak``)."""
    weak = weak | strong
    starts, stops = runs(weak)
    if len(starts) == 0:
        return weak
    cs = np.r_[0, np.cumsum(strong)]
    hit = cs[stops] - cs[starts] > 0
    d = np.zeros(len(weak) + 1, dtype=np.int64)
    np.add.at(d, starts[hit], 1)
    np.add.at(d, stops[hit], -1)
    return np.cumsum(d[:-1]) > 0


def _close_in_time(excl: np.ndarray, t_s: np.ndarray, gap_s: float, margin_s: float) -> np.ndarray:
    """Treat excluded samples as time episodes: fill gaps up to ``gap_s`` between excluded runs, then widen
    every run by ``margin_s`` on both sides (a disturbance ramps in and out under the threshold).
    """
    if not excl.any() or (gap_s <= 0 and margin_s <= 0):
        return excl
    starts, stops = runs(excl)
    t_start, t_end = t_s[starts], t_s[stops - 1]
    keep = np.r_[True, t_start[1:] - t_end[:-1] > gap_s]  # a run that does not join the previous one
    g_start = t_start[keep] - margin_s
    g_end = np.maximum.reduceat(t_end, np.flatnonzero(keep)) + margin_s
    i0 = np.searchsorted(t_s, g_start, side="left")
    i1 = np.searchsorted(t_s, g_end, side="right")
    d = np.zeros(len(excl) + 1, dtype=np.int64)
    np.add.at(d, i0, 1)
    np.add.at(d, i1, -1)
    return np.cumsum(d[:-1]) > 0


def _exclusion(
    fit: _Fit, m: np.ndarray, t_s: np.ndarray, med: float, mad: float, p: MagFitParams
) -> np.ndarray:
    """Inlier mask (True = kept) of every sample under ``fit``, given the residual's median and MAD."""
    r = norm3(_affine(m, fit.c, fit.W)) - 1.0  # relative to B
    b = float(np.linalg.det(fit.W)) ** (-1.0 / 3.0)
    dev = np.abs(r - med)
    strong = dev > max(p.outlier_mad_k * mad, p.outlier_floor_ut / b)
    weak = dev > max(p.outlier_mad_k_low * mad, p.outlier_floor_ut / b)
    return ~_close_in_time(_hysteresis(strong, weak), t_s, p.exclusion_gap_fill_s, p.exclusion_margin_s)


def _robust_fit(
    method: str,
    m: np.ndarray,
    t_s: np.ndarray,
    p: MagFitParams,
    inliers: np.ndarray | None = None,
    forced: np.ndarray | None = None,
) -> tuple[_Fit, np.ndarray, int, float, float]:
    """Fit → residual of all samples → trim beyond k·MAD (as time episodes) → refit, until stable.
    ``forced`` (bool, True = excluded whatever the residual): the samples found inconsistent with the
    gyroscope (:mod:`omotion.calibration.consistency`).

    Returns the fit, the inlier mask, the iterations, and the residual's median and MAD (relative).
    """
    inl = np.ones(len(m), dtype=bool) if inliers is None else inliers.copy()
    if forced is not None:
        inl &= ~forced
    fit = None
    it = 0
    med = mad = 0.0
    for _ in range(p.max_robust_iter if p.robust else 1):
        it += 1
        idx = _subsample(np.flatnonzero(inl), p.fit_max_samples)
        if len(idx) < p.min_samples:
            break
        fit = _fit_raw(method, m[idx], start=fit)
        if not p.robust:
            break
        r = norm3(_affine(m[inl], fit.c, fit.W)) - 1.0
        med = float(np.median(r))
        mad = 1.4826 * float(np.median(np.abs(r - med)))
        new = _exclusion(fit, m, t_s, med, mad, p)
        if forced is not None:
            new &= ~forced
        if np.array_equal(new, inl):
            break
        inl = new
    if fit is None:
        raise CalibrationError(
            "too few samples left after excluding magnetic disturbances",
            expected=f">= {p.min_samples}",
            found=str(int(inl.sum())),
        )
    return fit, inl, it, med, mad


@dataclass(frozen=True)
class _Trim:
    """A trimmed fit on the samples iterated on (all of them, or the evenly spaced ``sub``)."""

    fit: _Fit
    inl: np.ndarray  # inlier mask of the iterated samples
    it: int
    med: float
    mad: float


def _trim(
    method: str,
    s: MagSamples,
    p: MagFitParams,
    sub: np.ndarray | None,
    init: np.ndarray | None,
    forced: np.ndarray | None = None,
) -> _Trim:
    m, t = (s.mag, s.t_s) if sub is None else (s.mag[sub], s.t_s[sub])
    f = forced if forced is None or sub is None else forced[sub]
    return _Trim(*_robust_fit(method, m, t, p, init, f))


def _to_full(
    method: str,
    tr: _Trim,
    s: MagSamples,
    p: MagFitParams,
    sub: np.ndarray | None,
    forced: np.ndarray | None = None,
) -> tuple[_Fit, np.ndarray, int]:
    """Fit, inlier mask of every sample and iterations: a long session's trim (on ``sub``) is followed
    by one exclusion pass over every sample and a final refit on the samples kept.
    """
    if sub is None:
        return tr.fit, tr.inl, tr.it
    if not p.robust:
        return tr.fit, (np.ones(len(s.mag), dtype=bool) if forced is None else ~forced), tr.it
    inl = _exclusion(tr.fit, s.mag, s.t_s, tr.med, tr.mad, p)
    if forced is not None:
        inl &= ~forced
    fit = _fit_raw(method, s.mag[_subsample(np.flatnonzero(inl), p.fit_max_samples)], start=tr.fit)
    return fit, inl, tr.it


def _take(s: MagSamples, sub: np.ndarray) -> MagSamples:
    return MagSamples(index=s.index[sub], t_s=s.t_s[sub], mag=s.mag[sub], acc=s.acc[sub], gyr=s.gyr[sub])


# --------------------------------------------------------------------------------------------------
# Public
# --------------------------------------------------------------------------------------------------


def _rms_about(x: np.ndarray, value: float) -> float:
    """``sqrt(mean((x - value) ** 2))`` with one temporary (``** 2`` is ``np.square``, here in place)."""
    d = x - value
    np.square(d, out=d)
    return float(np.sqrt(np.mean(d)))


def _metrics(
    method: str,
    fit: _Fit,
    inl: np.ndarray,
    it: int,
    s: MagSamples | _SessionRows,
    p: MagFitParams,
    n_fit: int,
) -> MagCalibration:
    b_geo = float(np.linalg.det(fit.W)) ** (-1.0 / 3.0)
    field = float(p.field_strength_ut) if p.field_strength_ut is not None else b_geo
    fitting = field * fit.W
    if method != "ellipsoid" and p.field_strength_ut is None:
        fitting = np.eye(3)  # exactly I, not I·(1 ± 1e-16)
    # block by block over the samples (row by row: the same values as over the whole; a day-long
    # session's rows read from the recording, its pages released behind): the norms, the coverage
    # bins' counts and the dips of the still samples; the reductions whole over them
    # the dips fill a prefix of a (K,) array (its untouched pages never resident): the same pairwise
    # mean and std as of the blocks' dips concatenated, with no list of blocks and no copy
    norm, dips = np.empty(len(inl)), np.empty(len(inl))
    counts = 0
    k = kd = 0
    for mag, acc, gyr in _blocks_of(s):
        M = _affine(mag, fit.c, fitting)
        nb = norm[k : k + len(M)]
        nb[:] = norm3(M)
        ib = inl[k : k + len(M)]
        k += len(M)
        counts = counts + sphere_bin_counts(M[ib], bands=p.coverage_bands)
        acc_n = norm3(acc)
        still = (
            ib
            & np.isfinite(acc_n)
            & (np.abs(acc_n - STANDARD_GRAVITY) < p.dip_acc_tol_m_s2)
            & (norm3(gyr) < p.dip_max_gyr_rad_s)
        )
        d = dip_angles_deg(M[still], acc[still])
        dips[kd : kd + len(d)] = d
        kd += len(d)
    dip = dips[:kd]
    del dips
    n_in = norm if inl.all() else norm[inl]  # the same values (a copy of every row otherwise)
    n_used, n_excl = int(inl.sum()), int((~inl).sum())
    n_std = n_in.std()  # once (a pass and a temporary of the samples each)
    metrics: dict[str, float | int] = {
        "norm_mean_ut": float(n_in.mean()),
        "norm_std_ut": float(n_std),
        "norm_std_pct": float(100.0 * n_std / field),
        "residual_ut": _rms_about(n_in, field),
        "residual_all_ut": _rms_about(norm, field),
        "coverage_pct": coverage_pct_of(counts) if k else 0.0,
        "condition_number": float(fit.cond),
        "samples_used": n_used,
        "samples_excluded": n_excl,
        "excluded_pct": float(100.0 * n_excl / len(inl)),
        "fit_samples": int(n_fit),
        "robust_iterations": int(it),
    }
    metrics["dip_samples"] = len(dip)
    if len(dip) >= 10:
        metrics["dip_deg"] = float(dip.mean())
        metrics["dip_std_deg"] = float(dip.std())
    # strict JSON has no NaN/inf: a metric that is not finite is left out rather than written as a token
    return MagCalibration(
        method=method,
        offset_ut=fit.c.copy(),
        fitting=fitting,
        field_ut=field,
        metrics=MagMetrics(**{k: v for k, v in metrics.items() if np.isfinite(v)}),
        excluded_spans_s=()
        if n_excl == 0  # spans_s of no excluded sample: () (without reading the samples' times)
        else spans_s(s.t_s, ~inl, end="last", merge_s=p.span_merge_s, decimals=4),
    )


def _check_coverage(
    s: MagSamples, fit: _Fit, inl: np.ndarray, p: MagFitParams, where: str, sub: np.ndarray | None
) -> None:
    """The pre-fit coverage check (on the evenly spaced subsample of a long session: it only has to see
    whether enough directions were visited; the reported coverage uses every sample). ``inl`` is the
    inlier mask of the samples the trimming iterated on (all, or ``sub``).
    """
    use = inl if sub is None else sub[inl]
    cov = sphere_coverage_pct(_affine(s.mag[use], fit.c, fit.W), bands=p.coverage_bands)
    if cov < p.min_fit_coverage_pct:
        raise CalibrationError(
            f"coverage {cov:.0f} %: the samples cover too few field directions to fit "
            "a calibration; rotate the sensor through more orientations, or pass --sweep",
            where=where,
            expected=f">= {p.min_fit_coverage_pct:.0f} % of directions",
        )


def finite_samples(recording: Recording) -> MagSamples:
    """The finite magnetometer rows of a recording, without the fit's input checks (planarity,
    spread, count): for scoring a given model on a session.

    Raises
    ------
    CalibrationError
        No magnetometer channel, or no finite sample.
    """
    if recording.mag is None or not recording.has_mag:
        raise CalibrationError(
            "no magnetometer samples",
            where=_where(recording),
            expected="a recording with finite magnetometer samples",
            found="none",
        )
    m = np.asarray(recording.mag, dtype=float)
    idx = np.flatnonzero(np.isfinite(m).all(axis=1))
    t_s = (recording.time_ns[idx] - recording.time_ns[0]) / 1e9
    return MagSamples(
        index=idx,
        t_s=t_s,
        mag=m[idx],
        acc=np.asarray(recording.acc, dtype=float)[idx],
        gyr=np.asarray(recording.gyr, dtype=float)[idx],
    )


def _forced(s: MagSamples | _SessionRows, exclude: np.ndarray | None) -> np.ndarray | None:
    """``exclude`` (bool over the recording's rows) at the magnetometer rows, or None."""
    if exclude is None:
        return None
    f = np.asarray(exclude, dtype=bool)[s.index] if isinstance(s, MagSamples) else exclude[s.ok]
    return f if f.any() else None


class _SessionRows:
    """The finite magnetometer rows of a recording as :func:`finite_samples` gives them, read block by
    block from the recording (:func:`_blocks_of`, each block's pages released behind it) instead of
    copied: ``ok`` (N,) bool the finite rows, ``count`` of them, ``t_s`` (K,) their times, s since the
    first sample (the same arithmetic as :func:`finite_samples`').

    Raises
    ------
    CalibrationError
        No magnetometer channel, or no finite sample (:func:`finite_samples`' message).
    """

    def __init__(self, recording: Recording) -> None:
        self.recording = recording
        self.ok = None if recording.mag is None else finite_rows(recording.mag)
        if self.ok is None or not self.ok.any():
            raise CalibrationError(
                "no magnetometer samples",
                where=_where(recording),
                expected="a recording with finite magnetometer samples",
                found="none",
            )
        self.count = int(np.count_nonzero(self.ok))

    @functools.cached_property
    def t_s(self) -> np.ndarray:
        # made when first read (the excluded spans only: 69 MB at 24 h, 100 Hz, for nothing when
        # no sample is excluded)
        t = self.recording.time_ns
        t_s = np.empty(self.count)
        k = 0
        for lo, hi in spans(len(t)):
            sel = t[lo:hi][self.ok[lo:hi]]
            t_s[k : k + len(sel)] = (sel - t[0]) / 1e9
            k += len(sel)
        return t_s


def _blocks_of(s: MagSamples | _SessionRows) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``(mag, acc, gyr)`` of consecutive blocks of the samples' rows (of :data:`blocks.BLOCK_ROWS`
    rows of the recording for :class:`_SessionRows`, its pages released after each).
    """
    if isinstance(s, MagSamples):
        for lo, hi in spans(len(s.mag)):
            yield s.mag[lo:hi], s.acc[lo:hi], s.gyr[lo:hi]
        return
    rec = s.recording
    for lo, hi in spans(len(rec)):
        sel = s.ok[lo:hi]
        if sel.any():
            yield (
                np.asarray(rec.mag[lo:hi], dtype=float)[sel],
                np.asarray(rec.acc[lo:hi], dtype=float)[sel],
                np.asarray(rec.gyr[lo:hi], dtype=float)[sel],
            )
        release_rows(rec.mag, lo, hi)
        release_rows(rec.acc, lo, hi)
        release_rows(rec.gyr, lo, hi)


def fit_magnetometer(
    recording: Recording,
    method: str = "auto",
    *,
    params: MagFitParams | None = None,
    gate: GateThresholds | None = None,
    exclude: np.ndarray | None = None,
) -> MagCalibration:
    """Fit the hard- and soft-iron calibration of a recording's magnetometer.

    Parameters
    ----------
    recording
        A sweep (or a session) with ``mag`` (N, 3) µT, sensor frame; NaN rows (no sample) are skipped.
        ``acc`` and ``gyr`` at the same rows give the dip-angle metric at low-motion samples.
    method
        ``"auto"``, ``"minmax"``, ``"sphere"`` or ``"ellipsoid"`` (see the module docstring).
    params
        :class:`MagFitParams` (defaults when None).
    gate
        Thresholds ``auto`` judges candidates by (defaults when None).
    exclude
        (N,) bool over the recording's rows: samples the fit must not use whatever their norm residual
        (those found inconsistent with the gyroscope, :func:`omotion.calibration.consistency.fit_consistent`);
        they count as excluded in the metrics and the spans.

    Returns
    -------
    MagCalibration
        ``offset_ut`` (3,) µT, ``fitting`` (3, 3), ``field_ut`` B (µT), ``metrics`` (norm_std_ut,
        norm_std_pct, residual_ut, coverage_pct, dip_deg/dip_std_deg when at least 10 low-motion
        samples, condition_number, samples_used, samples_excluded, optimizer_evaluations, ...),
        ``excluded_spans_s`` (s since the recording's first sample).

    Raises
    ------
    CalibrationError
        Bad input (see :func:`mag_samples`), coverage below ``min_fit_coverage_pct``, more than
        ``max_excluded_pct`` samples disturbed, or a degenerate fit.
    """
    if method not in METHODS:
        raise CalibrationError(f"unknown calibration method {method!r}", expected=" | ".join(METHODS))
    p = params or MagFitParams()
    _EVALS[0] = 0
    _MAX_NFEV[0] = p.max_optimizer_evaluations
    where = _where(recording)
    s = mag_samples(recording, p)
    forced = _forced(s, exclude)
    n = len(s.mag)
    sub = _subsample(np.arange(n), p.robust_max_samples) if n > p.robust_max_samples else None
    # the sphere first: the coverage check, the start of the other methods' trimming, auto's candidate
    sph = _trim("sphere", s, p, sub, None, forced)
    _check_coverage(s, sph.fit, sph.inl, p, where, sub)

    def finish(meth: str, fit: _Fit, inl: np.ndarray, it: int, on: MagSamples = s) -> MagCalibration:
        excl = 100.0 * (~inl).sum() / len(inl)
        if excl > p.max_excluded_pct:
            raise CalibrationError(
                f"{excl:.0f} % of the magnetometer samples look magnetically disturbed",
                where=where,
                expected=f"<= {p.max_excluded_pct:.0f} %; repeat the sweep away from metal and magnets",
            )
        return _metrics(meth, fit, inl, it, on, p, min(int(inl.sum()), p.fit_max_samples))

    def done(cal: MagCalibration, **extra: float) -> MagCalibration:
        return dataclasses.replace(
            cal, metrics=dataclasses.replace(cal.metrics, **extra, optimizer_evaluations=_EVALS[0])
        )

    if method == "sphere":
        return done(finish("sphere", *_to_full("sphere", sph, s, p, sub, forced)))
    if method in ("minmax", "ellipsoid"):
        return done(
            finish(method, *_to_full(method, _trim(method, s, p, sub, sph.inl, forced), s, p, sub, forced))
        )
    # auto: the candidates are judged on the samples the trimming iterated on (every sample, or the
    # evenly spaced subsample of a long session); only the chosen one is finished on every sample
    s_it = s if sub is None else _take(s, sub)
    cand_s = finish("sphere", sph.fit, sph.inl, sph.it, s_it)
    extra: dict[str, float] = {
        "auto_sphere_residual_ut": cand_s.metrics.residual_ut,
        "auto_samples_judged": len(s_it.mag),
    }
    if cand_s.metrics.coverage_pct < p.ellipsoid_min_coverage_pct:
        # a cap of the sphere does not determine an ellipsoid: skip the slow, ill-posed fit
        chosen, tr = "sphere", sph
        extra["auto_ellipsoid_skipped"] = 1
    else:
        try:
            ell = _trim("ellipsoid", s, p, sub, sph.inl, forced)
            cand_e = finish("ellipsoid", ell.fit, ell.inl, ell.it, s_it)
        except CalibrationError:  # a degenerate ellipsoid: the sphere is the answer
            chosen, tr = "sphere", sph
            extra["auto_ellipsoid_failed"] = 1
        else:
            g = gate or GateThresholds()
            v_s = _VERDICT_RANK[evaluate_gate(cand_s, g).verdict]
            v_e = _VERDICT_RANK[evaluate_gate(cand_e, g).verdict]
            r_s, r_e = cand_s.metrics.residual_ut, cand_e.metrics.residual_ut
            extra["auto_ellipsoid_residual_ut"] = r_e
            cond_e = cand_e.metrics.condition_number
            take_e = (np.inf if cond_e is None else cond_e) <= p.max_condition_number and (
                v_e < v_s or r_e <= (1.0 - p.auto_margin_pct / 100.0) * r_s
            )
            chosen, tr = ("ellipsoid", ell) if take_e else ("sphere", sph)
    if sub is None:
        final = cand_e if chosen == "ellipsoid" else cand_s
    else:
        final = finish(chosen, *_to_full(chosen, tr, s, p, sub, forced))
    return done(final, **extra)


def model_on_session(
    recording: Recording,
    offset_ut: np.ndarray,
    fitting: np.ndarray,
    field_ut: float,
    method: str,
    *,
    params: MagFitParams | None = None,
    exclude: np.ndarray | None = None,
) -> MagCalibration:
    """A given magnetometer model (the identity, a stored calibration) with its metrics on ``recording``.

    The metrics are those of :func:`fit_magnetometer` (norm, residual, coverage, dip) on every finite
    sample but ``exclude`` (bool over the recording's rows); nothing is fitted. ``fitting`` (3, 3) is
    kept as given.
    """
    p = params or MagFitParams()
    s = _SessionRows(recording)  # the finite rows, read block by block (no copies: a day-long session)
    f = _forced(s, exclude)
    inl = np.ones(s.count, dtype=bool) if f is None else ~f
    fitting = np.asarray(fitting, dtype=float)
    fit = _Fit(c=np.asarray(offset_ut, dtype=float), W=fitting / float(field_ut), cond=1.0)
    cal = _metrics("ellipsoid", fit, inl, 0, s, dataclasses.replace(p, field_strength_ut=float(field_ut)), 0)
    return dataclasses.replace(cal, method=method, fitting=fitting.copy())
