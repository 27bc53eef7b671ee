"""The paper's method with filterpy's ``KalmanFilter``, one sample at a time: the fast path's reference."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...conventions import STANDARD_GRAVITY
from ...records import Orientation
from .._common import has_heading, orientation_from_quat
from ..base import FusionInputs
from ..flags import FLAG_ACC_REJECTED, FLAG_INNOVATION_REJECTED, FLAG_MAG_DISTURBED, FLAG_SINGULAR_ZONE
from .kernels import (
    _measure_kernel,
    _output_kernel,
    choose_representation,
    euler_rates,
    innovation_gate,
    measurement_masks,
    noise_scale,
    process_noise,
)
from .online import _mag_reference_ut, _noise
from .params import NAME, PaperParams


def _measured(
    inputs: FusionInputs, acc_f: np.ndarray, params: PaperParams, mag_ref: float | None, heading: bool
):
    """Measured angles (eq. 5 on the filtered acc: :func:`~omotion.fusion.ecompass.tilt_angles`) and
    the data masks.
    """
    use = bool(heading and inputs.mag is not None)
    mag = np.ascontiguousarray(inputs.mag, dtype=float) if use else np.zeros((1, 3))
    return _measure_kernel(
        np.ascontiguousarray(acc_f),
        np.ascontiguousarray(inputs.acc, dtype=float),
        mag,
        use,
        STANDARD_GRAVITY,
        float(params.acc_rejection_mps2),
        float(mag_ref) if mag_ref else 0.0,
        float(params.mag_rejection_pct),
    )


@dataclass(frozen=True)
class ReferenceRun:
    """The per-sample arrays of one run of the reference, what :func:`_assemble` turns into the record.

    Attributes
    ----------
    angle_state : (N, 3, 3) each angle filter's posterior state ``[α rad, −ω rad/s, −b rad/s]``, one
        row per angle (roll, pitch, yaw).
    angle_var : (N, 3) the angles' posterior variances ``P₁₁``, rad².
    angle_innovation : (N, 3) angle innovations ``z − α̂⁻``, rad (NaN where no angle measurement).
    singular_zone : (N,) bool, roll and yaw coasted (flag ``singular_zone``).
    acc_filtered, acc_innovation : (N, 3) stage-1 filtered specific force and its innovation, m/s².
    acc_error_var : (N,) its error variance, (m/s²)².
    gyr_filtered, gyr_innovation : (N, 3) stage-1 filtered angular rate and its innovation, rad/s.
    gyr_error_var : (N,) its error variance, (rad/s)².
    acc_ok : (N,) bool, | |a| − g | within ``acc_rejection_mps2`` (the tilt angles used).
    mag_disturbed : (N,) bool, field norm away from the reference (flag ``mag_disturbed``).
    innovation_rejected : (N,) bool, an angle measurement rejected by the innovation gate.
    """

    angle_state: np.ndarray
    angle_var: np.ndarray
    angle_innovation: np.ndarray
    singular_zone: np.ndarray
    acc_filtered: np.ndarray
    acc_innovation: np.ndarray
    acc_error_var: np.ndarray
    gyr_filtered: np.ndarray
    gyr_innovation: np.ndarray
    gyr_error_var: np.ndarray
    acc_ok: np.ndarray
    mag_disturbed: np.ndarray
    innovation_rejected: np.ndarray


def _assemble(inputs: FusionInputs, params: PaperParams, heading: bool, run: ReferenceRun) -> Orientation:
    """The :class:`Orientation` of a reference run (quaternion, σ, covariance, bias, flags, diagnostics)."""
    out_x, out_var, innov = run.angle_state, run.angle_var, run.angle_innovation
    var = out_var.copy()
    if not heading:
        var[:, 2] = np.nan
    sigma_deg = np.rad2deg(np.sqrt(var))
    q, eul, cov, bias = _output_kernel(out_x, var)
    b_euler = -out_x[:, :, 2]
    diagnostics = {
        "acc_filtered_mps2": run.acc_filtered,
        "acc_innovation_mps2": run.acc_innovation,
        "acc_error_var_mps2_2": run.acc_error_var,
        "gyr_filtered_rad_s": run.gyr_filtered,
        "gyr_innovation_rad_s": run.gyr_innovation,
        "gyr_error_var_rad2_s2": run.gyr_error_var,
        "angle_innovation_rad": innov,
        "euler_rate_rad_s": -out_x[:, :, 1],
        "euler_bias_rad_s": b_euler,
    }
    flags = {
        FLAG_ACC_REJECTED: ~run.acc_ok,
        FLAG_MAG_DISTURBED: run.mag_disturbed,
        FLAG_SINGULAR_ZONE: run.singular_zone,
        FLAG_INNOVATION_REJECTED: run.innovation_rejected,
    }
    return orientation_from_quat(
        NAME,
        inputs,
        q,
        heading_available=heading,
        sigma_deg=sigma_deg,
        cov_rad2=cov,
        gyro_bias_rad_s=bias,
        flags=flags,
        diagnostics=diagnostics,
        params=params,
        euler_rad=eul,
    )


def run_reference(inputs: FusionInputs, params: PaperParams) -> Orientation:
    """The same method with filterpy's ``KalmanFilter`` per sample (slow; the fast path's reference)."""
    from filterpy.kalman import KalmanFilter

    heading = has_heading(inputs)
    mag_ref = _mag_reference_ut(inputs)
    dt = np.asarray(inputs.dt_s, dtype=float)
    n = len(dt)

    def prefilter(z, r, q2):
        kfs = []
        for j in range(3):
            kf = KalmanFilter(dim_x=1, dim_z=1)
            kf.x = np.array([[z[0, j]]])
            kf.P = np.array([[r]])
            kf.H = np.array([[1.0]])
            kf.F = np.array([[1.0]])
            kf.R = np.array([[r]])
            kfs.append(kf)
        xf = np.empty((n, 3))
        inn = np.zeros((n, 3))
        pv = np.empty(n)
        xf[0] = z[0]
        pv[0] = r
        for k in range(1, n):
            for j, kf in enumerate(kfs):
                kf.predict(Q=np.array([[q2 * dt[k]]]))
                kf.update(np.array([[z[k, j]]]))
                xf[k, j] = kf.x[0, 0]
                inn[k, j] = kf.y[0, 0]
            pv[k] = kfs[0].P[0, 0]
        return xf, inn, pv

    acc_f, acc_in, acc_pv = prefilter(inputs.acc, params.acc_noise_mps2**2, params.acc_process_mps2_sqrt_s**2)
    gyr_f, gyr_in, gyr_pv = prefilter(
        inputs.gyr, params.gyr_noise_rad_s**2, params.gyr_process_rad_s_sqrt_s**2
    )
    roll_m, pitch_m, yaw_m, acc_ok, mag_ok, disturbed = _measured(inputs, acc_f, params, mag_ref, heading)
    ra, rr, init_sig = _noise(params, heading)
    cos_lim = float(np.cos(np.deg2rad(params.singular_pitch_deg)))
    cos0 = float(np.cos(np.deg2rad(params.noise_scaling_pitch_deg)))
    qa, qb = params.rate_walk_rad_s_sqrt_s**2, params.bias_walk_rad_s_sqrt_s**2

    kfs = [KalmanFilter(dim_x=3, dim_z=2) for _ in range(3)]
    w0 = euler_rates(roll_m[0], pitch_m[0], *gyr_f[0])
    z0 = (roll_m[0], pitch_m[0], yaw_m[0])
    for a, kf in enumerate(kfs):
        kf.x = np.array([[z0[a]], [-w0[a]], [0.0]])
        kf.P = np.diag(init_sig**2)
    if not np.isfinite(yaw_m[0]):
        kfs[2].x[0, 0] = 0.0
        kfs[2].P[0, 0] = np.pi**2
    out_x = np.empty((n, 3, 3))
    out_var = np.empty((n, 3))
    innov = np.full((n, 3), np.nan)
    sing = np.zeros(n, dtype=bool)
    rej = np.zeros(n, dtype=bool)
    meta = np.zeros((3, 5))
    sing[0] = abs(np.cos(pitch_m[0])) < cos_lim
    Q = np.empty((3, 3))
    for a, kf in enumerate(kfs):
        out_x[0, a] = kf.x[:, 0]
        out_var[0, a] = kf.P[0, 0]
    for k in range(1, n):
        F = np.array([[1.0, -dt[k], 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        post_P = [kf.P.copy() for kf in kfs]
        pp_ = kfs[1].x[0, 0] - dt[k] * kfs[1].x[1, 0]  # predicted pitch (sets the noise scale)
        sc_ = noise_scale(np.cos(pp_), cos0)
        for a, kf in enumerate(kfs):
            process_noise(dt[k], qa, qb * (sc_ if a != 1 else 1.0), Q)
            kf.predict(F=F, Q=Q)
        rp, pp, yp = (kf.x[0, 0] for kf in kfs)
        yaw_ok = bool(mag_ok[k] and np.isfinite(yaw_m[k]))
        zs = choose_representation(roll_m[k], pitch_m[k], yaw_m[k] if yaw_ok else 0.0, rp, pp, yp)
        w = euler_rates(rp, pp, *gyr_f[k])
        mk = measurement_masks(np.cos(pp), bool(acc_ok[k]), yaw_ok, cos_lim)
        sing[k] = mk[6]
        sc = noise_scale(np.cos(pp), cos0)
        for a, kf in enumerate(kfs):
            ma, mr = mk[2 * a], mk[2 * a + 1]
            s_a = sc if a != 1 else 1.0
            rows, zz, rd = [], [], []
            if ma:
                innov[k, a] = zs[a] - kf.x[0, 0]
                ma = innovation_gate(
                    innov[k, a],
                    post_P[a],
                    dt[k],
                    qa,
                    ra[a] * s_a,
                    params.gate_sigma,
                    meta[a],
                    params.gate_recovery_s,
                )
                rej[k] |= not ma
            if ma:
                rows.append([1.0, 0.0, 0.0])
                zz.append(zs[a])
                rd.append(ra[a] * s_a)
            if mr:
                rows.append([0.0, 1.0, 1.0])
                zz.append(-w[a])
                rd.append(rr[a] * s_a)
            if rows:
                kf.dim_z = len(rows)  # filterpy checks z against dim_z: partial measurement vectors
                kf.update(np.array(zz)[:, None], R=np.diag(rd), H=np.array(rows))
            out_x[k, a] = kf.x[:, 0]
            out_var[k, a] = kf.P[0, 0]
    run = ReferenceRun(
        angle_state=out_x,
        angle_var=out_var,
        angle_innovation=innov,
        singular_zone=sing,
        acc_filtered=acc_f,
        acc_innovation=acc_in,
        acc_error_var=acc_pv,
        gyr_filtered=gyr_f,
        gyr_innovation=gyr_in,
        gyr_error_var=gyr_pv,
        acc_ok=acc_ok,
        mag_disturbed=disturbed,
        innovation_rejected=rej,
    )
    return _assemble(inputs, params, heading, run)
