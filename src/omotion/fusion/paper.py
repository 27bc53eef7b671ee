"""``omotion``: the paper's method (Duymaz & Işık): noise filtering, tilt compensation, Kalman stage.

Pipeline (paper sections II.A, III.A, III.B; Fig. 3)
---------------------------------------------------
1. **Accelerometer and gyroscope noise filtering** (II.A, Fig. 4). Each axis of acc and gyr goes
   through a scalar Kalman filter with a random-walk signal model, ``s_k = s_{k−1} + w_k``
   (``var w = q²·dt``, ``q`` = ``*_process_*_sqrt_s``) and ``z_k = s_k + v_k`` (``var v`` =
   ``*_noise_*²``). Its filtered signal, innovation ``z − ŝ⁻`` ("estimation error") and error
   variance (the same for the three axes) are returned as diagnostics, as in Fig. 4.
2. **Tilt compensation** (eq. 5, :mod:`omotion.fusion.ecompass`) of the filtered accelerometer and
   the calibrated magnetometer gives measured roll, pitch and yaw (the yaw evaluated with the
   measured roll and pitch put in the representation of the prediction, see below). De-rotating with
   the *predicted* tilt instead was tried: no better on BROAD, worse at pitch 89° (Table I).
3. **Kalman stage** (III.B), one filter per Euler angle with the paper's matrices::

       A = [1 −dt 0; 0 1 0; 0 0 1],     C = [1 0 0; 0 1 1]

Interpretation of the state and the measurement (the paper leaves them open)
----------------------------------------------------------------------------
We read the model as the classic constant-rate angle filter with gyro bias, written in the sign
convention ``x = [α, −ω, −b]`` and ``z = [α_tilt, −ω_gyro]``:

* ``α`` the Euler angle (rad), ``ω`` its true rate (rad/s), ``b`` the gyroscope bias expressed as
  an Euler-angle rate (rad/s);
* ``α_k = α_{k−1} + dt·ω_{k−1}`` is A's first row (``−dt·x₂ = dt·ω``); ``ω`` and ``b`` are random walks
  (rows two and three, process noise densities ``rate_walk_rad_s_sqrt_s`` — the angular
  acceleration — and ``bias_walk_rad_s_sqrt_s``);
* the measurements are the tilt-compensated angle (C's first row) and the gyroscope's Euler-angle
  rate ``ω_gyro = ω + b`` (C's second row: ``x₂ + x₃ = −(ω + b)``).

This is exactly the physical model ``x' = [α, ω, b]``, ``A' = [1 dt 0; 0 1 0; 0 0 1]``,
``C' = [1 0 0; 0 1 1]`` under the similarity ``T = diag(1, −1, −1)``, which leaves every estimate
unchanged; the filter is observable (the angle is measured, the rate follows from its change, the
bias is the gyro reading minus that rate: at rest it converges to the gyro's reading, which the
tests show against a simulated bias). The gyro is used once, as a measurement, not also as a
control input, so its noise is not counted twice.

The body rates map to Euler-angle rates with the kinematic matrix of z-y'-x''::

    roll' = ωx + sinφ tanθ ωy + cosφ tanθ ωz,   pitch' = cosφ ωy − sinφ ωz,
    yaw'  = (sinφ ωy + cosφ ωz) / cosθ

evaluated at the predicted roll and pitch (the linearisation point, as an EKF would). (The exact
mean rate over each step, from composing the rotation as a quaternion, was tried: no measurable
difference on BROAD, at a higher cost.)

Heading wrap-around and the representation of Euler angles
----------------------------------------------------------
The states are continuous angles (not wrapped). Each measured angle is unwrapped against its
prediction (``z = α̂⁻ + wrap(z − α̂⁻)``), so yaw crosses ±180° without a jump, and the output is
wrapped again (through the quaternion). Because ``(φ, θ, ψ)`` and ``(φ+π, π−θ, ψ+π)`` are the same
orientation, the measured triple is first put in the representation of the prediction (the second
form when the predicted pitch is beyond ±90°, which only the gyroscope decides): a rotation through
pitch 90° then continues to pitch 180° instead of flipping roll and yaw by 180°, and the per-angle
filters stay continuous through 180° turns about any axis.

The Euler singularity near |pitch| = 90°
---------------------------------------
At pitch ±90° roll and yaw rotate about the same axis: the tilt formulas divide by ``g·cosθ`` and
``B_h``-terms that vanish, and the yaw rate divides by ``cosθ``; their noise grows as ``1/cosθ``.
Above ``noise_scaling_pitch_deg`` the roll and yaw filters therefore inflate the variances of
their angle and rate measurements by ``(cos θ₀ / cos θ̂)²`` (the noise amplification; θ̂ the predicted
pitch), so they lean on their own prediction more and more; above ``singular_pitch_deg`` they
skip both measurements and coast on their rate state (flag ``singular_zone``): heading is
*held* through the singularity rather than blown up (the paper's Fig. 6). The
quaternion output stays well defined; Euler output there is flagged ``euler_singular``.

Disturbances
------------
An angle measurement whose innovation exceeds ``gate_sigma`` predicted standard deviations
(``sqrt(P⁻₁₁ + R)``) is rejected as an outlier (flag ``innovation_rejected``; ``gate_sigma = inf``
turns it off): linear acceleration that leaves ``|a| ≈ g`` but turns its direction — on BROAD's
fast translations the specific force points *down* at times, a measured roll of 180° — passes the
norm gate and would otherwise drag the tilt and the bias state. After
``gate_recovery_s`` of consecutive rejections the measurement is taken again (the filter, not the
measurement, may be wrong). Where ``| |a| − g |`` exceeds ``acc_rejection_mps2`` the tilt angles
are not used (``acc_rejected``); where the field norm departs from the reference (calibration's
field, else the recording's median norm) by more than ``mag_rejection_pct`` the yaw angle is not
used (``mag_disturbed``).
Magnetometer rows that are NaN (slower magnetometer) simply give no yaw measurement.

Uncertainty
-----------
``sigma_deg`` is ``sqrt(P₁₁)`` of each angle filter; ``cov_rad2`` is the earth-frame small-angle
covariance ``J·diag(σ²)·Jᵀ`` of the (independent) Euler errors.

Limitations (measured)
----------------------
The method is the paper's: three decoupled Euler-angle filters. It reproduces Table I (quasi-static
tilts; ``omotion bench table1``: |yaw error| ≤ 0.15° at 30/60/70°) but is not robust on fast,
large 3-D motion: on the 14 local BROAD trials it averages 14.7° total RMSE (2.1–3.4° on the
slow-rotation trials, 42–48° on the fast-translation, stationary-magnet and 2 cm attached-magnet
trials; ``omotion bench broad``), and its σ is too small there (2σ coverage 19 % on average). In
gyroscope-only mode (tilt and heading measurements off) it follows a quaternion strapdown
integration of the same gyroscope within 1.0° over BROAD trial 16, so the large errors come from
the measurement side: tilt under strong linear acceleration and heading under magnetic
disturbance, which fixed measurement noise, norm gates and the innovation gate reject only in
part. For 3-D motion use the ``smoother`` (or ``vqf``).
``tilt_noise_deg = 10`` and ``gate_sigma = 3`` were chosen looking at all 14 BROAD trials together
(mean total RMSE 27.6° with 1° and no gate, 25.4° with 10°, 14.7° with the 3σ gate; Table I
unchanged); no parameter was fitted per trial.

Implementations
---------------
:func:`run_reference` runs the stage-1 filters and the three angle filters with filterpy's
``KalmanFilter`` one sample at a time (the reference). :func:`run_paper` is the fast path: the same
recursions in three numba kernels with no per-sample Python code and no per-sample allocation —
:func:`_stage1_kernel` (noise filtering, eq. 5, norm gates), :func:`_angle_kernel` (the three angle
filters, covariances as the six scalars of each symmetric 3×3 matrix) and
:func:`_output_chunk_kernel` (quaternion, canonical Euler, σ, earth covariance, body bias) — writing
straight into the output arrays. The covariance recursion of a linear Kalman filter does not
depend on the data, only on ``dt`` and on which measurements are present, so once the covariance
has converged for a repeating pattern the gain is reused (steady state) and only the state
recursion runs; whenever ``dt`` or the pattern changes the full recursion runs again. The kernels
run over chunks of :data:`PIPELINE_CHUNK` samples; with two CPUs the angle filters of chunk i run
beside stage 1 of chunk i+1 and the outputs of chunk i−1 (a worker thread; the kernels release
the GIL), with bit-identical results. The kernels use their own :func:`fast_atan2` (within 1e-15
rad of ``np.arctan2``) and allow fused multiply-adds, so the fast path equals the reference to
rounding, not bit for bit; the two are tested equal (1e-9). Measured on the 1-M-sample session of
``omotion bench speed`` (a 2-CPU machine shared with other jobs, so the numbers move by ±30 %), median
of 7 runs: one thread 5.5–6.2 M samples/s, the pipeline 9.3–9.7 M/s, beside 2.9–3.0 M/s for
``vqf.VQF.updateBatch`` in the same runs (the first fast path, three kernels and NumPy assembly:
1.7 M/s).

Online form: :func:`run_paper_online` returns the complete filter state (stage-1 and stage-3
states and covariances, the cached gains, the last sample time); handing it to the next call
continues exactly (contract test).

Length (issue 10 item 9: 1,309 lines, kept whole on purpose; 1,066 before ``ruff format`` put the
numba kernels' long argument lists one per line): ~150 lines are this docstring and
:class:`PaperParams`' documented fields; the rest is one algorithm in numba stages (stage 1 filters,
the angle Kalman stage, the output stage, the two-thread pipeline between them) and its plain
reference (:func:`run_reference`). Split across modules, the equations above would sit apart from
the code that implements them.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, fields, replace

import numba as nb
import numpy as np

from ..conventions import EULER_SINGULAR_PITCH_DEG, STANDARD_GRAVITY
from ..errors import FusionError
from ..records import Orientation
from ._common import has_heading, orientation_from_quat, split_dt
from .base import FilterSpec, FusionInputs, register, register_alias
from .flags import (
    FLAG_ACC_REJECTED,
    FLAG_EULER_SINGULAR,
    FLAG_INNOVATION_REJECTED,
    FLAG_MAG_DISTURBED,
    FLAG_SINGULAR_ZONE,
)

NAME = "paper"
#: the name of this filter before it was renamed ``paper`` (accepted, with a warning, for one release)
OLD_NAME = "omotion"


@dataclass(frozen=True)
class PaperParams:
    """Parameters of the paper's method (defaults in ``configs/fusion/paper.toml``).

    Attributes
    ----------
    acc_noise_mps2 : white-noise std of one accelerometer sample (stage 1 R), m/s².
    acc_process_mps2_sqrt_s : random-walk density of the true specific force (stage 1 Q), m/s²/√s.
    gyr_noise_rad_s : white-noise std of one gyroscope sample (stage 1 R), rad/s.
    gyr_process_rad_s_sqrt_s : random-walk density of the true angular rate (stage 1 Q), rad/s/√s.
    tilt_noise_deg : std of the roll/pitch measurement of eq. 5, degrees.
    yaw_noise_deg : std of the yaw measurement of eq. 5, degrees.
    rate_noise_rad_s : std of the (filtered) gyroscope rate as a measurement, rad/s.
    rate_walk_rad_s_sqrt_s : random-walk density of the angle rate (angular acceleration), rad/s/√s.
    bias_walk_rad_s_sqrt_s : random-walk density of the gyroscope bias, rad/s/√s.
    initial_angle_sigma_deg : initial std of each angle (initialised from the first measurement), deg.
    initial_rate_sigma_rad_s : initial std of each rate (initialised from the first gyro sample), rad/s.
    initial_bias_sigma_rad_s : initial std of the gyroscope bias (initialised to 0), rad/s.
    noise_scaling_pitch_deg : |pitch| above which the roll and yaw measurement variances grow as
        ``(cos θ₀ / cos θ)²`` (their noise amplification near the singularity), degrees.
    singular_pitch_deg : |pitch| above which roll and yaw coast (no measurements), degrees.
    acc_rejection_mps2 : | |a| − g | above which the tilt angles are not used, m/s² (inf: never).
    mag_rejection_pct : field-norm deviation above which yaw is not used, % of the reference (inf: never).
    gate_sigma : angle measurements whose innovation exceeds this many predicted σ are rejected
        (inf: no gate).
    gate_recovery_s : after this long of consecutive rejections a measurement is accepted again, s.
    """

    acc_noise_mps2: float = 0.05
    acc_process_mps2_sqrt_s: float = 0.3
    gyr_noise_rad_s: float = 0.01
    gyr_process_rad_s_sqrt_s: float = 0.2
    tilt_noise_deg: float = 10.0
    yaw_noise_deg: float = 2.0
    rate_noise_rad_s: float = 0.005
    rate_walk_rad_s_sqrt_s: float = 10.0
    bias_walk_rad_s_sqrt_s: float = 5e-4
    initial_angle_sigma_deg: float = 5.0
    initial_rate_sigma_rad_s: float = 0.5
    initial_bias_sigma_rad_s: float = 0.02
    noise_scaling_pitch_deg: float = 60.0
    singular_pitch_deg: float = 89.5
    acc_rejection_mps2: float = 2.0
    mag_rejection_pct: float = 20.0
    gate_sigma: float = 3.0
    gate_recovery_s: float = 2.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, int | float) or isinstance(v, bool) or not v > 0:
                raise FusionError(
                    "parameter must be a positive number",
                    where=f"{NAME}.{f.name}",
                    expected="> 0",
                    found=repr(v),
                )
        if not 0 < self.noise_scaling_pitch_deg <= self.singular_pitch_deg < 90:
            raise FusionError(
                "parameters out of range",
                where=f"{NAME}.singular_pitch_deg",
                expected="0 < noise_scaling_pitch_deg <= singular_pitch_deg < 90",
                found=f"{self.noise_scaling_pitch_deg}, {self.singular_pitch_deg}",
            )


# ------------------------------------------------------------------------------------------------
# numba kernels (also used, one sample at a time, by the filterpy reference for the shared logic)
# ------------------------------------------------------------------------------------------------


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


# ------------------------------------------------------------------------------------------------
# shared preparation and output assembly
# ------------------------------------------------------------------------------------------------


def _mag_reference_ut(inputs: FusionInputs) -> float | None:
    if inputs.mag is None:
        return None
    if inputs.mag_field_ut:
        return float(inputs.mag_field_ut)
    # the median field norm (over at most ~100 000 evenly spaced samples: a robust reference)
    step = max(1, len(inputs.mag) // 100_000)
    norms = _row_norms(np.asarray(inputs.mag, dtype=float), step)
    norms = norms[np.isfinite(norms)]
    return float(np.median(norms)) if len(norms) else None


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


def _noise(params: PaperParams, heading: bool):
    ra = np.deg2rad([params.tilt_noise_deg, params.tilt_noise_deg, params.yaw_noise_deg]) ** 2
    rr = np.full(3, params.rate_noise_rad_s**2)
    init_sig = np.array(
        [
            np.deg2rad(params.initial_angle_sigma_deg),
            params.initial_rate_sigma_rad_s,
            params.initial_bias_sigma_rad_s,
        ]
    )
    return ra, rr, init_sig


@dataclass(frozen=True)
class PaperState:
    """The complete state of the paper's filter between two blocks (as VQF's ``PyVQFState``).

    The arrays are those the numba kernels update in place (:func:`_stage1_kernel`,
    :func:`_angle_kernel`); :func:`run_paper_online` works on a copy (:meth:`copy`), so a state
    handed in is never changed.

    Attributes
    ----------
    acc_x : (3,) stage-1 filtered specific force, m/s², sensor frame.
    acc_p : (1,) its error variance (shared by the three axes), (m/s²)².
    gyr_x : (3,) stage-1 filtered angular rate, rad/s, sensor frame.
    gyr_p : (1,) its error variance, (rad/s)².
    X : (3, 3) the three angle filters' states, one row per angle (roll, pitch, yaw), each
        ``[α rad, −ω rad/s, −b rad/s]`` (the paper's sign convention, module docstring).
    P : (3, 3, 3) their posterior covariances.
    Kc : (3, 3, 2) the cached steady-state gains (angle and rate columns) per angle.
    meta : (3, 5) per angle: converged (1/0), the ``dt`` and the measurement-pattern code of the
        cached gain, initialised (1/0), time of consecutive innovation-gate rejections (s).
    last_time_ns : time of the last sample, ns; None before the first block.
    heading : whether the run has a heading (decided by the first block).
    mag_ref : the reference field norm of the field-norm gate, µT (the calibration's, else the
        median norm of the first block); None without a magnetometer.
    """

    acc_x: np.ndarray
    acc_p: np.ndarray
    gyr_x: np.ndarray
    gyr_p: np.ndarray
    X: np.ndarray
    P: np.ndarray
    Kc: np.ndarray
    meta: np.ndarray
    last_time_ns: int | None
    heading: bool
    mag_ref: float | None

    @classmethod
    def new(cls, heading: bool, mag_ref: float | None) -> PaperState:
        """The state before the first sample (the kernels initialise from the first sample)."""
        z = np.zeros
        return cls(
            z(3), z(1), z(3), z(1), z((3, 3)), z((3, 3, 3)), z((3, 3, 2)), z((3, 5)), None, heading, mag_ref
        )

    def copy(self) -> PaperState:
        """A deep copy (fresh arrays for the kernels to update)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return replace(self, **{k: v.copy() for k, v in values.items() if isinstance(v, np.ndarray)})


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


def _assemble(
    inputs,
    params,
    heading,
    out_x,
    out_var,
    innov,
    sing,
    acc_f,
    acc_in,
    acc_pv,
    gyr_f,
    gyr_in,
    gyr_pv,
    acc_ok,
    disturbed,
    rej,
) -> Orientation:
    var = out_var.copy()
    if not heading:
        var[:, 2] = np.nan
    sigma_deg = np.rad2deg(np.sqrt(var))
    q, eul, cov, bias = _output_kernel(out_x, var)
    b_euler = -out_x[:, :, 2]
    diagnostics = {
        "acc_filtered_mps2": acc_f,
        "acc_innovation_mps2": acc_in,
        "acc_error_var_mps2_2": acc_pv,
        "gyr_filtered_rad_s": gyr_f,
        "gyr_innovation_rad_s": gyr_in,
        "gyr_error_var_rad2_s2": gyr_pv,
        "angle_innovation_rad": innov,
        "euler_rate_rad_s": -out_x[:, :, 1],
        "euler_bias_rad_s": b_euler,
    }
    flags = {
        FLAG_ACC_REJECTED: ~acc_ok,
        FLAG_MAG_DISTURBED: disturbed,
        FLAG_SINGULAR_ZONE: sing,
        FLAG_INNOVATION_REJECTED: rej,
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


#: Samples per chunk of the two-thread pipeline of :func:`run_paper_online`.
PIPELINE_CHUNK = 65536
#: Run the pipeline's side stages in a worker thread: None = when the machine has two or more CPUs.
PIPELINE_THREADS: bool | None = None
_POOL: dict = {}


def _worker():
    """The pipeline's worker thread (one per process: a forked child makes its own)."""
    from concurrent.futures import ThreadPoolExecutor

    pid = os.getpid()
    if _POOL.get("pid") != pid:
        _POOL["pid"] = pid
        _POOL["pool"] = ThreadPoolExecutor(max_workers=1, thread_name_prefix="omotion-pipeline")
    return _POOL["pool"]


def _pipeline(n: int, stage1, stage3, out, threads: bool | None = None) -> None:
    """Run ``stage1(a, b)``, ``stage3(a, b)``, ``out(a, b)`` over consecutive chunks, in this order.

    ``stage1`` and ``stage3`` are sequential recursions (each continues its own state from chunk
    to chunk); ``stage3`` needs the chunk's ``stage1``; ``out`` needs only the chunk's ``stage3``.
    With two or more CPUs the main thread runs ``stage3`` on chunk i (then ``out`` on the first
    quarter of chunk i−1, to balance the load) while a worker thread runs ``stage1`` on chunk i+1
    and ``out`` on the rest of chunk i−1 (the kernels release the GIL). Every kernel
    sees the same data in the same order either way, so the result does not depend on it.
    """
    if threads is None:
        threads = PIPELINE_THREADS if PIPELINE_THREADS is not None else (os.cpu_count() or 1) > 1
    bounds = [(a, min(a + PIPELINE_CHUNK, n)) for a in range(0, n, PIPELINE_CHUNK)] or [(0, 0)]
    if not threads or len(bounds) == 1:
        for a, b in bounds:
            stage1(a, b)
            stage3(a, b)
            out(a, b)
        return

    def side(i: int) -> None:
        if i + 1 < len(bounds):
            stage1(*bounds[i + 1])
        if i > 0:
            out(split(i - 1), bounds[i - 1][1])

    def split(i: int) -> int:  # the main thread takes the first quarter of a chunk's outputs
        a, b = bounds[i]
        return a + (b - a) // 4

    pool = _worker()
    stage1(*bounds[0])
    for i, (a, b) in enumerate(bounds):
        job = pool.submit(side, i)
        try:
            stage3(a, b)
            if i > 0:
                out(bounds[i - 1][0], split(i - 1))
        finally:
            job.result()
    out(*bounds[-1])


def run_paper_online(
    inputs: FusionInputs, params: PaperParams, state: PaperState | None = None
) -> tuple[Orientation, PaperState]:
    """Fast path (numba) of the paper's method; returns the result and the state to continue with."""
    heading = has_heading(inputs, state)
    mag_ref = state.mag_ref if state is not None else _mag_reference_ut(inputs)
    st = state.copy() if state is not None else PaperState.new(heading, mag_ref)
    init = state is None
    dt = split_dt(inputs, st.last_time_ns)
    n = len(dt)
    use = bool(heading and inputs.mag is not None)
    mag = np.ascontiguousarray(inputs.mag, dtype=float) if use else np.zeros((1, 3))
    ra, rr, init_sig = _noise(params, heading)
    # outputs allocated by numpy (large arrays get transparent huge pages), filled by the kernel
    e = np.empty
    quat, eul, sig, bias = e((n, 4)), e((n, 3)), e((n, 3)), e((n, 3))
    cov = e((n, 3, 3))
    acc_f, acc_in, gyr_f, gyr_in = e((n, 3)), e((n, 3)), e((n, 3)), e((n, 3))
    acc_pv, gyr_pv = e(n), e(n)
    innov, rate, ebias = e((n, 3)), e((n, 3)), e((n, 3))
    f_acc, f_mag, f_sing, f_rej, f_eul = (e(n, dtype=bool) for _ in range(5))
    acc = np.ascontiguousarray(inputs.acc, dtype=float)
    gyr = np.ascontiguousarray(inputs.gyr, dtype=float)
    c1 = (
        STANDARD_GRAVITY,
        float(params.acc_rejection_mps2),
        float(mag_ref) if mag_ref else 0.0,
        float(params.mag_rejection_pct),
        params.acc_noise_mps2**2,
        params.acc_process_mps2_sqrt_s**2,
        params.gyr_noise_rad_s**2,
        params.gyr_process_rad_s_sqrt_s**2,
        st.acc_x,
        st.acc_p,
        st.gyr_x,
        st.gyr_p,
    )
    c3 = (
        ra,
        rr,
        params.rate_walk_rad_s_sqrt_s**2,
        params.bias_walk_rad_s_sqrt_s**2,
        float(np.cos(np.deg2rad(params.singular_pitch_deg))),
        float(np.cos(np.deg2rad(params.noise_scaling_pitch_deg))),
        float(params.gate_sigma),
        float(params.gate_recovery_s),
        init_sig,
        st.X,
        st.P,
        st.Kc,
        st.meta,
    )
    sing_rad = float(np.deg2rad(EULER_SINGULAR_PITCH_DEG))

    def stage1(a: int, b: int) -> None:  # the measured angles go to innov, overwritten by stage 3
        _stage1_kernel(
            acc[a:b],
            gyr[a:b],
            mag[a:b] if use else mag,
            use,
            dt[a:b],
            init and a == 0,
            *c1,
            acc_f[a:b],
            acc_in[a:b],
            acc_pv[a:b],
            gyr_f[a:b],
            gyr_in[a:b],
            gyr_pv[a:b],
            innov[a:b],
            f_acc[a:b],
            f_mag[a:b],
        )

    def stage3(a: int, b: int) -> None:  # angle states to eul, variances to sig (made outputs below)
        _angle_kernel(
            f_acc[a:b],
            f_mag[a:b],
            gyr_f[a:b],
            dt[a:b],
            *c3,
            innov[a:b],
            eul[a:b],
            sig[a:b],
            rate[a:b],
            ebias[a:b],
            f_sing[a:b],
            f_rej[a:b],
        )

    def out(a: int, b: int) -> None:
        _output_chunk_kernel(
            eul[a:b], sig[a:b], ebias[a:b], heading, sing_rad, quat[a:b], cov[a:b], bias[a:b], f_eul[a:b]
        )

    _pipeline(n, stage1, stage3, out)
    if n:
        st = replace(st, last_time_ns=int(inputs.time_ns[-1]))
    diagnostics = {
        "acc_filtered_mps2": acc_f,
        "acc_innovation_mps2": acc_in,
        "acc_error_var_mps2_2": acc_pv,
        "gyr_filtered_rad_s": gyr_f,
        "gyr_innovation_rad_s": gyr_in,
        "gyr_error_var_rad2_s2": gyr_pv,
        "angle_innovation_rad": innov,
        "euler_rate_rad_s": rate,
        "euler_bias_rad_s": ebias,
    }
    flags = {
        FLAG_ACC_REJECTED: f_acc,
        FLAG_MAG_DISTURBED: f_mag,
        FLAG_SINGULAR_ZONE: f_sing,
        FLAG_INNOVATION_REJECTED: f_rej,
        FLAG_EULER_SINGULAR: f_eul,
    }
    o = Orientation(
        filter=NAME,
        time_ns=np.asarray(inputs.time_ns),
        quat=quat,
        euler_deg=eul,
        sigma_deg=sig,
        cov_rad2=cov,
        gyro_bias_rad_s=bias,
        flags=flags,
        diagnostics=diagnostics,
        heading_available=heading,
        params=asdict(params),
    )
    return o, st


def run_paper(inputs: FusionInputs, params: PaperParams) -> Orientation:
    """The paper's method over a whole recording (fast path)."""
    return run_paper_online(inputs, params, None)[0]


# ------------------------------------------------------------------------------------------------
# the reference: filterpy KalmanFilter, one sample at a time
# ------------------------------------------------------------------------------------------------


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
    return _assemble(
        inputs,
        params,
        heading,
        out_x,
        out_var,
        innov,
        sing,
        acc_f,
        acc_in,
        acc_pv,
        gyr_f,
        gyr_in,
        gyr_pv,
        acc_ok,
        disturbed,
        rej,
    )


SPEC = register(
    FilterSpec(
        name=NAME,
        run=run_paper,
        params_type=PaperParams,
        description="the paper's method: noise filtering, tilt compensation (eq. 5), "
        "per-angle Kalman stage A=[1 -dt 0;0 1 0;0 0 1], C=[1 0 0;0 1 1]",
        run_online=run_paper_online,
        state_type=PaperState,
    )
)
register_alias(OLD_NAME, NAME)
