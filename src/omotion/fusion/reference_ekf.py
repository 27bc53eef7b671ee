"""Slow reference of the smoother: the same filter written sample by sample in numpy, for clarity.

It takes the :class:`~omotion.fusion.smoother.Prepared` inputs (the vectorised preparation is shared)
and runs the forward error-state Kalman filter with explicit matrices (``F``, ``Q``, ``H``, ``K``),
and the backward pass as the classic Rauch–Tung–Striebel recursion with the gain
``C = P_{k|k} Fᵀ P_{k+1|k}⁻¹`` (a matrix inverse per sample), where the fast kernel uses the
equivalent Bryson–Frazier information form. Quaternion algebra goes through
:mod:`omotion.conventions` (and scipy's ``Rotation`` for the rotation matrix), not through the
kernel's helpers, so the two share no arithmetic code. ~10⁴ samples/s: tests only.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..conventions import quat_conj, quat_from_rotvec, quat_mul, quat_to_rotvec, wxyz_to_xyzw
from . import _smoother_kernels as K


def _rot(q: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(wxyz_to_xyzw(q)).as_matrix()


def _F_Q(q_pred: np.ndarray, w: np.ndarray, dt: float, prm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    F = np.eye(6)
    F[:3, 3:] = -_rot(q_pred) * dt
    qa = (prm[K.P_Q_ANGLE] + prm[K.P_Q_ANGLE_RATE] * float(w @ w)) * dt
    Q = np.diag([qa, qa, qa] + [prm[K.P_Q_BIAS] * dt] * 3)
    return F, Q


def _scalar(P: np.ndarray, x: np.ndarray, idx: int | np.ndarray, z: float,
            r: float) -> tuple[np.ndarray, np.ndarray]:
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


def forward(pr) -> dict[str, np.ndarray]:
    """Forward filter. Returns ``q`` (N, 4), ``b`` (N, 3), ``P`` (N, 6, 6) filtered, ``flags`` (N,)."""
    n = len(pr.gyr)
    prm = pr.prm
    q = pr.q0.copy()
    b = pr.b0.copy()
    P = pr.P0.copy()
    out_q = np.empty((n, 4))
    out_b = np.empty((n, 3))
    out_P = np.empty((n, 6, 6))
    flags = np.zeros(n, dtype=np.int8)
    for k in range(n):
        if k > 0:
            w = pr.gyr[k] - b
            q = quat_mul(q, quat_from_rotvec(w * pr.dt[k]))
            q = q / np.linalg.norm(q)
            F, Q = _F_Q(q, w, pr.dt[k], prm)
            P = F @ P @ F.T + Q
        R = _rot(q)
        x = np.zeros(6)
        fl = 0
        a = pr.acc[k]
        if np.isfinite(pr.acc_var[k]):
            g_e = R @ (a / np.linalg.norm(a))  # ≈ e_z + e_z × δθ
            P, x = _scalar(P, x, 0, g_e[1], pr.acc_var[k])
            P, x = _scalar(P, x, 1, -g_e[0], pr.acc_var[k])
        else:
            fl |= 1
        m = pr.mag[k]
        if prm[K.P_MAG_TILT_COUPLING] >= 0 and np.isfinite(m).all():
            m_e = R @ m
            h = np.hypot(m_e[0], m_e[1])
            dip = np.arctan2(-m_e[2], h)
            dn = (np.linalg.norm(m_e) - prm[K.P_MAG_NORM_REF]) / prm[K.P_MAG_NORM_TOL]
            dd = (dip - prm[K.P_MAG_DIP_REF]) / prm[K.P_MAG_DIP_TOL]
            if dn**2 > 1 or dd**2 > 1 or h < prm[K.P_MAG_MIN_H]:
                fl |= 2
            else:
                r = prm[K.P_MAG_VAR] / h**2 * (1.0 + 3.0 * (dn**2 + dd**2))
                # Jacobian of the heading angle with respect to δθ (tilt leaks the vertical field)
                H = np.array([-m_e[2] * m_e[0] / h**2, -m_e[2] * m_e[1] / h**2, 1.0, 0.0, 0.0, 0.0])
                if prm[K.P_MAG_TILT_COUPLING] > 0:
                    P, x = _scalar(P, x, H, np.arctan2(m_e[0], m_e[1]), r)
                else:  # heading only: the tilt part becomes measurement variance
                    r = r + H[:2] @ P[:2, :2] @ H[:2]
                    P, x = _scalar(P, x, 2, np.arctan2(m_e[0], m_e[1]), r)
                fl |= 4
        if pr.rest[k]:
            for i in range(3):
                P, x = _scalar(P, x, 3 + i, pr.gyr[k, i] - b[i], prm[K.P_ZR_VAR])
        q = quat_mul(quat_from_rotvec(x[:3]), q)
        q = q / np.linalg.norm(q)
        b = b + x[3:]
        out_q[k], out_b[k], out_P[k], flags[k] = q, b, 0.5 * (P + P.T), fl
    return {"q": out_q, "b": out_b, "P": out_P, "flags": flags}


def smooth(pr, fw: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Classic RTS on the error state. Returns ``q`` (N, 4), ``b`` (N, 3), ``cov`` (N, 3, 3)."""
    n = len(pr.gyr)
    qs = np.empty((n, 4))
    bs = np.empty((n, 3))
    Ps = np.empty((n, 6, 6))
    qs[-1], bs[-1], Ps[-1] = fw["q"][-1], fw["b"][-1], fw["P"][-1]
    for k in range(n - 2, -1, -1):
        qf, bf, Pf = fw["q"][k], fw["b"][k], fw["P"][k]
        w = pr.gyr[k + 1] - bf
        qp = quat_mul(qf, quat_from_rotvec(w * pr.dt[k + 1]))
        qp = qp / np.linalg.norm(qp)
        F, Q = _F_Q(qp, w, pr.dt[k + 1], pr.prm)
        Pp = F @ Pf @ F.T + Q
        C = Pf @ F.T @ np.linalg.inv(Pp)
        e = np.concatenate([quat_to_rotvec(quat_mul(qs[k + 1], quat_conj(qp))), bs[k + 1] - bf])
        d = C @ e
        q = quat_mul(quat_from_rotvec(d[:3]), qf)
        qs[k] = q / np.linalg.norm(q) * (1.0 if q[0] >= 0 else -1.0)
        bs[k] = bf + d[3:]
        Ps[k] = Pf + C @ (Ps[k + 1] - Pp) @ C.T
    return {"q": qs, "b": bs, "cov": Ps[:, :3, :3]}
