"""The numba kernels of the paper's method (see :mod:`omotion.fusion.paper` for the equations).

The fast path's three stages (:func:`_stage1_kernel`: noise filtering, eq. 5 and the norm gates;
:func:`_angle_kernel`: the three angle filters; :func:`_output_chunk_kernel`: quaternion, canonical
Euler, σ, earth covariance, body bias), the per-sample helpers they share with the filterpy
reference (:func:`choose_representation`, :func:`euler_rates`, :func:`process_noise`,
:func:`innovation_gate`, :func:`measurement_masks`, :func:`noise_scale`, :func:`fast_atan2`) and the
reference's own vectorised steps (:func:`_measure_kernel`, :func:`_output_kernel`). Plain arrays in,
plain arrays out: no record types, no Python objects.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def _wrap(a):
    # [-π, π); floor form (numba's float % follows Python semantics and is slower)
    return a - 2.0 * np.pi * np.floor((a + np.pi) / (2.0 * np.pi))


@nb.njit(cache=True)
def choose_representation(roll_m, pitch_m, yaw_m, roll_p, pitch_p, yaw_p):
    """Measured angles in the representation of the prediction, unwrapped against it.

    ``(φ, θ, ψ)`` and ``(φ+π, π−θ, ψ+π)`` are one orientation. The measurement (pitch in
    [−π/2, π/2]) is put in the second form when the predicted pitch is beyond ±90° (cos θ̂ < 0):
    the choice follows the gyro-driven prediction, never a (possibly disturbed) roll measurement.
    Each angle is then unwrapped to within π of its prediction. ``yaw_m`` may be NaN.
    """
    if np.cos(pitch_p) < 0.0:
        roll_m = roll_m + np.pi
        pitch_m = np.pi - pitch_m
        yaw_m = yaw_m + np.pi
    return (roll_p + _wrap(roll_m - roll_p), pitch_p + _wrap(pitch_m - pitch_p), yaw_p + _wrap(yaw_m - yaw_p))


@nb.njit(cache=True)
def euler_rates(roll, pitch, wx, wy, wz):
    """Euler-angle rates (roll', pitch', yaw') of body rates at (roll, pitch); z-y'-x''."""
    sr, cr = np.sin(roll), np.cos(roll)
    cp = np.cos(pitch)
    tp = np.sin(pitch) / cp
    return (wx + sr * tp * wy + cr * tp * wz, cr * wy - sr * wz, (sr * wy + cr * wz) / cp)


@nb.njit(cache=True)
def process_noise(dt, qa, qb, out):
    """Q (3, 3) of the paper's model in its sign convention x = [α, −ω, −b]."""
    out[:, :] = 0.0
    out[0, 0] = qa * dt * dt * dt / 3.0
    out[0, 1] = -qa * dt * dt / 2.0
    out[1, 0] = out[0, 1]
    out[1, 1] = qa * dt
    out[2, 2] = qb * dt


@nb.njit(cache=True)
def innovation_gate(y, P, dt, qa, r, gate, meta_a, recovery):
    """True to use an angle measurement with innovation ``y``; False rejects it as an outlier.

    Rejected when ``|y| > gate·sqrt(P⁻₁₁ + r)`` (P⁻ the predicted covariance, from the posterior
    ``P`` in closed form), unless measurements have been rejected for ``recovery`` seconds in a row
    (``meta_a[4]`` counts it): then the filter, which may have diverged, takes the measurement again.
    """
    p00 = P[0, 0] - 2.0 * dt * P[0, 1] + dt * dt * P[1, 1] + qa * dt * dt * dt / 3.0
    if abs(y) > gate * np.sqrt(p00 + r) and meta_a[4] < recovery:
        meta_a[4] += dt
        return False
    meta_a[4] = 0.0
    return True


@nb.njit(cache=True)
def measurement_masks(cos_p, acc_ok, yaw_ok, cos_lim):
    """(angle, rate) presence for roll, pitch, yaw given cos(predicted pitch) and the data masks."""
    sing = abs(cos_p) < cos_lim
    return (acc_ok and not sing, not sing, acc_ok, True, yaw_ok and not sing, not sing, sing)


@nb.njit(cache=True)
def noise_scale(cos_p, cos0):
    """Variance factor of the roll/yaw measurements at predicted pitch: max(1, (cos θ₀/cos θ)²)."""
    c = abs(cos_p)
    if c >= cos0:
        return 1.0
    return (cos0 / c) ** 2


# atan2 for the kernels: fdlibm's atan polynomial on |t| ≤ tan(π/8) after the reductions
# t = min/max and t → (t − 1)/(t + 1); within 1 ulp of np.arctan2 over the quadrants (tested), and
# several times faster than libm's atan2, which was a third of the fast path's time.
_AT = (
    3.33333333333329318027e-01,
    -1.99999999998764832476e-01,
    1.42857142725034663711e-01,
    -1.11111104054623557880e-01,
    9.09088713343650656196e-02,
    -7.69187620504482999495e-02,
    6.66107313738753120669e-02,
    -5.83357013379057348645e-02,
    4.97687799461593236017e-02,
    -3.65315727442169155270e-02,
    1.62858201153657823623e-02,
)
_TAN_PI_8 = 0.41421356237309503


@nb.njit(cache=True, inline="always", error_model="numpy")
def fast_atan2(y, x):
    """``atan2(y, x)`` in (−π, π] for finite y, x (0 for y = x = 0; NaN in, NaN out)."""
    ax, ay = abs(x), abs(y)
    hi = max(ax, ay)
    t = min(ax, ay) / hi if hi > 0.0 else 0.0
    big = t > _TAN_PI_8
    u = (t - 1.0) / (t + 1.0) if big else t
    z = u * u
    w = z * z
    s1 = z * (_AT[0] + w * (_AT[2] + w * (_AT[4] + w * (_AT[6] + w * (_AT[8] + w * _AT[10])))))
    s2 = w * (_AT[1] + w * (_AT[3] + w * (_AT[5] + w * (_AT[7] + w * _AT[9]))))
    a = u - u * (s1 + s2)
    if big:
        a = 0.25 * np.pi + a
    if ay > ax:
        a = 0.5 * np.pi - a
    if x < 0.0:
        a = np.pi - a
    if y < 0.0:
        a = -a
    if np.isnan(x) or np.isnan(y):
        a = np.nan
    return a


@nb.njit(cache=True, inline="always", error_model="numpy")
def _rw3_step(z0, z1, z2, x0, x1, x2, p, q2, dt, r):
    """One step of a stage-1 filter on a 3-vector (shared scalar gain): new x, p and the innovation."""
    pp_ = p + q2 * dt
    kg = pp_ / (pp_ + r)
    y0, y1, y2 = z0 - x0, z1 - x1, z2 - x2
    return x0 + kg * y0, x1 + kg * y1, x2 + kg * y2, (1.0 - kg) * pp_ * (1.0 - kg) + kg * r * kg, y0, y1, y2


@nb.njit(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})
def _stage1_kernel(
    acc,
    gyr,
    mag,
    use_mag,
    dt,
    init,
    g,
    acc_rej,
    mag_ref,
    mag_rej_pct,
    acc_r,
    acc_q2,
    gyr_r,
    gyr_q2,
    acc_x,
    acc_p,
    gyr_x,
    gyr_p,
    acc_f,
    acc_in,
    acc_pv,
    gyr_f,
    gyr_in,
    gyr_pv,
    meas,
    f_acc_rej,
    f_mag_dist,
):  # pragma: no cover - compiled
    """Stage 1 and eq. 5 of the fast path, one pass over the samples, no per-sample allocation.

    The stage-1 filters as :func:`run_reference`'s ``prefilter``; eq. 5 and the norm gates as
    :func:`_measure_kernel`, with the sines and cosines of the measured roll and pitch taken from
    the vector components instead of ``sin``/``cos``, and :func:`fast_atan2` (equal to rounding).
    Writes the filtered signals, innovations and error variances, the measured (roll, pitch, yaw)
    ``meas`` (N, 3) rad (yaw NaN without a field sample) and the flags ``acc_rejected`` and
    ``mag_disturbed``. The state arrays ``acc_x`` (3,), ``acc_p`` (1,), ``gyr_x``, ``gyr_p`` are
    updated in place.
    """
    n = dt.shape[0]
    ax0, ax1, ax2, ap = acc_x[0], acc_x[1], acc_x[2], acc_p[0]
    gx0, gx1, gx2, gp = gyr_x[0], gyr_x[1], gyr_x[2], gyr_p[0]
    for k in range(n):
        dtk = dt[k]
        # ---- stage 1: scalar random-walk filters on acc and gyr ----
        z0, z1, z2 = acc[k, 0], acc[k, 1], acc[k, 2]
        if k == 0 and init:
            ax0, ax1, ax2, ap = z0, z1, z2, acc_r
            acc_in[k, 0] = 0.0
            acc_in[k, 1] = 0.0
            acc_in[k, 2] = 0.0
        else:
            ax0, ax1, ax2, ap, y0, y1, y2 = _rw3_step(z0, z1, z2, ax0, ax1, ax2, ap, acc_q2, dtk, acc_r)
            acc_in[k, 0], acc_in[k, 1], acc_in[k, 2] = y0, y1, y2
        acc_f[k, 0], acc_f[k, 1], acc_f[k, 2] = ax0, ax1, ax2
        acc_pv[k] = ap
        w0, w1, w2 = gyr[k, 0], gyr[k, 1], gyr[k, 2]
        if k == 0 and init:
            gx0, gx1, gx2, gp = w0, w1, w2, gyr_r
            gyr_in[k, 0] = 0.0
            gyr_in[k, 1] = 0.0
            gyr_in[k, 2] = 0.0
        else:
            gx0, gx1, gx2, gp, y0, y1, y2 = _rw3_step(w0, w1, w2, gx0, gx1, gx2, gp, gyr_q2, dtk, gyr_r)
            gyr_in[k, 0], gyr_in[k, 1], gyr_in[k, 2] = y0, y1, y2
        gyr_f[k, 0], gyr_f[k, 1], gyr_f[k, 2] = gx0, gx1, gx2
        gyr_pv[k] = gp
        # ---- eq. 5 and the norm gates ----
        # roll = atan2(ay, az), sin/cos(roll) = (ay, az)/h; pitch = atan2(-ax, h), h = |(ay, az)|
        hyz = np.sqrt(ax1 * ax1 + ax2 * ax2)
        roll_m = fast_atan2(ax1, ax2)
        if hyz > 0.0:
            sr, cr = ax1 / hyz, ax2 / hyz
        else:
            sr, cr = 0.0, 1.0
        pitch_m = fast_atan2(-ax0, hyz)
        an = np.sqrt(z0**2 + z1**2 + z2**2)
        f_acc_rej[k] = not abs(an - g) <= acc_rej
        yaw_m = np.nan
        disturbed = False
        if use_mag:
            mx, my, mz = mag[k, 0], mag[k, 1], mag[k, 2]
            if np.isfinite(mx) and np.isfinite(my) and np.isfinite(mz):
                hn = np.sqrt(ax0 * ax0 + hyz * hyz)
                if hn > 0.0:
                    sp, cp = -ax0 / hn, hyz / hn
                else:
                    sp, cp = 0.0, 1.0
                yaw_m = fast_atan2(mx * cp + sp * (my * sr + mz * cr), my * cr - mz * sr)
                ok = True
                if mag_ref > 0:
                    mn = np.sqrt(mx * mx + my * my + mz * mz)
                    ok = abs(mn - mag_ref) / mag_ref * 100.0 <= mag_rej_pct
                disturbed = not ok
        f_mag_dist[k] = disturbed
        meas[k, 0], meas[k, 1], meas[k, 2] = roll_m, pitch_m, yaw_m
    acc_x[0], acc_x[1], acc_x[2], acc_p[0] = ax0, ax1, ax2, ap
    gyr_x[0], gyr_x[1], gyr_x[2], gyr_p[0] = gx0, gx1, gx2, gp


@nb.njit(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})
def _angle_kernel(
    f_acc_rej,
    f_mag_dist,
    gyr_f,
    dt,
    ra,
    rr,
    qa,
    qb,
    cos_lim,
    cos0,
    gate,
    recovery,
    init_sig,
    X,
    P,
    Kc,
    meta,
    innov,
    ang,
    var,
    rate_o,
    ebias_o,
    f_sing,
    f_rej,
):  # pragma: no cover
    """Stage 3 of the fast path: the three angle filters, one pass, no per-sample allocation.

    Per sample: predict, the representation choice and unwrapping (:func:`choose_representation`),
    the Euler rates of the filtered gyro (:func:`euler_rates`), the measurement masks, the
    innovation gate (:func:`innovation_gate`) and the update, or the cached steady-state gain.
    On entry ``innov`` (N, 3) holds the measured angles of :func:`_stage1_kernel` (rad); each row is
    read before it is overwritten with the angle innovations. Writes the angle states ``ang``
    (N, 3) rad and their variances ``var`` (N, 3) rad² (made outputs by
    :func:`_output_chunk_kernel`), the Euler rates and biases, the flags ``singular_zone`` and
    ``innovation_rejected``. The covariances are kept as the six distinct entries of the symmetric
    3×3 matrices; ``X`` (3, 3), ``P`` (3, 3, 3), ``Kc`` (3, 3, 2), ``meta`` (3, 5) = [converged, last
    dt, last pattern code, initialised, rejected time] per angle are updated in place.
    """
    n = dt.shape[0]
    # the angle filters' symmetric covariances as scalars p[a, 0..5] = 00 01 02 11 12 22
    p = np.empty((3, 6))
    for a in range(3):
        p[a, 0], p[a, 1], p[a, 2] = P[a, 0, 0], P[a, 0, 1], P[a, 0, 2]
        p[a, 3], p[a, 4], p[a, 5] = P[a, 1, 1], P[a, 1, 2], P[a, 2, 2]
    zs = np.empty(3)
    ws = np.empty(3)
    for k in range(n):
        dtk = dt[k]
        roll_m, pitch_m, yaw_m = innov[k, 0], innov[k, 1], innov[k, 2]
        acc_ok = not f_acc_rej[k]
        yaw_ok = np.isfinite(yaw_m) and not f_mag_dist[k]
        gx0, gx1, gx2 = gyr_f[k, 0], gyr_f[k, 1], gyr_f[k, 2]
        # ---- stage 3: the three angle filters ----
        rej = False
        if meta[0, 3] == 0.0:
            # initialise from the first sample: angles measured, rates from the gyro, bias 0
            e0, e1, e2 = euler_rates(roll_m, pitch_m, gx0, gx1, gx2)
            zs[0], zs[1], zs[2] = roll_m, pitch_m, yaw_m
            ws[0], ws[1], ws[2] = e0, e1, e2
            for a in range(3):
                X[a, 0] = zs[a]
                X[a, 1] = -ws[a]
                X[a, 2] = 0.0
                p[a, 0] = init_sig[0] ** 2
                p[a, 1] = 0.0
                p[a, 2] = 0.0
                p[a, 3] = init_sig[1] ** 2
                p[a, 4] = 0.0
                p[a, 5] = init_sig[2] ** 2
                meta[a, 0] = 0.0
                meta[a, 1] = -1.0
                meta[a, 2] = -1.0
                meta[a, 3] = 1.0
                meta[a, 4] = 0.0
            if not np.isfinite(yaw_m):
                X[2, 0] = 0.0
                p[2, 0] = np.pi**2
            f_sing[k] = abs(np.cos(pitch_m)) < cos_lim
            for a in range(3):
                innov[k, a] = np.nan
        else:
            rp = X[0, 0] - dtk * X[0, 1]
            pp = X[1, 0] - dtk * X[1, 1]
            yp = X[2, 0] - dtk * X[2, 1]
            zr_, zp_, zy_ = choose_representation(roll_m, pitch_m, yaw_m if yaw_ok else 0.0, rp, pp, yp)
            # euler_rates at the predicted roll and pitch
            srp, crp = np.sin(rp), np.cos(rp)
            cpp = np.cos(pp)
            tpp = np.sin(pp) / cpp
            zs[0], zs[1], zs[2] = zr_, zp_, zy_
            ws[0] = gx0 + srp * tpp * gx1 + crp * tpp * gx2
            ws[1] = crp * gx1 - srp * gx2
            ws[2] = (srp * gx1 + crp * gx2) / cpp
            sing = abs(cpp) < cos_lim
            f_sing[k] = sing
            sc = noise_scale(cpp, cos0)
            for a in range(3):
                if a == 0:
                    ma = acc_ok and not sing
                    mr = not sing
                elif a == 1:
                    ma = acc_ok
                    mr = True
                else:
                    ma = yaw_ok and not sing
                    mr = not sing
                s_a = sc if a != 1 else 1.0
                za = zs[a]
                zr = -ws[a]
                p00, p01, p02, p11, p12, p22 = p[a, 0], p[a, 1], p[a, 2], p[a, 3], p[a, 4], p[a, 5]
                innov[k, a] = np.nan
                ra_a = ra[a] * s_a
                if ma:
                    y_a = za - (X[a, 0] - dtk * X[a, 1])
                    innov[k, a] = y_a
                    # the innovation gate (as innovation_gate), predicted P00 from the posterior
                    pr00 = p00 - 2.0 * dtk * p01 + dtk * dtk * p11 + qa * dtk * dtk * dtk / 3.0
                    if abs(y_a) > gate * np.sqrt(pr00 + ra_a) and meta[a, 4] < recovery:
                        meta[a, 4] += dtk
                        ma = False
                        rej = True
                    else:
                        meta[a, 4] = 0.0
                code = float(int(ma) + 2 * int(mr)) if s_a == 1.0 else -2.0
                x0 = X[a, 0] - dtk * X[a, 1]
                x1 = X[a, 1]
                x2 = X[a, 2]
                if meta[a, 0] == 1.0 and meta[a, 1] == dtk and meta[a, 2] == code:
                    # steady state for this dt and pattern: reuse the gain, P stays
                    ya = za - x0 if ma else 0.0
                    yr = zr - (x1 + x2) if mr else 0.0
                    X[a, 0] = x0 + Kc[a, 0, 0] * ya + Kc[a, 0, 1] * yr
                    X[a, 1] = x1 + Kc[a, 1, 0] * ya + Kc[a, 1, 1] * yr
                    X[a, 2] = x2 + Kc[a, 2, 0] * ya + Kc[a, 2, 1] * yr
                else:
                    # predict P = A P A' + Q (Q as process_noise; the bias walk scaled like R)
                    q00 = qa * dtk * dtk * dtk / 3.0
                    q01 = -qa * dtk * dtk / 2.0
                    q11 = qa * dtk
                    q22 = qb * s_a * dtk
                    a01 = p01 - dtk * p11
                    a02 = p02 - dtk * p12
                    n00 = (p00 - dtk * p01) - dtk * a01 + q00
                    n01 = a01 + q01
                    n02 = a02 + 0.0
                    n11 = p11 + q11
                    n12 = p12 + 0.0
                    n22 = p22 + q22
                    k00 = k10 = k20 = k01 = k11 = k21 = 0.0
                    if ma and mr:
                        # PHT columns: angle row h=[1 0 0], rate row h=[0 1 1]
                        h00, h10, h20 = n00, n01, n02
                        h01, h11, h21 = n01 + n02, n11 + n12, n12 + n22
                        s00 = h00 + ra_a
                        s01 = h01
                        s11 = h11 + h21 + rr[a] * s_a
                        det = s00 * s11 - s01 * s01
                        inv_det = 1.0 / det
                        i00, i01, i11 = s11 * inv_det, -s01 * inv_det, s00 * inv_det
                        y0 = za - x0
                        y1 = zr - (x1 + x2)
                        k00 = h00 * i00 + h01 * i01
                        k10 = h10 * i00 + h11 * i01
                        k20 = h20 * i00 + h21 * i01
                        k01 = h00 * i01 + h01 * i11
                        k11 = h10 * i01 + h11 * i11
                        k21 = h20 * i01 + h21 * i11
                        x0 += k00 * y0 + k01 * y1
                        x1 += k10 * y0 + k11 * y1
                        x2 += k20 * y0 + k21 * y1
                        n00 = n00 - (k00 * h00 + k01 * h01)
                        n01 = n01 - (k00 * h10 + k01 * h11)
                        n02 = n02 - (k00 * h20 + k01 * h21)
                        n11 = n11 - (k10 * h10 + k11 * h11)
                        n12 = n12 - (k10 * h20 + k11 * h21)
                        n22 = n22 - (k20 * h20 + k21 * h21)
                    elif ma or mr:
                        if ma:
                            h0, h1, h2 = n00, n01, n02
                            s = h0 + ra_a
                            y = za - x0
                        else:
                            h0, h1, h2 = n01 + n02, n11 + n12, n12 + n22
                            s = h1 + h2 + rr[a] * s_a
                            y = zr - (x1 + x2)
                        inv_s = 1.0 / s
                        c0, c1, c2 = h0 * inv_s, h1 * inv_s, h2 * inv_s
                        x0 += c0 * y
                        x1 += c1 * y
                        x2 += c2 * y
                        if ma:
                            k00, k10, k20 = c0, c1, c2
                        else:
                            k01, k11, k21 = c0, c1, c2
                        n00 = n00 - c0 * h0
                        n01 = n01 - c0 * h1
                        n02 = n02 - c0 * h2
                        n11 = n11 - c1 * h1
                        n12 = n12 - c1 * h2
                        n22 = n22 - c2 * h2
                    X[a, 0], X[a, 1], X[a, 2] = x0, x1, x2
                    conv = False
                    if meta[a, 1] == dtk and meta[a, 2] == code and code != -2.0:
                        scale = max(abs(n00), abs(n01), abs(n02), abs(n11), abs(n12), abs(n22))
                        diff = max(
                            abs(n00 - p00),
                            abs(n01 - p01),
                            abs(n02 - p02),
                            abs(n11 - p11),
                            abs(n12 - p12),
                            abs(n22 - p22),
                        )
                        conv = diff <= 1e-14 * scale
                    meta[a, 0] = 1.0 if conv else 0.0
                    meta[a, 1] = dtk
                    meta[a, 2] = code
                    Kc[a, 0, 0], Kc[a, 1, 0], Kc[a, 2, 0] = k00, k10, k20
                    Kc[a, 0, 1], Kc[a, 1, 1], Kc[a, 2, 1] = k01, k11, k21
                    p[a, 0], p[a, 1], p[a, 2], p[a, 3], p[a, 4], p[a, 5] = n00, n01, n02, n11, n12, n22
        f_rej[k] = rej
        ang[k, 0], ang[k, 1], ang[k, 2] = X[0, 0], X[1, 0], X[2, 0]
        rate_o[k, 0], rate_o[k, 1], rate_o[k, 2] = -X[0, 1], -X[1, 1], -X[2, 1]
        ebias_o[k, 0], ebias_o[k, 1], ebias_o[k, 2] = -X[0, 2], -X[1, 2], -X[2, 2]
        var[k, 0], var[k, 1], var[k, 2] = p[0, 0], p[1, 0], p[2, 0]
    for a in range(3):
        P[a, 0, 0], P[a, 0, 1], P[a, 0, 2] = p[a, 0], p[a, 1], p[a, 2]
        P[a, 1, 0], P[a, 1, 1], P[a, 1, 2] = p[a, 1], p[a, 3], p[a, 4]
        P[a, 2, 0], P[a, 2, 1], P[a, 2, 2] = p[a, 2], p[a, 4], p[a, 5]


@nb.njit(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})
def _output_chunk_kernel(
    eul_deg, sig_deg, ebias, heading, sing_pitch_rad, quat, cov, bias, f_eul_sing
):  # pragma: no cover - compiled
    """Outputs of the angle states, in place, as :func:`_output_kernel` and :func:`_assemble` give them.

    On entry ``eul_deg`` (N, 3) holds the angle states (rad) and ``sig_deg`` (N, 3) their variances
    (rad²), as :func:`_filter_kernel` wrote them; on return the canonical Euler angles (deg, yaw NaN
    without heading) and the σ (deg). Fills the quaternion (N, 4) wxyz with w ≥ 0, the earth-frame
    covariance (N, 3, 3) rad², the body gyro bias (N, 3) rad/s from the Euler-rate bias ``ebias`` and
    the flag ``euler_singular``. Independent per sample (run on chunks beside the filter kernel).
    """
    r2d = 180.0 / np.pi
    for k in range(eul_deg.shape[0]):
        r, pt, yw = eul_deg[k, 0], eul_deg[k, 1], eul_deg[k, 2]
        br, bp, by = ebias[k, 0], ebias[k, 1], ebias[k, 2]
        v0, v1, v2 = sig_deg[k, 0], sig_deg[k, 1], sig_deg[k, 2]
        if not heading:
            v2 = np.nan
        sig_deg[k, 0] = r2d * np.sqrt(v0)
        sig_deg[k, 1] = r2d * np.sqrt(v1)
        sig_deg[k, 2] = r2d * np.sqrt(v2)
        hcr, hsr = np.cos(0.5 * r), np.sin(0.5 * r)
        hcp, hsp = np.cos(0.5 * pt), np.sin(0.5 * pt)
        hcy, hsy = np.cos(0.5 * yw), np.sin(0.5 * yw)
        w = hcy * hcp * hcr + hsy * hsp * hsr
        qx = hcy * hcp * hsr - hsy * hsp * hcr
        qy = hcy * hsp * hcr + hsy * hcp * hsr
        qz = hsy * hcp * hcr - hcy * hsp * hsr
        sgn = -1.0 if w < 0 else 1.0
        quat[k, 0], quat[k, 1], quat[k, 2], quat[k, 3] = sgn * w, sgn * qx, sgn * qy, sgn * qz
        sR, cR = 2 * hsr * hcr, hcr * hcr - hsr * hsr
        sP, cP = 2 * hsp * hcp, hcp * hcp - hsp * hsp
        sY, cY = 2 * hsy * hcy, hcy * hcy - hsy * hsy
        if cP < 0:
            e0, e1, e2 = _wrap(r + np.pi), _wrap(np.pi - pt), _wrap(yw + np.pi)
        else:
            e0, e1, e2 = _wrap(r), _wrap(pt), _wrap(yw)
        f_eul_sing[k] = abs(e1) > sing_pitch_rad
        eul_deg[k, 0] = e0 * r2d
        eul_deg[k, 1] = e1 * r2d
        eul_deg[k, 2] = e2 * r2d if heading else np.nan
        j00, j10, j20 = cY * cP, sY * cP, -sP
        j01, j11 = -sY, cY
        c00 = j00 * j00 * v0 + j01 * j01 * v1
        c01 = j00 * j10 * v0 + j01 * j11 * v1
        c02 = j00 * j20 * v0
        c11 = j10 * j10 * v0 + j11 * j11 * v1
        c12 = j10 * j20 * v0
        cov[k, 0, 0], cov[k, 0, 1], cov[k, 0, 2] = c00, c01, c02
        cov[k, 1, 0], cov[k, 1, 1], cov[k, 1, 2] = c01, c11, c12
        cov[k, 2, 0], cov[k, 2, 1], cov[k, 2, 2] = c02, c12, j20 * j20 * v0 + v2
        bias[k, 0] = br - sP * by
        bias[k, 1] = cR * bp + sR * cP * by
        bias[k, 2] = -sR * bp + cR * cP * by


@nb.njit(cache=True, nogil=True)
def _row_norms(v, step):  # pragma: no cover - compiled
    """Euclidean norms (M,) of the rows 0, step, 2·step, … of v (N, 3)."""
    m = (v.shape[0] + step - 1) // step
    out = np.empty(m)
    for i in range(m):
        x, y, z = v[i * step, 0], v[i * step, 1], v[i * step, 2]
        out[i] = np.sqrt(x * x + y * y + z * z)
    return out


@nb.njit(cache=True)
def _measure_kernel(acc_f, acc, mag, use_mag, g, acc_rej, mag_ref, mag_rej_pct):  # pragma: no cover
    """Eq. 5 on the filtered acc (and the field), the acc-norm and field-norm gates, in one pass."""
    n = acc.shape[0]
    roll = np.empty(n)
    pitch = np.empty(n)
    yaw = np.full(n, np.nan)
    acc_ok = np.empty(n, dtype=np.bool_)
    mag_ok = np.zeros(n, dtype=np.bool_)
    disturbed = np.zeros(n, dtype=np.bool_)
    for k in range(n):
        gx, gy, gz = acc_f[k, 0], acc_f[k, 1], acc_f[k, 2]
        r = np.arctan2(gy, gz)
        sr, cr = np.sin(r), np.cos(r)
        pt = np.arctan2(-gx, abs(gy * sr + gz * cr))
        roll[k] = r
        pitch[k] = pt
        an = np.sqrt(acc[k, 0] ** 2 + acc[k, 1] ** 2 + acc[k, 2] ** 2)
        acc_ok[k] = abs(an - g) <= acc_rej
        if use_mag:
            mx, my, mz = mag[k, 0], mag[k, 1], mag[k, 2]
            if np.isfinite(mx) and np.isfinite(my) and np.isfinite(mz):
                sp, cp = np.sin(pt), np.cos(pt)
                yaw[k] = np.arctan2(mx * cp + sp * (my * sr + mz * cr), my * cr - mz * sr)
                ok = True
                if mag_ref > 0:
                    mn = np.sqrt(mx * mx + my * my + mz * mz)
                    ok = abs(mn - mag_ref) / mag_ref * 100.0 <= mag_rej_pct
                mag_ok[k] = ok
                disturbed[k] = not ok
    return roll, pitch, yaw, acc_ok, mag_ok, disturbed


@nb.njit(cache=True)
def _output_kernel(out_x, var):  # pragma: no cover - compiled
    """Quaternion (w ≥ 0), canonical Euler (rad), earth covariance and body bias of the states."""
    n = out_x.shape[0]
    q = np.empty((n, 4))
    eul = np.empty((n, 3))
    cov = np.empty((n, 3, 3))
    bias = np.empty((n, 3))
    for k in range(n):
        r, p, y = out_x[k, 0, 0], out_x[k, 1, 0], out_x[k, 2, 0]
        cr, sr = np.cos(0.5 * r), np.sin(0.5 * r)
        cp, sp = np.cos(0.5 * p), np.sin(0.5 * p)
        cy, sy = np.cos(0.5 * y), np.sin(0.5 * y)
        w = cy * cp * cr + sy * sp * sr
        qx = cy * cp * sr - sy * sp * cr
        qy = cy * sp * cr + sy * cp * sr
        qz = sy * cp * cr - cy * sp * sr
        sgn = -1.0 if w < 0 else 1.0
        q[k, 0], q[k, 1], q[k, 2], q[k, 3] = sgn * w, sgn * qx, sgn * qy, sgn * qz
        # full-angle sines/cosines from the half angles
        sR, cR = 2 * sr * cr, cr * cr - sr * sr
        sP, cP = 2 * sp * cp, cp * cp - sp * sp
        sY, cY = 2 * sy * cy, cy * cy - sy * sy
        # canonical Euler: pitch in [-π/2, π/2] (the other representation when cos(pitch) < 0)
        if cP < 0:
            eul[k, 0] = _wrap(r + np.pi)
            eul[k, 1] = _wrap(np.pi - p)
            eul[k, 2] = _wrap(y + np.pi)
        else:
            eul[k, 0] = _wrap(r)
            eul[k, 1] = _wrap(p)
            eul[k, 2] = _wrap(y)
        # earth-frame covariance J diag(var) J', J = [Rz Ry ex, Rz ey, ez]
        j00, j10, j20 = cY * cP, sY * cP, -sP
        j01, j11 = -sY, cY
        v0, v1, v2 = var[k, 0], var[k, 1], var[k, 2]
        cov[k, 0, 0] = j00 * j00 * v0 + j01 * j01 * v1
        cov[k, 0, 1] = j00 * j10 * v0 + j01 * j11 * v1
        cov[k, 0, 2] = j00 * j20 * v0
        cov[k, 1, 1] = j10 * j10 * v0 + j11 * j11 * v1
        cov[k, 1, 2] = j10 * j20 * v0
        cov[k, 2, 2] = j20 * j20 * v0 + v2
        cov[k, 1, 0] = cov[k, 0, 1]
        cov[k, 2, 0] = cov[k, 0, 2]
        cov[k, 2, 1] = cov[k, 1, 2]
        # body bias b = E^-1 b_euler
        br, bp, by = -out_x[k, 0, 2], -out_x[k, 1, 2], -out_x[k, 2, 2]
        bias[k, 0] = br - sP * by
        bias[k, 1] = cR * bp + sR * cP * by
        bias[k, 2] = -sR * bp + cR * cP * by
    return q, eul, cov, bias
