"""Helpers shared by the fusion filters of this package (not public API).

Building an :class:`~omotion.records.Orientation` from a quaternion series, the earth-frame
covariance of independent Euler-angle errors, hold-last of magnetometer rows, split-run time steps,
whether a run has a heading.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..conventions import NS_PER_S, euler_singular, quat_normalize, quat_to_euler
from ..records import Orientation
from .base import FusionInputs
from .flags import FLAG_EULER_SINGULAR


def orientation_from_quat(
    name: str,
    inputs: FusionInputs,
    quat: np.ndarray,
    *,
    heading_available: bool,
    sigma_deg: np.ndarray | None = None,
    cov_rad2: np.ndarray | None = None,
    gyro_bias_rad_s: np.ndarray | None = None,
    flags: dict[str, np.ndarray] | None = None,
    diagnostics: dict[str, np.ndarray] | None = None,
    params: Any = None,
    euler_rad: np.ndarray | None = None,
) -> Orientation:
    """Assemble the Orientation record of a filter run.

    Parameters
    ----------
    quat : (N, 4) wxyz sensor → ENU; normalised here (sign with w ≥ 0).
    heading_available : False for 6-D results: Euler yaw (and its σ) become NaN.
    euler_rad : (N, 3) roll, pitch, yaw of ``quat`` when the caller has them (then ``quat`` must
        already be unit with w ≥ 0); computed from ``quat`` otherwise.

    The flag ``euler_singular`` (|pitch| > ``EULER_SINGULAR_PITCH_DEG``) is always added: there the
    roll/yaw split of the Euler output is not meaningful, the quaternion is.
    """
    import dataclasses

    if euler_rad is None:
        quat = quat_normalize(quat)
        eul = quat_to_euler(quat)
    else:
        eul = euler_rad
    euler_deg = np.rad2deg(eul)
    flags = dict(flags or {})
    flags[FLAG_EULER_SINGULAR] = euler_singular(eul)
    if not heading_available:
        euler_deg[:, 2] = np.nan
        if sigma_deg is not None:
            sigma_deg = sigma_deg.copy()
            sigma_deg[:, 2] = np.nan
    pdict = dataclasses.asdict(params) if dataclasses.is_dataclass(params) else dict(params or {})
    return Orientation(
        filter=name,
        time_ns=np.asarray(inputs.time_ns),
        quat=quat,
        euler_deg=euler_deg,
        sigma_deg=sigma_deg,
        cov_rad2=cov_rad2,
        gyro_bias_rad_s=gyro_bias_rad_s,
        flags=flags,
        diagnostics=dict(diagnostics or {}),
        heading_available=heading_available,
        params=pdict,
    )


def euler_jacobian_earth(euler_rad: np.ndarray) -> np.ndarray:
    """Jacobian (N, 3, 3) from small roll/pitch/yaw changes to the earth-frame rotation vector.

    For ``R = Rz(yaw)·Ry(pitch)·Rx(roll)``, ``δθ_E = J·(δroll, δpitch, δyaw)`` with the columns
    ``Rz·Ry·e_x``, ``Rz·e_y``, ``e_z``.
    """
    r, p, y = np.moveaxis(np.asarray(euler_rad, dtype=float), -1, 0)
    cy, sy, cp, sp = np.cos(y), np.sin(y), np.cos(p), np.sin(p)
    n = r.shape
    J = np.zeros(n + (3, 3))
    J[..., 0, 0], J[..., 1, 0], J[..., 2, 0] = cy * cp, sy * cp, -sp
    J[..., 0, 1], J[..., 1, 1] = -sy, cy
    J[..., 2, 2] = 1.0
    return J


def euler_cov_to_earth(euler_rad: np.ndarray, var_rad2: np.ndarray) -> np.ndarray:
    """Earth-frame attitude error covariance (N, 3, 3) rad² of independent Euler errors (N, 3) rad²."""
    J = euler_jacobian_earth(euler_rad)
    return np.einsum("nij,nj,nkj->nik", J, var_rad2, J)


def hold_last(mag: np.ndarray, last: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Fill NaN rows of ``mag`` (N, 3) with the last finite row (``last`` before the first).

    Rows before the first finite one take ``last`` when given, else the first finite row
    (back-filled). Returns the filled array and a (N,) bool mask of the rows that were filled.
    """
    mag = np.asarray(mag, dtype=float)
    ok = np.isfinite(mag).all(axis=1)
    held = ~ok
    if ok.all() or not ok.any() and last is None:
        return mag.copy(), held
    idx = np.where(ok, np.arange(len(mag)), -1)
    np.maximum.accumulate(idx, out=idx)
    out = np.empty_like(mag)
    have = idx >= 0
    out[have] = mag[idx[have]]
    if (~have).any():
        first = last if last is not None else mag[np.argmax(ok)]
        out[~have] = first
    return out, held


def has_heading(inputs: FusionInputs, state: Any = None) -> bool:
    """Does the run have a heading: ``state.heading`` when continuing a run (every online filter's
    State has that field: the first block decides for the whole run), else whether ``inputs.mag``
    has at least one finite row (checked block by block: usually the first decides).
    """
    if state is not None:
        return bool(state.heading)
    if inputs.mag is None:
        return False
    for a in range(0, len(inputs.mag), 4096):
        if np.isfinite(inputs.mag[a : a + 4096]).all(axis=1).any():
            return True
    return False


def split_dt(inputs: FusionInputs, last_time_ns: int | None) -> np.ndarray:
    """Sample periods (N,) s; the first one is measured from the previous chunk's last sample."""
    dt = np.asarray(inputs.dt_s, dtype=float).copy()
    if last_time_ns is not None and len(dt):
        dt[0] = (int(inputs.time_ns[0]) - int(last_time_ns)) / NS_PER_S
    return dt
