"""numba kernels of the error-state Kalman filter and its RTS smoother (see :mod:`omotion.fusion.smoother`).

Everything here works on plain float64 arrays; the meaning of each array and of the packed parameter
vector is documented in :mod:`omotion.fusion.smoother`, which is the only caller. The error state is
``x = [δθ (3, earth frame, rad), δb (3, sensor frame, rad/s)]`` with ``q_true = exp(δθ) ⊗ q_est``.
The filter works in epochs (covariance and updates once per epoch, the quaternion at every sample;
:func:`forward_kernel`). The filtered covariance is stored per epoch as its upper triangle (21
floats, :data:`TRIU`), the gains in whatever float type the caller allocates (``smoother`` uses
float32: only the backward pass reads them). Every kernel releases the GIL (``nogil``), so the two
passes can run in threads.

The same algorithm is written out sample by sample in plain numpy in
:mod:`omotion.fusion.reference_ekf`; the tests compare the two for epochs of 1 and 4 samples.

Length (~1,055 lines, kept whole on purpose): the forward, backward and chunked-pass kernels share
private numba helpers (quaternion algebra, the scalar and block updates) and the packed layouts
(:data:`TRIU`, the parameter vector) of :mod:`omotion.fusion.smoother`; split across modules, those
helpers would become cross-module API of compiled code that nothing outside the kernels should call.
Kept in one module, the helpers stay private to the kernels.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# fast-math flags without nnan/ninf: the kernels test for NaN (missing magnetometer samples)
_FM = {"nsz", "arcp", "contract", "afn", "reassoc"}

# indices into the packed parameter vector (smoother/preparation.py builds it)
P_Q_ANGLE = 0  # angle random walk variance rate, rad²/s (gyro noise density²)
P_Q_ANGLE_RATE = 1  # extra angle variance rate per (rad/s)² of rotation rate, rad²/s / (rad/s)²
P_Q_BIAS = 2  # bias random walk variance rate, (rad/s)²/s
P_ZR_VAR = 3  # zero-rate update variance per sample, (rad/s)²
P_MAG_VAR = 4  # magnetometer horizontal-field variance per sample, µT²
P_MAG_NORM_REF = 5  # reference field norm, µT
P_MAG_DIP_REF = 6  # reference dip angle, rad
P_MAG_NORM_TOL = 7  # norm deviation that counts as disturbed, µT
P_MAG_DIP_TOL = 8  # dip deviation that counts as disturbed, rad
P_MAG_MIN_H = 9  # minimum horizontal field to use, µT
P_MAG_TILT_COUPLING = 10  # 1: heading update with the full Jacobian, 0: heading only, -1: no magnetometer
N_PARAMS = 11

# bits of the per-sample int8 flags written by forward_kernel (smoother/output.py turns them into the named
# flags of omotion.fusion.flags; the numpy reference sets the same bits)
BIT_ACC_UNUSED = 1  # the acc sample was not used (-> FLAG_ACC_REJECTED)
BIT_MAG_DISTURBED = 2  # the field sample is disturbed (-> FLAG_MAG_DISTURBED)
BIT_MAG_USED = 4  # the field sample entered the heading update (-> diagnostic mag_used)

# order of the 21 stored covariance entries: the upper triangle of the 6×6 matrix, row by row
TRIU = tuple((i, j) for i in range(6) for j in range(i, 6))


@njit(cache=True, fastmath=_FM, inline="always")
def _quat_mul(p0, p1, p2, p3, q0, q1, q2, q3):
    return (
        p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3,
        p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2,
        p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1,
        p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0,
    )


@njit(cache=True, fastmath=_FM, inline="always")
def _quat_exp(vx, vy, vz):
    """Quaternion of rotation vector (vx, vy, vz) rad."""
    a2 = vx * vx + vy * vy + vz * vz
    if a2 < 1e-2:
        # series to a⁴ (error < a⁶/46080 < 3e-11 for a < 0.1 rad; the caller normalises)
        k = 0.5 - a2 / 48.0 + a2 * a2 / 3840.0
        c = 1.0 - a2 / 8.0 + a2 * a2 / 384.0
    else:
        a = math.sqrt(a2)
        k = math.sin(0.5 * a) / a
        c = math.cos(0.5 * a)
    return c, vx * k, vy * k, vz * k


@njit(cache=True, fastmath=_FM, inline="always")
def _rotmat(w, x, y, z, R):
    R[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[0, 1] = 2.0 * (x * y - w * z)
    R[0, 2] = 2.0 * (x * z + w * y)
    R[1, 0] = 2.0 * (x * y + w * z)
    R[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[1, 2] = 2.0 * (y * z - w * x)
    R[2, 0] = 2.0 * (x * z - w * y)
    R[2, 1] = 2.0 * (y * z + w * x)
    R[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@njit(cache=True, fastmath=_FM, inline="always")
def _multi_update(P, x, i0, m, z0, z1, z2, r, PH, gain, k, s0, innov, sinv):
    """``m`` (≤ 3) sequential scalar updates of x[i0], x[i0+1], ... with measurements z0, z1, z2
    (variance r each), in one sweep over P. The records go to slots ``s0 .. s0+m-1`` of row ``k`` of
    ``gain`` (E, 6, 6), ``innov`` (E, 6), ``sinv`` (E, 6).

    Exactly the sequential updates: the j-th uses the covariance column after the previous ones,
    ``P⁽ʲ⁾[:, i] = P[:, i] - Σ_{l<j} PH_l PH_l[i] / s_l``, and P ← P - Σ_j PH_j PH_jᵀ / s_j.
    The gain, innovation and 1/s of update ``j`` are stored in ``gain[k, s0+j]``, ``innov[k, s0+j]``,
    ``sinv[k, s0+j]`` for the backward pass. The 1/s are kept in scalars and all stores to the output
    arrays come last: a store to an output array before or inside the P sweep stops LLVM from
    keeping values in registers (it cannot rule out aliasing), which costs up to 4x.
    """
    inv0 = inv1 = inv2 = 0.0
    nu0 = nu1 = nu2 = 0.0
    for j in range(m):
        idx = i0 + j
        for i in range(6):
            PH[j, i] = P[i, idx]
        if j >= 1:
            f = PH[0, idx] * inv0
            for i in range(6):
                PH[j, i] -= PH[0, i] * f
        if j >= 2:
            f = PH[1, idx] * inv1
            for i in range(6):
                PH[j, i] -= PH[1, i] * f
        inv = 1.0 / (PH[j, idx] + r)
        z = z0 if j == 0 else (z1 if j == 1 else z2)
        nu = z - x[idx]
        for i in range(6):
            x[i] += PH[j, i] * inv * nu
        if j == 0:
            inv0, nu0 = inv, nu
        elif j == 1:
            inv1, nu1 = inv, nu
        else:
            inv2, nu2 = inv, nu
    for i in range(6):  # upper triangle, mirrored (P stays exactly symmetric)
        a0 = PH[0, i] * inv0
        a1 = PH[1, i] * inv1 if m > 1 else 0.0
        a2 = PH[2, i] * inv2 if m > 2 else 0.0
        for jj in range(i, 6):
            v = P[i, jj] - a0 * PH[0, jj]
            if m > 1:
                v -= a1 * PH[1, jj]
            if m > 2:
                v -= a2 * PH[2, jj]
            P[i, jj] = v
            P[jj, i] = v
    for j in range(m):
        inv = inv0 if j == 0 else (inv1 if j == 1 else inv2)
        for i in range(6):
            gain[k, s0 + j, i] = PH[j, i] * inv
        innov[k, s0 + j] = nu0 if j == 0 else (nu1 if j == 1 else nu2)
        sinv[k, s0 + j] = inv


@njit(cache=True, fastmath=_FM, inline="always")
def _heading_update(P, x, h0, h1, nu, r, ph, gain, k, innov, sinv):
    """Update with the scalar measurement ``h·δθ`` (h = (h0, h1, 1), bias part 0), slot 2."""
    for i in range(6):
        ph[i] = P[i, 0] * h0 + P[i, 1] * h1 + P[i, 2]
    s = h0 * ph[0] + h1 * ph[1] + ph[2] + r
    if not s > 0.0:
        return
    inv = 1.0 / s
    nu = nu - (h0 * x[0] + h1 * x[1] + x[2])
    for i in range(6):
        x[i] += ph[i] * inv * nu
    for i in range(6):
        a = ph[i] * inv
        for j in range(i, 6):
            v = P[i, j] - a * ph[j]
            P[i, j] = v
            P[j, i] = v
    for j in range(6):
        gain[k, 2, j] = ph[j] * inv
    innov[k, 2] = nu
    sinv[k, 2] = inv


@njit(cache=True, fastmath=_FM, inline="always")
def _wrap(a):
    """Angle wrapped to (-π, π]."""
    if a > math.pi:
        a -= 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))
    elif a <= -math.pi:
        a += 2.0 * math.pi * math.floor((math.pi - a) / (2.0 * math.pi))
    return a


@njit(cache=True, fastmath=_FM, inline="always")
def _quat_log(w, x, y, z):
    """Rotation vector (rad) of the unit quaternion (w, x, y, z)."""
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return 2.0 * x, 2.0 * y, 2.0 * z
    f = 2.0 * math.atan2(s, w) / s
    return f * x, f * y, f * z


@njit(cache=True, fastmath=_FM, inline="always")
def _put4(a, k, w, x, y, z):
    """Row k of (·, 4) ← (w, x, y, z)."""
    a[k, 0] = w
    a[k, 1] = x
    a[k, 2] = y
    a[k, 3] = z


def n_epochs(n: int, m: int) -> int:
    """Number of epochs of a recording of ``n`` samples with epochs of ``m`` samples: sample 0,
    then every ``m``-th sample, and the last sample (``k_e = min(e·m, n-1)``).
    """
    return 1 if n <= 1 else (n - 2) // m + 2


def epoch_samples(n: int, m: int) -> np.ndarray:
    """(E,) sample index ``k_e = min(e·m, n-1)`` of every epoch (see :func:`n_epochs`)."""
    return np.minimum(np.arange(n_epochs(n, m)) * m, n - 1)


@njit(cache=True, nogil=True, fastmath=_FM)
def forward_kernel(
    gyr,
    acc,
    mag,
    dt,
    acc_var,
    rest,
    q_init,
    b_init,
    P_init,
    prm,
    m_ep,
    e_lo,
    e_hi,
    q_out,
    b_out,
    flags_out,
    diag_out,
    qe_out,
    be_out,
    P_out,
    x_out,
    g_out,
    gain,
    innov,
    sinv,
    hvec,
):
    """Forward error-state Kalman filter in epochs of ``m_ep`` samples.

    The nominal quaternion is integrated at every sample (strapdown); the covariance prediction and
    the measurement updates happen once per epoch (``k_e = min(e·m_ep, n-1)``: sample 0, every
    ``m_ep``-th sample and the last one), with the information of every sample of the block summed:
    the acc and magnetometer innovations of the samples are averaged with weights 1/variance (the
    update variance is 1/Σ(1/variance)), the zero-rate measurements of the rest samples likewise; the
    transition over the block is the product of the per-sample ``F = [[I, -R dt], [0, I]]``, i.e.
    ``[[I, -ΣR dt], [0, I]]``, and the process noise the sum of the per-sample ones (the bias walk's
    effect inside one block is neglected). With ``m_ep = 1`` this is the per-sample filter.

    Runs the epochs ``e_lo .. e_hi - 1`` (of all E epochs; the output arrays are those of the whole
    recording, indexed by epoch and by sample): ``q_init`` (4,), ``b_init`` (3,), ``P_init`` (6, 6)
    are the state after epoch ``e_lo - 1`` (the initial state when ``e_lo`` = 0) and are overwritten
    with the state after epoch ``e_hi - 1``, so consecutive calls continue the run exactly (the
    caller hands copies). Calls over ``0 .. E`` in pieces write the same values as one call.

    Per sample (N): ``q_out`` (N, 4) the nominal quaternion (the filtered one at epoch samples),
    ``b_out`` (N, 3) the bias used, ``flags_out`` (N,) int8 (bits :data:`BIT_ACC_UNUSED`,
    :data:`BIT_MAG_DISTURBED`, :data:`BIT_MAG_USED`), ``diag_out`` (N, 4) acc innovation x, y (rad),
    mag innovation, dip deviation (rad);
    ``b_out`` and ``diag_out`` are not written when ``b_out`` has no rows.
    Per epoch (E): ``qe_out`` (E, 4), ``be_out`` (E, 3) filtered state, ``P_out`` (E, 21) filtered
    covariance, upper triangle row by row (:data:`TRIU`), ``x_out`` (E, 6) the injected error state,
    ``g_out`` (E, 9) the block's ``ΣR dt`` row-major; for the backward pass the scalar updates:
    ``gain`` (E, 6, 6) gain column of slot j (acc → 0, 1 observing x[0], x[1]; mag → 2 observing
    ``h·δθ`` with ``h = (hvec[e, 0], hvec[e, 1], 1)``; zero rate → 3, 4, 5 observing x[3..5]),
    ``innov`` (E, 6), ``sinv`` (E, 6) the inverse innovation variance, 0 where there was no update
    (the caller zeroes ``sinv`` and ``hvec``).
    """
    n = gyr.shape[0]
    qw, qx, qy, qz = q_init[0], q_init[1], q_init[2], q_init[3]
    b = np.empty(3)
    for i in range(3):
        b[i] = b_init[i]
    P = np.empty((6, 6))
    Pp = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            P[i, j] = P_init[i, j]
    R = np.empty((3, 3))
    G = np.empty((3, 3))
    GD = np.empty((3, 3))
    x = np.zeros(6)
    ph = np.empty(6)
    PH = np.empty((3, 6))
    inv_norm_tol = 1.0 / prm[P_MAG_NORM_TOL]
    inv_dip_tol = 1.0 / prm[P_MAG_DIP_TOL]
    coupling = prm[P_MAG_TILT_COUPLING]
    q_angle = prm[P_Q_ANGLE]
    q_rate = prm[P_Q_ANGLE_RATE]
    q_bias = prm[P_Q_BIAS]
    write_bd = b_out.shape[0] > 0  # per-sample bias and diagnostics wanted
    k = 0 if e_lo == 0 else min((e_lo - 1) * m_ep, n - 1) + 1  # next sample
    for e in range(e_lo, e_hi):
        k_end = min(e * m_ep, n - 1)
        for i in range(3):
            for j in range(3):
                G[i, j] = 0.0
        qa = 0.0
        qb = 0.0
        wa = 0.0
        za0 = 0.0
        za1 = 0.0
        wm = 0.0
        zm = 0.0
        zh0 = 0.0
        zh1 = 0.0
        nu_ref = 0.0
        nr = 0.0
        zr0 = 0.0
        zr1 = 0.0
        zr2 = 0.0
        while k <= k_end:
            if k > 0:
                wx = gyr[k, 0] - b[0]
                wy = gyr[k, 1] - b[1]
                wz = gyr[k, 2] - b[2]
                h = dt[k]
                e0, e1, e2, e3 = _quat_exp(wx * h, wy * h, wz * h)
                qw, qx, qy, qz = _quat_mul(qw, qx, qy, qz, e0, e1, e2, e3)
                nq = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
                qw, qx, qy, qz = qw * nq, qx * nq, qy * nq, qz * nq
                _rotmat(qw, qx, qy, qz, R)
                for i in range(3):
                    for j in range(3):
                        G[i, j] += R[i, j] * h
                qa += (q_angle + q_rate * (wx * wx + wy * wy + wz * wz)) * h
                qb += q_bias * h
            else:
                _rotmat(qw, qx, qy, qz, R)
            fl = 0
            # accelerometer: earth-frame direction of the specific force vs up
            ra = acc_var[k]
            ax, ay, az = acc[k, 0], acc[k, 1], acc[k, 2]
            an = math.sqrt(ax * ax + ay * ay + az * az)
            if ra < math.inf and an > 0.0:
                gx = (R[0, 0] * ax + R[0, 1] * ay + R[0, 2] * az) / an
                gy = (R[1, 0] * ax + R[1, 1] * ay + R[1, 2] * az) / an
                # R a/|a| ≈ e_z + e_z × δθ = (-δθy, δθx, 1)
                d0 = gy
                d1 = -gx
                ia = 1.0 / ra
                wa += ia
                za0 += d0 * ia
                za1 += d1 * ia
            else:
                fl |= BIT_ACC_UNUSED
                d0 = math.nan
                d1 = math.nan
            # magnetometer heading: horizontal earth-frame field should point north (+y)
            mx, my, mz = mag[k, 0], mag[k, 1], mag[k, 2]
            d2 = math.nan
            d3 = math.nan
            if coupling >= 0.0 and not (math.isnan(mx) or math.isnan(my) or math.isnan(mz)):
                ex = R[0, 0] * mx + R[0, 1] * my + R[0, 2] * mz
                ey = R[1, 0] * mx + R[1, 1] * my + R[1, 2] * mz
                ez = R[2, 0] * mx + R[2, 1] * my + R[2, 2] * mz
                hn = math.sqrt(ex * ex + ey * ey)
                mn = math.sqrt(hn * hn + ez * ez)
                dip = math.atan2(-ez, hn)
                dn = (mn - prm[P_MAG_NORM_REF]) * inv_norm_tol
                dd = (dip - prm[P_MAG_DIP_REF]) * inv_dip_tol
                d3 = dip - prm[P_MAG_DIP_REF]
                if dn * dn > 1.0 or dd * dd > 1.0 or hn < prm[P_MAG_MIN_H]:
                    fl |= BIT_MAG_DISTURBED
                else:
                    nu = math.atan2(ex, ey)
                    d2 = nu
                    # soft down-weighting as the field approaches the tolerance
                    ih2 = 1.0 / (hn * hn)
                    im = 1.0 / (prm[P_MAG_VAR] * ih2 * (1.0 + 3.0 * (dn * dn + dd * dd)))
                    # ∂ν/∂δθ = (-ez ex/h², -ez ey/h², 1): a tilt error leaks the vertical field
                    # into the horizontal one (see the epoch update below)
                    c = -ez * ih2
                    if wm == 0.0:
                        nu_ref = nu
                    else:  # average the angles unwrapped around the block's first one
                        nu = nu_ref + _wrap(nu - nu_ref)
                    wm += im
                    zm += nu * im
                    zh0 += c * ex * im
                    zh1 += c * ey * im
                    fl |= BIT_MAG_USED
            if rest[k]:
                nr += 1.0
                zr0 += gyr[k, 0] - b[0]
                zr1 += gyr[k, 1] - b[1]
                zr2 += gyr[k, 2] - b[2]
            _put4(q_out, k, qw, qx, qy, qz)
            if write_bd:
                for i in range(3):
                    b_out[k, i] = b[i]
                diag_out[k, 0] = d0
                diag_out[k, 1] = d1
                diag_out[k, 2] = d2
                diag_out[k, 3] = d3
            flags_out[k] = fl
            k += 1
        # ---- epoch e: prediction over the block, then the updates with the summed information
        if e > 0:
            _predict_block(P, G, qa, qb, Pp, GD)
            P, Pp = Pp, P
        for i in range(6):
            x[i] = 0.0
        if wa > 0.0:
            iw = 1.0 / wa
            _multi_update(P, x, 0, 2, za0 * iw, za1 * iw, 0.0, iw, PH, gain, e, 0, innov, sinv)
        if wm > 0.0:
            iw = 1.0 / wm
            h0 = zh0 * iw
            h1 = zh1 * iw
            rm = iw
            if coupling <= 0.0:
                # heading only: the tilt part of the Jacobian enters as measurement variance
                # hₜᵀ P_tt hₜ (a disturbed field cannot tilt the inclination)
                rm += h0 * h0 * P[0, 0] + 2.0 * h0 * h1 * P[0, 1] + h1 * h1 * P[1, 1]
                h0 = 0.0
                h1 = 0.0
            _heading_update(P, x, h0, h1, zm * iw, rm, ph, gain, e, innov, sinv)
            hvec[e, 0] = h0
            hvec[e, 1] = h1
        if nr > 0.0:
            inr = 1.0 / nr
            _multi_update(
                P, x, 3, 3, zr0 * inr, zr1 * inr, zr2 * inr, prm[P_ZR_VAR] * inr, PH, gain, e, 3, innov, sinv
            )
        # inject the error state into the nominal state
        e0, e1, e2, e3 = _quat_exp(x[0], x[1], x[2])
        qw, qx, qy, qz = _quat_mul(e0, e1, e2, e3, qw, qx, qy, qz)
        nq = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw * nq, qx * nq, qy * nq, qz * nq
        for i in range(3):
            b[i] += x[3 + i]
        _put4(q_out, k_end, qw, qx, qy, qz)
        _put4(qe_out, e, qw, qx, qy, qz)
        if write_bd:
            for i in range(3):
                b_out[k_end, i] = b[i]
        for i in range(3):
            be_out[e, i] = b[i]
        for i in range(6):
            x_out[e, i] = x[i]
        for i in range(3):
            for j in range(3):
                g_out[e, 3 * i + j] = G[i, j]
        t = 0
        for i in range(6):
            for j in range(i, 6):
                P_out[e, t] = P[i, j]
                t += 1
    # the state after the last epoch of this call, for the next one
    q_init[0], q_init[1], q_init[2], q_init[3] = qw, qx, qy, qz
    for i in range(3):
        b_init[i] = b[i]
    for i in range(6):
        for j in range(6):
            P_init[i, j] = P[i, j]


@njit(cache=True, fastmath=_FM, inline="always")
def _predict_block(P, G, qa, qb, out, GD):
    """out = F P Fᵀ + Q with F = [[I, -G], [0, I]] (6×6), Q = diag(qa I, qb I); GD 3×3 scratch."""
    # A' = A - G Bᵀ - B Gᵀ + G D Gᵀ + Qa ; B' = B - G D ; D' = D + Qb
    for i in range(3):
        for j in range(3):
            s = 0.0
            for m in range(3):
                s += G[i, m] * P[3 + m, 3 + j]
            GD[i, j] = s
    for i in range(3):
        for j in range(3):
            out[i, 3 + j] = P[i, 3 + j] - GD[i, j]
    for i in range(3):
        for j in range(i, 3):
            s = P[i, j]
            for m in range(3):
                s -= G[i, m] * P[j, 3 + m] + P[i, 3 + m] * G[j, m] - GD[i, m] * G[j, m]
            out[i, j] = s
            out[j, i] = s
    for i in range(3):
        out[i, i] += qa
        for j in range(3):
            out[3 + i, 3 + j] = P[3 + i, 3 + j]
            out[3 + j, i] = out[i, 3 + j]
        out[3 + i, 3 + i] += qb


@njit(cache=True, fastmath=_FM, inline="always")
def _adjoint_heading(lam, Lam, gain, k, y, si, h0, h1, v):
    """Adjoint step through the heading update (slot 2, h = (h0, h1, 1)).

    ``λ ← (I - K hᵀ)ᵀ λ - h y/s``, ``Λ ← (I - K hᵀ)ᵀ Λ (I - K hᵀ) + h hᵀ/s``.
    """
    kl = 0.0
    for m in range(6):
        kl += gain[k, 2, m] * lam[m]
    a = kl + y * si
    lam[0] -= h0 * a
    lam[1] -= h1 * a
    lam[2] -= a
    c = 0.0
    for i in range(6):
        s = 0.0
        for m in range(6):
            s += Lam[i, m] * gain[k, 2, m]
        v[i] = s
        c += gain[k, 2, i] * s
    c += si
    hh0, hh1, hh2 = h0, h1, 1.0
    for i in range(6):
        # Λ - h vᵀ - v hᵀ (h has entries 0..2 only)
        Lam[0, i] -= hh0 * v[i]
        Lam[1, i] -= hh1 * v[i]
        Lam[2, i] -= hh2 * v[i]
    for i in range(6):
        Lam[i, 0] -= v[i] * hh0
        Lam[i, 1] -= v[i] * hh1
        Lam[i, 2] -= v[i] * hh2
    Lam[0, 0] += c * hh0 * hh0
    Lam[0, 1] += c * hh0 * hh1
    Lam[0, 2] += c * hh0 * hh2
    Lam[1, 0] += c * hh1 * hh0
    Lam[1, 1] += c * hh1 * hh1
    Lam[1, 2] += c * hh1 * hh2
    Lam[2, 0] += c * hh2 * hh0
    Lam[2, 1] += c * hh2 * hh1
    Lam[2, 2] += c * hh2 * hh2


@njit(cache=True, fastmath=_FM, inline="always")
def _adjoint_scalar(lam, Lam, gain, k, j, idx, y, si, v):
    """Adjoint step through the scalar update of ``x[idx]`` recorded in ``gain[k, j]`` (y the
    innovation, si = 1/s): ``λ ← (I - K eᵀ)ᵀ λ - e y/s``, ``Λ ← (I - K eᵀ)ᵀ Λ (I - K eᵀ) + e eᵀ/s``.
    """
    kl = 0.0
    for m in range(6):
        kl += gain[k, j, m] * lam[m]
    lam[idx] -= kl + y * si
    c = 0.0
    for i in range(6):
        s = 0.0
        for m in range(6):
            s += Lam[i, m] * gain[k, j, m]
        v[i] = s
        c += gain[k, j, i] * s
    for i in range(6):
        Lam[idx, i] -= v[i]
        Lam[i, idx] -= v[i]
    Lam[idx, idx] += c + si


@njit(cache=True, fastmath=_FM, inline="always")
def _fill_block(k0, k1, q_nom, c_s0, c_s1, c_s2, bs_prev, c_e0, c_e1, c_e2, bs_next, q_s, b_s):
    """Per-sample smoothed output of the samples ``k0 + 1 .. k1 - 1`` between two epochs.

    ``q_nom`` (N, 4) the forward pass's nominal quaternions (may be ``q_s`` itself: sample k is read
    before it is written); the smoothed correction relative to them is interpolated linearly between
    ``c_s`` (relative to the filtered state at k0) and ``c_e`` (relative to the nominal at k1); the
    bias likewise between the smoothed epoch values (not written when ``b_s`` has no rows).
    """
    write_b = b_s.shape[0] > 0
    span = 1.0 / (k1 - k0)
    for k in range(k0 + 1, k1):
        a = (k - k0) * span
        a1 = 1.0 - a
        c0, c1, c2, c3 = _quat_exp(a1 * c_s0 + a * c_e0, a1 * c_s1 + a * c_e1, a1 * c_s2 + a * c_e2)
        rw, rx, ry, rz = _quat_mul(c0, c1, c2, c3, q_nom[k, 0], q_nom[k, 1], q_nom[k, 2], q_nom[k, 3])
        nr = 1.0 / math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
        if rw < 0.0:
            nr = -nr
        _put4(q_s, k, rw * nr, rx * nr, ry * nr, rz * nr)
        if write_b:
            for i in range(3):
                b_s[k, i] = a1 * bs_prev[i] + a * bs_next[i]


@njit(cache=True, nogil=True, fastmath=_FM)
def backward_kernel(
    m_ep,
    e_lo,
    e_hi,
    q_nom,
    qe,
    be,
    P_f,
    x_inj,
    g_ep,
    gain,
    innov,
    sinv,
    hvec,
    q_s,
    b_s,
    cov_ep,
    lam,
    Lam,
    carry,
):
    """Smoother pass over the epochs from the last back to the first (modified Bryson–Frazier form
    of RTS), then the per-sample output of every block.

    Runs the adjoint (information) recursion ``λ, Λ`` over the stored scalar updates instead of
    inverting ``P_{e+1|e}``; for a linear(ised) model it gives the RTS estimates exactly:
    ``x_{e|N} = x_{e|e} - P_{e|e} λ_e``, ``P_{e|N} = P_{e|e} - P_{e|e} Λ_e P_{e|e}``, where the
    filtered error state ``x_{e|e}`` is zero after injection. The stored arrays are those of
    :func:`forward_kernel`. Writes per sample the smoothed quaternion ``q_s`` (N, 4) and bias ``b_s``
    (N, 3; skipped when it has no rows), per epoch the attitude block of the smoothed covariance
    ``cov_ep`` (E, 9), earth frame, rad² (between epochs: see :func:`_fill_block` and
    :func:`finish_kernel`), from the forward pass's per-sample nominal
    quaternions ``q_nom`` (N, 4) (``q_s`` may be that array: each sample is read before it is written).

    Runs the epochs ``e_hi - 1`` down to ``e_lo`` (the arrays are those of the whole recording): the
    adjoint ``lam`` (6,), ``Lam`` (6, 6) and ``carry`` (6,) (the next epoch's correction relative to
    its nominal and its smoothed bias) hold on entry what epoch ``e_hi`` left (zeros when ``e_hi`` =
    E) and on return what epoch ``e_lo`` leaves, so calls over the epochs in pieces from the last
    to the first write the same values as one call.
    """
    n_ep = qe.shape[0]
    n = q_nom.shape[0]
    P = np.empty((6, 6))
    v = np.empty(6)
    d = np.empty(6)
    PL = np.empty((3, 6))
    T = np.empty((3, 3))
    G = np.empty((3, 3))
    bs_next = np.empty(3)
    for i in range(3):
        bs_next[i] = carry[3 + i]
    bs_cur = np.empty(3)
    write_b = b_s.shape[0] > 0
    # correction of the next epoch relative to its nominal (before injection)
    ce0, ce1, ce2 = carry[0], carry[1], carry[2]
    for e in range(e_hi - 1, e_lo - 1, -1):
        t = 0
        for i in range(6):
            for j in range(i, 6):
                v0 = P_f[e, t]
                P[i, j] = v0
                P[j, i] = v0
                t += 1
        # smoothed error relative to the filtered nominal state: d = -P λ
        for i in range(6):
            s = 0.0
            for m in range(6):
                s -= P[i, m] * lam[m]
            d[i] = s
        c0, c1, c2, c3 = _quat_exp(d[0], d[1], d[2])
        rw, rx, ry, rz = _quat_mul(c0, c1, c2, c3, qe[e, 0], qe[e, 1], qe[e, 2], qe[e, 3])
        nq = 1.0 / math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
        if rw < 0.0:
            nq = -nq
        ke = min(e * m_ep, n - 1)
        _put4(q_s, ke, rw * nq, rx * nq, ry * nq, rz * nq)
        for i in range(3):
            bs_cur[i] = be[e, i] + d[3 + i]
        # attitude block of P - P Λ P
        for i in range(3):
            for j in range(6):
                s = 0.0
                for m in range(6):
                    s += P[i, m] * Lam[m, j]
                PL[i, j] = s
        for i in range(3):
            for j in range(i, 3):
                s = P[i, j]
                for m in range(6):
                    s -= PL[i, m] * P[m, j]
                T[i, j] = s
                T[j, i] = s
        for i in range(3):
            for j in range(3):
                cov_ep[e, 3 * i + j] = T[i, j]
        # the samples between this epoch and the next one
        if e < n_ep - 1:
            _fill_block(
                ke, min(ke + m_ep, n - 1), q_nom, d[0], d[1], d[2], bs_cur, ce0, ce1, ce2, bs_next, q_s, b_s
            )
        for i in range(3):
            if write_b:
                b_s[ke, i] = bs_cur[i]
            bs_next[i] = bs_cur[i]
        # this epoch's correction relative to its nominal before the update: exp(d) ⊗ exp(x_inj)
        c0, c1, c2, c3 = _quat_exp(d[0], d[1], d[2])
        f0, f1, f2, f3 = _quat_exp(x_inj[e, 0], x_inj[e, 1], x_inj[e, 2])
        rw, rx, ry, rz = _quat_mul(c0, c1, c2, c3, f0, f1, f2, f3)
        ce0, ce1, ce2 = _quat_log(rw, rx, ry, rz)
        # back through the scalar updates of epoch e, last first (zero rate, heading, acc)
        for jj in range(5, 2, -1):
            si = sinv[e, jj]
            if si != 0.0:
                _adjoint_scalar(lam, Lam, gain, e, jj, jj, innov[e, jj], si, v)
        si = sinv[e, 2]
        if si != 0.0:
            _adjoint_heading(lam, Lam, gain, e, innov[e, 2], si, hvec[e, 0], hvec[e, 1], v)
        for jj in range(1, -1, -1):
            si = sinv[e, jj]
            if si != 0.0:
                _adjoint_scalar(lam, Lam, gain, e, jj, jj, innov[e, jj], si, v)
        if e == 0:
            break
        # back through the block's transition: λ ← Fᵀ λ, Λ ← Fᵀ Λ F, F = [[I, -G], [0, I]]
        for i in range(3):
            for j in range(3):
                G[i, j] = g_ep[e, 3 * i + j]
        for i in range(3):
            s = 0.0
            for m in range(3):
                s += G[m, i] * lam[m]
            lam[3 + i] -= s
        # Λθb ← Λθb - Λθθ G ; Λbb ← Λbb - Gᵀ Λθb(old) - Λbθ(old) G + Gᵀ Λθθ G
        for i in range(3):  # PL[:, :3] = Λθθ G, PL[:, 3:] = Λθb_old
            for j in range(3):
                s = 0.0
                for m in range(3):
                    s += Lam[i, m] * G[m, j]
                PL[i, j] = s
                PL[i, 3 + j] = Lam[i, 3 + j]
        for i in range(3):
            for j in range(i, 3):
                s = Lam[3 + i, 3 + j]
                for m in range(3):
                    s += -G[m, i] * PL[m, 3 + j] - PL[m, 3 + i] * G[m, j] + G[m, i] * PL[m, j]
                Lam[3 + i, 3 + j] = s
                Lam[3 + j, 3 + i] = s
        for i in range(3):
            for j in range(3):
                Lam[i, 3 + j] = PL[i, 3 + j] - PL[i, j]
                Lam[3 + j, i] = Lam[i, 3 + j]
    carry[0], carry[1], carry[2] = ce0, ce1, ce2
    for i in range(3):
        carry[3 + i] = bs_next[i]


@njit(cache=True, nogil=True, fastmath=_FM)
def finish_kernel(
    q_h, cov_he, q_t, cov_te, compose, m_ep, k_first, n_all, unit, scale, q_out, cov_out, eul_out, sig_out
):
    """Compose heading and tilt, then Euler angles and their 1σ (the numpy version is
    :func:`omotion.fusion.smoother.compose_heading_tilt` / ``euler_sigma_deg``, tested equal).

    ``q_h``, ``q_t`` (N, 4) the samples ``k_first .. k_first + N - 1`` of a recording of ``n_all``
    samples; ``cov_he``, ``cov_te`` (E, 9) rad² per epoch of ``m_ep`` samples (every epoch of the
    recording), interpolated linearly to each sample. With ``compose`` False only ``q_t``/``cov_te``
    are used. Writes ``q_out`` (N, 4) (w ≥ 0), ``cov_out`` (N, 9) rad² × ``scale``², ``eul_out``
    (N, 3) rad × ``unit``, ``sig_out`` (N, 3) rad × ``unit`` × ``scale`` (``unit`` = 180/π gives
    degrees; ``scale`` the uncertainty calibration factor).
    """
    s2 = scale * scale
    us = unit * scale
    n = q_t.shape[0]
    sd = np.empty(3)
    sh = np.empty(3)
    ch = np.empty(9)
    ct9 = np.empty(9)
    for k in range(n):
        # epoch covariances → this sample: between the epochs e0 = k // m and e0 + 1
        kg = k_first + k
        e0 = kg // m_ep
        k0 = e0 * m_ep
        if k0 == kg or e0 + 1 >= cov_te.shape[0]:
            a = 0.0
            e1 = e0
        else:
            e1 = e0 + 1
            a = (kg - k0) / (min(e1 * m_ep, n_all - 1) - k0)
        a1 = 1.0 - a
        for i in range(9):
            ct9[i] = a1 * cov_te[e0, i] + a * cov_te[e1, i]
            ch[i] = a1 * cov_he[e0, i] + a * cov_he[e1, i]
        tw, tx, ty, tz = q_t[k, 0], q_t[k, 1], q_t[k, 2], q_t[k, 3]
        if compose:
            # d = q_h ⊗ q_t⁻¹, its rotation about up φ = 2 atan2(d_z, d_w)
            dw, dx, dy, dz = _quat_mul(q_h[k, 0], q_h[k, 1], q_h[k, 2], q_h[k, 3], tw, -tx, -ty, -tz)
            # (cos, sin) of the half angle atan2(dz, dw), without the trigonometric calls
            rr = math.sqrt(dw * dw + dz * dz)
            if rr > 0.0:
                cw, cz = dw / rr, dz / rr
            else:
                cw, cz = 1.0, 0.0
            w, x, y, z = _quat_mul(cw, 0.0, 0.0, cz, tw, tx, ty, tz)
            for i in range(3):
                sh[i] = math.sqrt(max(ch[4 * i], 1e-300))
                sd[i] = math.sqrt(max(ct9[4 * i], 1e-300))
            sd[2] = sh[2]
            for i in range(3):
                for j in range(3):
                    cov_out[k, 3 * i + j] = ch[3 * i + j] / (sh[i] * sh[j]) * sd[i] * sd[j]
        else:
            w, x, y, z = tw, tx, ty, tz
            for i in range(9):
                cov_out[k, i] = ct9[i]
        nq = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        if w < 0.0:
            nq = -nq
        w, x, y, z = w * nq, x * nq, y * nq, z * nq
        q_out[k, 0] = w
        q_out[k, 1] = x
        q_out[k, 2] = y
        q_out[k, 3] = z
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        sp = 2.0 * (w * y - z * x)
        sp = min(1.0, max(-1.0, sp))
        pitch = math.asin(sp)
        yy = 2.0 * (w * z + x * y)
        yx = 1.0 - 2.0 * (y * y + z * z)
        yaw = math.atan2(yy, yx)
        eul_out[k, 0] = roll * unit
        eul_out[k, 1] = pitch * unit
        eul_out[k, 2] = yaw * unit
        c00, c01, c02 = cov_out[k, 0], cov_out[k, 1], cov_out[k, 2]
        c11, c12, c22 = cov_out[k, 4], cov_out[k, 5], cov_out[k, 8]
        for i in range(9):
            cov_out[k, i] *= s2
        # cos/sin of yaw and cos of pitch from the same quaternion terms (no trigonometric calls)
        ry = math.sqrt(yy * yy + yx * yx)
        if ry > 0.0:
            cps, sps = yx / ry, yy / ry
        else:
            cps, sps = math.cos(yaw), math.sin(yaw)
        ct = math.sqrt(max(0.0, 1.0 - sp * sp))
        horiz = cps * cps * c00 + 2.0 * cps * sps * c01 + sps * sps * c11
        v1 = sps * sps * c00 - 2.0 * sps * cps * c01 + cps * cps * c11
        if abs(ct) > 1e-12:
            inv = 1.0 / ct
            tt = sp * inv
            v0 = horiz * inv * inv
            v2 = tt * tt * horiz + 2.0 * tt * (cps * c02 + sps * c12) + c22
        else:
            v0 = math.inf
            v2 = math.inf
        sig_out[k, 0] = math.sqrt(max(v0, 0.0)) * us
        sig_out[k, 1] = math.sqrt(max(v1, 0.0)) * us
        sig_out[k, 2] = math.sqrt(max(v2, 0.0)) * us


@njit(cache=True, nogil=True)
def rest_kernel(gyr, acc, half, gyr_std_max, gyr_mean_max, acc_std_max, out):
    """Rest flags (N,) from centred windows ``[k-half, k+half]`` (clipped at the ends): norm of the
    per-axis gyro std < ``gyr_std_max``, norm of the mean gyro < ``gyr_mean_max``, norm of the
    per-axis acc std < ``acc_std_max``. Running sums on values shifted by the first sample (for
    precision); the numpy version is :func:`omotion.fusion.smoother.detect_rest_numpy`.
    """
    n = gyr.shape[0]
    s1 = np.zeros(6)
    s2 = np.zeros(6)
    x0 = np.empty(6)
    for i in range(3):
        x0[i] = gyr[0, i]
        x0[3 + i] = acc[0, i]
    lo = 0
    hi = 0  # window is [lo, hi)
    for k in range(n):
        want_lo = max(0, k - half)
        want_hi = min(n, k + half + 1)
        while hi < want_hi:
            for i in range(3):
                g = gyr[hi, i] - x0[i]
                a = acc[hi, i] - x0[3 + i]
                s1[i] += g
                s2[i] += g * g
                s1[3 + i] += a
                s2[3 + i] += a * a
            hi += 1
        while lo < want_lo:
            for i in range(3):
                g = gyr[lo, i] - x0[i]
                a = acc[lo, i] - x0[3 + i]
                s1[i] -= g
                s2[i] -= g * g
                s1[3 + i] -= a
                s2[3 + i] -= a * a
            lo += 1
        cnt = hi - lo
        gv = 0.0
        av = 0.0
        gm = 0.0
        for i in range(3):
            m = s1[i] / cnt
            gv += max(s2[i] / cnt - m * m, 0.0)
            gm += (m + x0[i]) ** 2
            ma = s1[3 + i] / cnt
            av += max(s2[3 + i] / cnt - ma * ma, 0.0)
        out[k] = (
            gv < gyr_std_max * gyr_std_max
            and gm < gyr_mean_max * gyr_mean_max
            and av < acc_std_max * acc_std_max
        )


@njit(cache=True, nogil=True, fastmath=_FM)
def acc_smooth_kernel(gyr, acc, dt, bias, use, half, out, weight):
    """Gyro-compensated centred moving mean of the specific force.

    The gyro (minus ``bias`` (3,)) is integrated to relative orientations ``q_k`` (from sample 0);
    every acc sample is rotated into that common frame, averaged over ``[k-half, k+half]`` (only
    samples with ``use[k]``), and rotated back to the sensor frame of sample k: linear
    accelerations average out (velocity stays bounded) while gravity, fixed in that frame,
    stays. Writes ``out`` (N, 3) m/s² and ``weight`` (N,) the number of samples averaged (not
    written when ``weight`` has no rows). The numpy version is
    ``omotion.fusion.smoother.smooth_acc_numpy``.

    The orientations and rotated samples are integrated as the window's leading edge reaches them
    and kept only while the window holds them (rings of ``2·half + 3`` rows: bounded memory,
    issue 15 item 1); the same operations in the same order as keeping them for every sample
    (tests: bit for bit against that form).
    """
    n = gyr.shape[0]
    ring = min(n, 2 * half + 3) if n > 0 else 1
    qs = np.empty((ring, 4))
    ag = np.empty((ring, 3))
    qw, qx, qy, qz = 1.0, 0.0, 0.0, 0.0
    R = np.empty((3, 3))
    write_w = weight.shape[0] > 0
    s = np.zeros(3)
    cnt = 0.0
    lo = 0
    hi = 0
    for k in range(n):
        want_lo = max(0, k - half)
        want_hi = min(n, k + half + 1)
        while hi < want_hi:
            # the window's new sample: its relative orientation and its acc in the common frame
            if hi > 0:
                h = dt[hi]
                e0, e1, e2, e3 = _quat_exp(
                    (gyr[hi, 0] - bias[0]) * h, (gyr[hi, 1] - bias[1]) * h, (gyr[hi, 2] - bias[2]) * h
                )
                qw, qx, qy, qz = _quat_mul(qw, qx, qy, qz, e0, e1, e2, e3)
                nq = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
                qw, qx, qy, qz = qw * nq, qx * nq, qy * nq, qz * nq
            r = hi % ring
            qs[r, 0], qs[r, 1], qs[r, 2], qs[r, 3] = qw, qx, qy, qz
            _rotmat(qw, qx, qy, qz, R)
            for i in range(3):
                ag[r, i] = R[i, 0] * acc[hi, 0] + R[i, 1] * acc[hi, 1] + R[i, 2] * acc[hi, 2]
            if use[hi]:
                for i in range(3):
                    s[i] += ag[r, i]
                cnt += 1.0
            hi += 1
        while lo < want_lo:
            if use[lo]:
                r = lo % ring
                for i in range(3):
                    s[i] -= ag[r, i]
                cnt -= 1.0
            lo += 1
        if write_w:
            weight[k] = cnt
        if cnt < 0.5:
            for i in range(3):
                out[k, i] = math.nan
            continue
        r = k % ring
        _rotmat(qs[r, 0], qs[r, 1], qs[r, 2], qs[r, 3], R)
        m0, m1, m2 = s[0] / cnt, s[1] / cnt, s[2] / cnt
        for i in range(3):  # Rᵀ m
            out[k, i] = R[0, i] * m0 + R[1, i] * m1 + R[2, i] * m2


@njit(cache=True, nogil=True)
def acc_var_kernel(
    acc,
    gyr,
    rest,
    raw_reject,
    use_raw_reject,
    g,
    wl,
    noise2,
    motion2,
    lever,
    colour,
    dev_scale,
    reject,
    acc_out,
    var_out,
    rejected_out,
    cs,
):
    """Acc-direction variance per sample, one fused pass (no fast-math: inf/NaN are meaningful).

    ``acc`` (N, 3) the acc measurement (NaN rows possible); ``gyr`` (N, 3) rad/s; ``rest``,
    ``raw_reject`` (N,) bool; ``g`` gravity, m/s²; ``wl`` the level window, samples. Writes
    ``acc_out`` (N, 3) (NaN → 0; may be ``acc`` itself), ``var_out`` (N,) rad² (inf = not used),
    ``rejected_out`` (N,) the flag ``raw_reject | skip``; ``cs`` (N + 1,) scratch for the
    running sum of ``(|a| - g)²``. Same arithmetic as the numpy version in
    :func:`omotion.fusion.smoother.preparation._acc_var_numpy` (the centred moving mean from a
    cumulative sum).
    """
    n = acc.shape[0]
    cs[0] = 0.0
    for k in range(n):
        an = math.sqrt(acc[k, 0] * acc[k, 0] + acc[k, 1] * acc[k, 1] + acc[k, 2] * acc[k, 2])
        d = an - g
        cs[k + 1] = cs[k] + d * d
    half = wl // 2
    g2 = g * g
    for k in range(n):
        a0, a1, a2 = acc[k, 0], acc[k, 1], acc[k, 2]
        an = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        dev = an - g
        lo = max(0, k - half)
        hi = min(n, k + half + 1)
        if rest[k]:
            v = noise2
        else:
            w2 = gyr[k, 0] * gyr[k, 0] + gyr[k, 1] * gyr[k, 1] + gyr[k, 2] * gyr[k, 2]
            lw = lever * w2
            lin2 = motion2 + lw * lw + (cs[hi] - cs[lo]) / (hi - lo)
            r = dev / dev_scale
            v = (noise2 + lin2 * colour) * (1.0 + r * r)
        v = v / g2
        skip = abs(dev) > reject
        if use_raw_reject and raw_reject[k]:
            skip = True
        if skip or not math.isfinite(v):
            v = math.inf
        var_out[k] = v
        rejected_out[k] = raw_reject[k] or skip
        acc_out[k, 0] = a0 if math.isfinite(a0) else 0.0
        acc_out[k, 1] = a1 if math.isfinite(a1) else 0.0
        acc_out[k, 2] = a2 if math.isfinite(a2) else 0.0


@njit(cache=True, nogil=True)
def mag_ref_kernel(acc, mag, norm_out, dip_out, valid_out):
    """Field norm (µT), dip (degrees, from acc and mag) and validity per sample, one pass.

    ``valid_out`` is True where both norms are finite and positive; ``dip_out`` is only meaningful
    there. Same arithmetic as the numpy lines in :func:`omotion.fusion.smoother.preparation._mag_ref_numpy`.
    """
    n = acc.shape[0]
    for k in range(n):
        a0, a1, a2 = acc[k, 0], acc[k, 1], acc[k, 2]
        m0, m1, m2 = mag[k, 0], mag[k, 1], mag[k, 2]
        an = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        mn = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        norm_out[k] = mn
        ok = math.isfinite(mn) and mn > 0.0 and math.isfinite(an) and an > 0.0
        valid_out[k] = ok
        if ok:
            c = -(a0 * m0 + a1 * m1 + a2 * m2) / (an * mn)
            c = min(1.0, max(-1.0, c))
            dip_out[k] = math.degrees(math.asin(c))
        else:
            dip_out[k] = math.nan
