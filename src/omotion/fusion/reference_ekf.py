"""Slow reference of the smoother: the same filter written out in numpy, for clarity.

It takes the :class:`~omotion.fusion.smoother.Prepared` inputs (the vectorised preparation is shared)
and runs the multi-rate ("epoch") error-state Kalman filter of the spec shared with the kernels
(``/work/briefs/s2_epoch_spec.md``): the nominal quaternion is propagated at every sample, the
covariance is predicted and the measurement updates are applied once per epoch of ``M = pr.epoch``
samples (``M = 1``: the per-sample filter). Explicit matrices (``F``, ``Q``, ``H``, ``K``) throughout;
the backward pass is the classic Rauch–Tung–Striebel recursion on the epoch chain with the gain
``C = P⁺_{e-1} F_eᵀ (P⁻_e)⁻¹`` (a matrix inverse per epoch), where the fast kernel uses the
equivalent Bryson–Frazier information form; the per-sample smoothed output interpolates the
correction between epochs. Quaternion algebra goes through :mod:`omotion.conventions` (and scipy's
``Rotation`` for the rotation matrix), not through the kernel's helpers, so the two share no
arithmetic code. ~10⁴ samples/s: tests only.

Epochs: ``k_e = min(e·M, n-1)`` for ``e = 0 .. E-1``, ``E = ceil((n-1)/M) + 1`` (``E = 1`` for
``n = 1``); epoch 0 is sample 0 alone, block ``e ≥ 1`` the samples ``k_{e-1}+1 .. k_e``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..conventions import quat_conj, quat_from_rotvec, quat_mul, quat_normalize, quat_to_rotvec, wxyz_to_xyzw
from ..errors import FusionError
from . import _smoother_kernels as K


def _rot(q: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(wxyz_to_xyzw(q)).as_matrix()


def _wrap(a: float) -> float:
    """Angle wrapped to (-π, π]."""
    return float(np.pi - (np.pi - a) % (2.0 * np.pi))


def epoch_indices(n: int, m: int) -> np.ndarray:
    """(E,) int: the sample index ``k_e = min(e·m, n-1)`` of each epoch, ``E = ceil((n-1)/m) + 1``."""
    if m < 1 or int(m) != m:
        raise FusionError(
            "invalid epoch length", where="reference_ekf", expected="an int >= 1", found=repr(m)
        )
    if n <= 1:
        return np.zeros(1, dtype=np.int64)
    n_ep = -(-(n - 1) // m) + 1
    return np.minimum(np.arange(n_ep, dtype=np.int64) * m, n - 1)


def _F(G: np.ndarray) -> np.ndarray:
    """Error-state transition over one block: ``[[I, -G], [0, I]]`` with ``G = Σ R_j dt_j``."""
    F = np.eye(6)
    F[:3, 3:] = -G
    return F


def _scalar(
    P: np.ndarray, x: np.ndarray, idx: int | np.ndarray, z: float, r: float
) -> tuple[np.ndarray, np.ndarray]:
    """Kalman update with one measurement ``z = H x + v``; ``idx`` a state index or the row H (6,)."""
    H = np.zeros((1, 6))
    if isinstance(idx, np.ndarray):
        H[0] = idx
    else:
        H[0, idx] = 1.0
    S = (H @ P @ H.T).item() + r
    Kg = P @ H.T / S
    x = x + (Kg * (z - (H @ x).item())).ravel()
    P = (np.eye(6) - Kg @ H) @ P
    return P, x


class _Sums:
    """Weighted sums of the measurements of one block (spec: wa, za, wm, zm, zh, nr, zr)."""

    def __init__(self) -> None:
        self.wa = 0.0
        self.za = np.zeros(2)
        self.wm = 0.0
        self.zm = 0.0
        self.zh = np.zeros(2)
        self.nu_ref: float | None = None
        self.nr = 0
        self.zr = np.zeros(3)


def _measure(pr, j: int, q: np.ndarray, b: np.ndarray, sums: _Sums) -> tuple[int, np.ndarray]:
    """Add sample ``j`` (nominal ``q``, bias ``b``) to ``sums``; returns its flags and diag row (4,)."""
    prm = pr.prm
    R = _rot(q)
    fl = 0
    diag = np.full(4, np.nan)
    a = pr.acc[j]
    an = np.linalg.norm(a)
    if pr.acc_var[j] < np.inf and an > 0:
        g_e = R @ (a / an)  # ≈ e_z + e_z × δθ = (-δθy, δθx, 1)
        inv = 1.0 / pr.acc_var[j]
        sums.wa += inv
        sums.za += np.array([g_e[1], -g_e[0]]) * inv
        diag[:2] = g_e[1], -g_e[0]
    else:
        fl |= K.BIT_ACC_UNUSED
    m = pr.mag[j]
    if prm[K.P_MAG_TILT_COUPLING] >= 0 and np.isfinite(m).all():
        m_e = R @ m
        h = np.hypot(m_e[0], m_e[1])
        dip = np.arctan2(-m_e[2], h)
        dn = (np.linalg.norm(m_e) - prm[K.P_MAG_NORM_REF]) / prm[K.P_MAG_NORM_TOL]
        dd = (dip - prm[K.P_MAG_DIP_REF]) / prm[K.P_MAG_DIP_TOL]
        diag[3] = dip - prm[K.P_MAG_DIP_REF]
        if dn**2 > 1 or dd**2 > 1 or h < prm[K.P_MAG_MIN_H]:
            fl |= K.BIT_MAG_DISTURBED
        else:
            nu = float(np.arctan2(m_e[0], m_e[1]))
            r = prm[K.P_MAG_VAR] / h**2 * (1.0 + 3.0 * (dn**2 + dd**2))
            # Jacobian of the heading angle with respect to δθ (tilt leaks the vertical field)
            h01 = np.array([-m_e[2] * m_e[0], -m_e[2] * m_e[1]]) / h**2
            if sums.nu_ref is None:
                sums.nu_ref = nu
            nu_unwrapped = sums.nu_ref + _wrap(nu - sums.nu_ref)
            sums.wm += 1.0 / r
            sums.zm += nu_unwrapped / r
            sums.zh += h01 / r
            diag[2] = nu
            fl |= K.BIT_MAG_USED
    if pr.rest[j]:
        sums.nr += 1
        sums.zr += pr.gyr[j] - b
    return fl, diag


def _update(P: np.ndarray, sums: _Sums, prm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The epoch's measurement updates in order (acc, mag, zero rate); returns ``P⁺`` and ``x``."""
    x = np.zeros(6)
    if sums.wa > 0:
        z = sums.za / sums.wa
        P, x = _scalar(P, x, 0, z[0], 1.0 / sums.wa)
        P, x = _scalar(P, x, 1, z[1], 1.0 / sums.wa)
    if sums.wm > 0:
        nu = sums.zm / sums.wm
        h = np.array([*(sums.zh / sums.wm), 1.0, 0.0, 0.0, 0.0])
        r = 1.0 / sums.wm
        if prm[K.P_MAG_TILT_COUPLING] > 0:
            P, x = _scalar(P, x, h, nu, r)
        else:  # heading only: the tilt part becomes measurement variance
            P, x = _scalar(P, x, 2, nu, r + h[:2] @ P[:2, :2] @ h[:2])
    if sums.nr > 0:
        z = sums.zr / sums.nr
        for i in range(3):
            P, x = _scalar(P, x, 3 + i, z[i], prm[K.P_ZR_VAR] / sums.nr)
    return P, x


def forward(pr) -> dict[str, np.ndarray]:
    """Forward epoch filter.

    Returns
    -------
    dict with, per sample (N rows): ``q`` (N, 4) wxyz (the nominal inside blocks, the posterior at
    epoch samples), ``q_nom`` (N, 4) the nominal everywhere (the prior ``q⁻`` at epoch samples),
    ``b`` (N, 3) rad/s, ``flags`` (N,) int8 (bit 0 acc not used, 1 mag disturbed, 2 mag used),
    ``diag`` (N, 4) acc innovation x, y (rad), mag heading angle (rad), dip deviation (rad), NaN where
    not defined; and per epoch (E rows): ``k_ep`` (E,) sample index, ``q_ep`` (E, 4) posterior,
    ``qm_ep`` (E, 4) prior nominal, ``b_ep`` (E, 3) posterior bias, ``P_ep`` (E, 6, 6) posterior
    covariance, ``Pp_ep`` (E, 6, 6) predicted covariance (``P0`` for epoch 0), ``x_ep`` (E, 6) the
    injected error state, ``G_ep`` (E, 3, 3) ``Σ R_j dt_j`` of the block (s) and ``Qd_ep`` (E, 6)
    the diagonal of the block's process noise.
    """
    n = len(pr.gyr)
    prm = pr.prm
    k_ep = epoch_indices(n, int(getattr(pr, "epoch", 1)))
    n_ep = len(k_ep)
    q_out = np.empty((n, 4))
    q_nom = np.empty((n, 4))
    b_out = np.empty((n, 3))
    flags = np.zeros(n, dtype=np.int8)
    diag = np.empty((n, 4))
    q_ep = np.empty((n_ep, 4))
    qm_ep = np.empty((n_ep, 4))
    b_ep = np.empty((n_ep, 3))
    P_ep = np.empty((n_ep, 6, 6))
    Pp_ep = np.empty((n_ep, 6, 6))
    x_ep = np.empty((n_ep, 6))
    G_ep = np.zeros((n_ep, 3, 3))
    Qd_ep = np.zeros((n_ep, 6))
    q = pr.q0.copy()
    b = pr.b0.copy()
    P = pr.P0.copy()
    for e in range(n_ep):
        sums = _Sums()
        if e == 0:
            block = [0]
        else:
            block = range(k_ep[e - 1] + 1, k_ep[e] + 1)
        G = np.zeros((3, 3))
        qa = qb = 0.0
        for j in block:
            if e > 0:
                w = pr.gyr[j] - b
                q = quat_mul(q, quat_from_rotvec(w * pr.dt[j]))
                q = q / np.linalg.norm(q)
                G += _rot(q) * pr.dt[j]
                qa += (prm[K.P_Q_ANGLE] + prm[K.P_Q_ANGLE_RATE] * float(w @ w)) * pr.dt[j]
                qb += prm[K.P_Q_BIAS] * pr.dt[j]
            q_out[j] = q_nom[j] = q
            b_out[j] = b
            flags[j], diag[j] = _measure(pr, j, q, b, sums)
        if e > 0:
            F = _F(G)
            Qd = np.array([qa, qa, qa, qb, qb, qb])
            P = F @ P @ F.T + np.diag(Qd)
            G_ep[e], Qd_ep[e] = G, Qd
        Pp_ep[e] = P
        qm_ep[e] = q
        P, x = _update(P, sums, prm)
        q = quat_mul(quat_from_rotvec(x[:3]), q)
        q = q / np.linalg.norm(q)
        b = b + x[3:]
        k = k_ep[e]
        q_out[k], b_out[k] = q, b
        q_ep[e], b_ep[e], P_ep[e], x_ep[e] = q, b, 0.5 * (P + P.T), x
    return {
        "q": q_out,
        "q_nom": q_nom,
        "b": b_out,
        "flags": flags,
        "diag": diag,
        "k_ep": k_ep,
        "q_ep": q_ep,
        "qm_ep": qm_ep,
        "b_ep": b_ep,
        "P_ep": P_ep,
        "Pp_ep": Pp_ep,
        "x_ep": x_ep,
        "G_ep": G_ep,
        "Qd_ep": Qd_ep,
    }


def smooth(pr, fw: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Classic RTS on the epoch chain, then the per-sample interpolation of the correction.

    Returns
    -------
    dict: ``q`` (N, 4) wxyz (w ≥ 0), ``b`` (N, 3) rad/s, ``cov`` (N, 3, 3) rad² (earth-frame
    attitude error) per sample; ``q_ep`` (E, 4), ``b_ep`` (E, 3), ``cov_ep`` (E, 3, 3) per epoch.
    """
    n = len(pr.gyr)
    k_ep = fw["k_ep"]
    n_ep = len(k_ep)
    qf, bf, Pf = fw["q_ep"], fw["b_ep"], fw["P_ep"]
    qs = np.empty((n_ep, 4))
    bs = np.empty((n_ep, 3))
    Ps = np.empty((n_ep, 6, 6))
    qs[-1], bs[-1], Ps[-1] = quat_normalize(qf[-1]), bf[-1], Pf[-1]
    for e in range(n_ep - 1, 0, -1):
        F = _F(fw["G_ep"][e])
        Pp = F @ Pf[e - 1] @ F.T + np.diag(fw["Qd_ep"][e])
        C = Pf[e - 1] @ F.T @ np.linalg.inv(Pp)
        eps = np.concatenate([quat_to_rotvec(quat_mul(qs[e], quat_conj(fw["qm_ep"][e]))), bs[e] - bf[e - 1]])
        d = C @ eps
        qs[e - 1] = quat_normalize(quat_mul(quat_from_rotvec(d[:3]), qf[e - 1]))
        bs[e - 1] = bf[e - 1] + d[3:]
        Ps[e - 1] = Pf[e - 1] + C @ (Ps[e] - Pp) @ C.T
    # per sample: interpolate the correction relative to the nominal between the block's two epochs
    c_start = quat_to_rotvec(quat_mul(qs[:-1], quat_conj(qf[:-1])))  # at k_{e-1}, (E-1, 3)
    c_end = quat_to_rotvec(quat_mul(qs[1:], quat_conj(fw["qm_ep"][1:])))  # at k_e
    e_of = np.searchsorted(k_ep, np.arange(1, n))  # block e (>= 1) of samples 1 .. n-1
    k0, k1 = k_ep[e_of - 1], k_ep[e_of]
    alpha = ((np.arange(1, n) - k0) / (k1 - k0))[:, None]
    c = (1.0 - alpha) * c_start[e_of - 1] + alpha * c_end[e_of - 1]
    q_out = np.empty((n, 4))
    b_out = np.empty((n, 3))
    cov = np.empty((n, 3, 3))
    q_out[0], b_out[0], cov[0] = qs[0], bs[0], Ps[0, :3, :3]
    q_out[1:] = quat_normalize(quat_mul(quat_from_rotvec(c), fw["q_nom"][1:]))
    b_out[1:] = (1.0 - alpha) * bs[e_of - 1] + alpha * bs[e_of]
    a3 = alpha[:, :, None]
    cov[1:] = (1.0 - a3) * Ps[e_of - 1, :3, :3] + a3 * Ps[e_of, :3, :3]
    return {"q": q_out, "b": b_out, "cov": cov, "q_ep": qs, "b_ep": bs, "cov_ep": Ps[:, :3, :3]}
