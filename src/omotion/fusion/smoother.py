"""Offline optimal orientation: an error-state quaternion Kalman filter and its RTS smoother.

``smoother`` runs the filter forward over the whole recording and then a Rauch–Tung–Striebel pass
backward, so every estimate uses the past and the future; ``ekf`` is the forward pass alone (the
same two passes, composed the same way, without the backward smoothing).

Model (all choices documented here, parameters in :class:`SmootherParams`)
---------------------------------------------------------------------------
* Nominal state: quaternion ``q`` (wxyz, sensor → ENU) and gyro bias ``b`` (rad/s, sensor frame).
  Error state ``x = [δθ, δb]`` (6): ``δθ`` a small rotation in the **earth** frame,
  ``q_true = exp(δθ) ⊗ q``, ``b_true = b + δb``. With the earth-frame error the attitude block of
  the transition is the identity: ``F = [[I, -R dt], [0, I]]`` (``R`` the rotation matrix of ``q``).
* Propagation with the bias-corrected gyro, ``q ← q ⊗ exp((ω - b) dt)``. Process noise per step:
  angle ``(n_g² + k_ω² |ω|²) dt`` on each axis (gyro noise density ``n_g``, plus a rate-proportional
  term ``k_ω`` for scale-factor and misalignment errors, which the white-noise model does not cover
  in fast rotation), bias random walk ``n_b² dt``.
* Accelerometer measurement: the **gyro-compensated centred average** of the specific force over
  ``acc_smooth_window_s`` (offline, so the window reaches into the future). The gyro (minus the
  median rate at rest) is integrated to relative orientations, every acc sample is rotated into
  that common frame, averaged, and rotated back to the sample's frame: gravity is fixed in that
  frame and stays, the linear acceleration averages out because the velocity stays bounded (the
  principle of VQF's inertial-frame low-pass, here non-causal). On BROAD this lowers the
  inclination RMSE from 0.61° to 0.52° (all 14 trials, same other parameters). The earth-frame
  direction of that vector, ``R a/|a| ≈ e_z + e_z × δθ``, observes ``δθ_x, δθ_y`` only (two
  scalar updates). Its noise is the sensor noise at rest and, in motion, sensor noise plus the
  residual linear acceleration, σ² = ``acc_motion_ms2``² + (``acc_lever_arm_m``·|ω|²)² + local
  mean of ``(|a| - g)²`` over ``acc_level_window_s`` (the centripetal acceleration of a sensor off
  the rotation axis, and the measured local level of translation), treated as coloured noise of
  correlation time ``acc_motion_corr_s``: a white-noise filter fed correlated errors at every
  sample would count them as independent, so the per-sample variance is multiplied by ``2τ/dt``
  (the number of samples per correlation time, the equivalent-information rule). The variance
  also grows with ``(|a| - g)²`` of the sample, and the update is skipped beyond
  ``acc_reject_ms2``. ``acc_rejected`` flags the samples whose *raw* specific force departs from
  g by more than ``acc_reject_ms2`` (tapping, impacts, fast translation); with smoothing they
  still enter the window averages (leaving them out would bias the mean of the linear
  acceleration). ``g`` is the median raw ``|a|`` at rest in the recording itself.
* Magnetometer: the angle of the horizontal part of the field, rotated to the earth frame with
  the current estimate, against north: ``ν = atan2(m_E, m_N)``. Its exact Jacobian is
  ``∂ν/∂δθ = (-m_U m_E/h², -m_U m_N/h², 1)``: a tilt error leaks the vertical field into the
  horizontal one (×tan(dip), 2.6 at BROAD's 69°). Two passes use it differently:
  *heading-only* observes ``δθ_z`` alone and adds the tilt part as measurement variance
  ``hₜᵀ P_tt hₜ`` (a disturbed or badly calibrated field cannot tilt the inclination); *coupled*
  uses the full Jacobian (consistent heading, but magnetometer errors then reach the tilt).
  Noise: ``mag_noise_ut`` over the horizontal field strength (rad), coloured with ``mag_corr_s``
  as for the acc. A sample is *disturbed* (``mag_disturbed``, update skipped) when its norm or dip
  differs from the session's reference by more than ``mag_norm_tol_ut`` / ``mag_dip_tol_deg``;
  inside the tolerance its variance is inflated smoothly. The reference is
  ``FusionInputs.mag_field_ut / mag_dip_deg`` when a calibration gives them, otherwise the median
  norm and median dip (from acc and mag, which needs no orientation) over the detected rest
  samples (all samples if there are none).
* Two passes, composed: the result takes the **inclination** of a pass that ignores the
  magnetometer (acc and gyro only, so no field error can reach it; with its own acc motion terms
  ``tilt_acc_*``: no rate term, 0.15 m/s², which lowers the BROAD inclination from 0.52° to 0.49°
  and the product simulator's from 0.97° to 0.76° over six motions, heading unchanged) and the
  **heading** (rotation about up) of the coupled pass, ``q = Rz(φ) ⊗ q_tilt`` with φ the rotation about up of
  ``q_coupled ⊗ q_tilt⁻¹`` (:func:`compose_heading_tilt`); the covariance takes the tilt
  variances of the first, the heading variance and the correlations of the second. On the 14
  shared BROAD trials this beats either pass alone (mean total RMSE 1.30° against 1.41° for the
  coupled and 1.48° for the heading-only single pass with the same parameters; heading 1.12°
  against 1.34° for heading-only, inclination 0.52° against 0.70° for coupled). It costs a second
  pass (time ×2). Flags and diagnostics of the magnetometer come from the coupled pass,
  ``acc_rejected`` from the tilt pass. The heading-only mode stays available in the kernels
  (``P_MAG_TILT_COUPLING`` = 0) and is tested against the reference.
* Rest: a centred window (``rest_window_s``) with low gyro and acc spread and low rotation rate.
  At rest the acc noise is the sensor noise alone and a zero-rate update ``ω_meas = b + n``
  tightens the bias.
* Epochs (multi-rate): the nominal quaternion is integrated at every sample, but the covariance
  prediction and the measurement updates happen once per *epoch* of ``update_period_s`` (0.1 s:
  10 samples at 100 Hz, 29 at BROAD's 286 Hz), each with the information of every sample of its
  epoch: the acc and heading innovations of the samples (computed with each sample's own nominal
  attitude) are averaged with weights 1/variance and the update uses the variance 1/Σ(1/variance);
  the rest samples' zero-rate measurements likewise; the transition over the epoch is the exact
  product of the per-sample ones, ``[[I, -Σ R dt], [0, I]]``, and the process noise their sum (the
  bias walk's effect on the angle inside one 0.1 s epoch, q_b·T³/3 ≈ 3·10⁻¹³ rad², 0.03 % of the
  gyro noise's, is neglected). The measurements are 2 s
  averages or carry coloured noise of 2 s, so 10 updates per second lose nothing measurable: on the
  14 shared BROAD trials the mean RMSEs are the same to 0.002° for 0.01-0.2 s epochs and per sample
  (``update_period_s = 0``, which is exactly the per-sample filter). It makes the two passes 3x
  faster (1.13 → 0.38 s per 1 M samples at 100 Hz, 0.05 s epochs): the 6×6 covariance work, the
  backward pass's adjoint and the stored records shrink by the epoch length. Between epochs the
  smoothed correction (relative to the forward pass's nominal
  quaternion), the bias and the covariance are interpolated linearly.
* Smoother: the error-state Rauch–Tung–Striebel smoother, computed in its modified
  Bryson–Frazier (information) form, which needs no matrix inverse: the forward pass stores the
  filtered state, covariance and every scalar update's gain, innovation and ``1/s``; the backward
  pass runs the adjoint recursion ``λ, Λ`` through the updates and the transitions and gives
  ``δ_k = -P_{k|k} λ_k`` (then ``q_{k|N} = exp(δ_θ) ⊗ q_{k|k}``, ``b_{k|N} = b_{k|k} + δ_b``) and
  ``P_{k|N} = P_{k|k} - P_{k|k} Λ_k P_{k|k}``. For the linearised model this equals the classic RTS
  (``C = P_{k|k} Fᵀ P_{k+1|k}⁻¹``); the numpy reference implements the classic form and the tests
  compare the two (they differ by ~1e-5 rad, the second-order terms of composing corrections).
* Outputs: ``cov_rad2`` the attitude block of the (smoothed) covariance, earth frame, rad²;
  ``sigma_deg`` roll/pitch/yaw 1σ from ``J cov Jᵀ`` with ``J`` the Jacobian of the z-y'-x''
  angles with respect to an earth-frame small rotation (exact to first order; it diverges at
  |pitch| → 90°, where Euler angles are not meaningful). Flags ``mag_disturbed``,
  ``acc_rejected``, ``rest``; diagnostics the acc and mag innovations and the dip deviation.
* Initialisation: tilt from the mean acc of the first ``init_window_s``, heading from the mean
  mag (TRIAD); bias zero; covariance ``init_angle_sigma_deg``, ``gyr_bias_init_rad_s``. The
  smoother corrects the start from later data.
* Without a magnetometer the filter is 6-D: yaw is not observable, ``euler_deg[:, 2]`` is NaN and
  ``heading_available`` False (the quaternion still carries an arbitrary heading, 0 at the start).

The hot loops are numba kernels in :mod:`omotion.fusion._smoother_kernels` (``cache=True``,
``nogil=True``); the same algorithm written sample by sample in numpy is
:mod:`omotion.fusion.reference_ekf`. Speed: the forward pass stores per epoch only what the
backward pass reads (the covariance as its upper triangle and the scalar-update gains in float32),
per sample the nominal quaternion and the flags; on recordings of at least
``_PARALLEL_MIN_SAMPLES`` samples and with ≥ 2 CPUs the two independent passes (forward +
backward each) run in two threads, and so do the two halves of the composition; the result is
identical to the sequential run (tested). The preparation is fused into numba passes too (acc
variance and flags: ``acc_var_kernel``, field norm and dip: ``mag_ref_kernel``; their numpy
versions are ``_acc_var_numpy``, ``_mag_ref_numpy``), the acc smoothing runs in a second thread
beside the field references, and the backward pass writes the smoothed q, b over the filtered ones.

Uncertainty calibration (``sigma_scale`` and the σ rule)
--------------------------------------------------------
The filter's own covariance was 2-3x too wide on BROAD (2σ of the total error 3.6-8.2x the median
error, 100 % of movement samples inside 2σ on 13 of 14 trials). The reported covariance is
multiplied by ``sigma_scale``² (0.58, one global factor chosen on the 14 shared BROAD trials: the
smallest with ≥ 90 % of the movement samples inside 2σ_total on every trial but one). That single
factor fits the heading but not the tilt: the tilt σ of the tilt pass reflects at rest only the
white acc noise (not the accelerometer's calibration error, nor a linear acceleration the 2 s
average keeps), and on held-out BROAD trials the bench's total coverage fell to 84.5 % (19-65 %
on four). So the σ rule of :mod:`omotion.fusion.uncertainty` follows, applied after
``sigma_scale``: the heading σ × ``sigma_heading_scale`` (1.05) and the tilt σ ×
``sigma_tilt_scale`` (3.25), each chosen on its own component's 2σ coverage (heading error within
2σ_heading, inclination error within 2σ_tilt) of the 14 shared BROAD trials by a band rule
(91-97 %, the worst trial ignored). Two tuned numbers; estimates unchanged (tested bit for bit).
Leave-one-trial-out on the shared trials (both scales fitted on 13, the 14th scored; the
fitted values move by ≤ 0.05 and 0.25 between folds): the bench's total coverage is ≥ 97 % on
every trial but 27 (the phone fixed to the sensor: 0 %), against 90.0-100 % with
``sigma_scale`` alone; per component, the heading coverage ≥ 93.5 % on 12 (trial 10 89.1 %) and the
inclination coverage 90.9-98.5 % on 12 (trial 14 86.4 %; 27 90.2 %). The total coverage exceeds
98 % on 11 of those 13 trials: a σ calibrated per angle puts the total above 95 % by construction
(the bound ``2·sqrt(trace)`` of a two-component error, see the uncertainty module), so its
90-98 % band cannot be met on every trial without under-stating one component. A residual term
(heading σ grown by the local RMS of the magnetometer heading residual) and an adaptive scaling by
the normalised innovation squared (``acc_nis``, ``mag_nis`` in the diagnostics: per-trial medians
over 30 s windows 0.00-0.15, the coloured-noise inflation makes them small everywhere) were
measured and did not help on these trials (residual term gain 0.2: heading coverage of trial 10
89.1 → 87.8 %, totals 96.4-100 %; scaling by the windowed NIS: total coverage 5-90 %); the
residual term is kept, off (``sigma_residual_gain = 0``).
On the product simulator with a calibrated device the rule raises the total coverage from
62-89 % to 92-100 % on fast-rotation and arm-raise sessions, but knee-flexion stays at 62-64 % and
slow-rotation at 84-86 % (errors the filter does not model: a sustained centripetal acceleration, a
1 % gyro scale error). Table and commands: ``docs/decisions.md`` ("issue 12 item 3"),
``benchmarks/bench_sigma.py``.

Known limits (measured on the 14 shared BROAD trials): where the magnetometer is biased in a way
no disturbance test sees (trial 27, a phone beside the sensor: a hard-iron offset for the whole
trial, heading error 5.8°) the σ is far too small: calibrate the magnetometer of such sessions.
The two passes cost twice the CPU time of one (they run in two threads on long recordings).

Length (issue 10 item 9: 1,213 lines, kept whole on purpose; about 990 before the σ rule of
:mod:`omotion.fusion.uncertainty` was wired in and ``ruff format`` put long argument lists one per
line): ~150 lines are this model description and ~140 :class:`SmootherParams`' documented fields;
the numba kernels are already apart (:mod:`omotion.fusion._smoother_kernels`). What remains is the
kernels' one driver (input preparation, the packed arrays, the two passes, the σ output), which
shares :class:`Prepared`'s layout with every function here.
"""

from __future__ import annotations

import dataclasses
import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ..conventions import (
    DEG,
    STANDARD_GRAVITY,
    quat_conj,
    quat_from_euler,
    quat_mul,
    quat_normalize,
    quat_to_euler,
    xyzw_to_wxyz,
)
from ..errors import FusionError
from ..records import Orientation
from . import _smoother_kernels as K
from .base import FilterSpec, FusionInputs, register
from .flags import FLAG_ACC_REJECTED, FLAG_MAG_DISTURBED, FLAG_REST
from .uncertainty import SigmaModelParams, apply_sigma_model

__all__ = [
    "SmootherParams",
    "run_smoother",
    "forward_filter",
    "prepare",
    "euler_sigma_deg",
    "compose_heading_tilt",
    "sigma_model",
]


@dataclass(frozen=True)
class SmootherParams:
    """Parameters of the error-state Kalman filter / RTS smoother (one set for every recording).

    Attributes
    ----------
    gyr_noise_density_rad_s_sqrt_hz
        Gyro white noise density, rad/s/√Hz (angle random walk).
    gyr_rate_noise_sqrt_s
        Extra angle random walk per unit rotation rate, √s (rad/√s per rad/s): scale-factor and
        axis-misalignment errors during fast rotation.
    gyr_bias_walk_rad_s_sqrt_s
        Gyro bias random walk, rad/s/√s.
    gyr_bias_init_rad_s
        1σ of the initial bias, rad/s.
    acc_noise_ms2
        Accelerometer white noise, 1σ per sample, m/s² (what remains at rest).
    acc_motion_ms2
        1σ of the linear acceleration in motion, m/s².
    acc_motion_corr_s
        Correlation time of the linear acceleration, s.
    acc_lever_arm_m
        Typical distance of the sensor from the centre of rotation, m: the centripetal
        acceleration ``r |ω|²`` is added to the linear-acceleration σ in motion.
    acc_smooth_window_s
        Window of the gyro-compensated centred average of the specific force used as the acc
        measurement, s (0: the raw samples). See the module docstring.
    acc_level_window_s
        Centred window over which the local linear-acceleration level is measured as the mean of
        ``(|a| - g)²`` (the vertical part; the horizontal part is assumed as large), s.
    acc_reject_ms2
        ``||a| - g|`` above which the acc sample is not used (flag ``acc_rejected``), m/s².
    acc_dev_scale_ms2
        Scale of the smooth variance inflation ``1 + ((|a| - g)/scale)²``, m/s².
    tilt_acc_motion_ms2, tilt_acc_lever_arm_m
        ``acc_motion_ms2`` (m/s²) and ``acc_lever_arm_m`` (m) of the tilt pass (the pass whose inclination is
        the result). Its measurement is the gyro-compensated average, in which the centripetal and
        tangential acceleration of a sensor on a rigid segment average out (the velocity stays
        bounded), so it has no rate term and a smaller motion level; the coupled pass keeps the
        larger ones, which set how far its heading trusts its magnetometer-coupled tilt (module
        docstring, two passes).
    mag_noise_ut
        1σ of the magnetometer error (noise and residual calibration error) per sample, µT.
    mag_corr_s
        Correlation time of the magnetometer error, s.
    mag_norm_tol_ut
        Field-norm deviation from the reference above which a sample is disturbed, µT.
    mag_dip_tol_deg
        Dip deviation from the reference above which a sample is disturbed, degrees.
    mag_min_horizontal_ut
        Horizontal field below which the heading update is skipped, µT.
    rest_window_s
        Length of the centred window of the rest detector, s.
    rest_gyr_std_rad_s
        Maximum norm of the per-axis gyro standard deviations in the window, rad/s.
    rest_gyr_max_rad_s
        Maximum norm of the window's mean rotation rate (bias included), rad/s.
    rest_acc_std_ms2
        Maximum norm of the per-axis acc standard deviations in the window, m/s².
    init_window_s
        Averaging window of the initial acc/mag, s.
    init_angle_sigma_deg
        1σ of the initial attitude error on each axis, degrees.
    update_period_s
        Period of the covariance prediction and measurement updates, s: epochs of
        ``max(1, round(update_period_s · fs))`` samples, each update with the information of every
        sample of its epoch (the quaternion is still integrated at every sample). 0: every sample.
    sigma_scale
        Dimensionless calibration factor of the reported uncertainty: ``cov_rad2`` is the filter's
        covariance × ``sigma_scale``², ``sigma_deg`` × ``sigma_scale``. The estimates do not depend
        on it. Why a factor: the Kalman gain depends only on the *ratios* of the noise terms, and
        scaling every variance (Q, R, P0) by c² scales the covariance by c² and leaves the gain
        and every estimate unchanged; the motion noise terms (rate-proportional gyro error,
        coloured linear acceleration, magnetometer error) were chosen for accuracy, which fixes
        their ratios but not their common level, and at that level the covariance is 2-3x too
        wide (2σ 4-8x the median error on BROAD). The value is chosen, not derived: see the
        module docstring (uncertainty calibration).
    sigma_heading_scale, sigma_tilt_scale
        The σ rule applied after ``sigma_scale`` (:mod:`omotion.fusion.uncertainty`, whose
        :class:`~omotion.fusion.uncertainty.SigmaModelParams` has these without the prefix):
        dimensionless factors on the heading σ and on the tilt σ, chosen apart (the heading one on
        the heading coverage, the tilt one on the inclination coverage). Estimates do not depend on
        them; 1, 1 with ``sigma_residual_gain`` 0 is the filter's covariance × ``sigma_scale``².
    sigma_residual_gain, sigma_residual_lowpass_s, sigma_residual_window_s
        Heading σ added per unit of the session's magnetometer heading residual level
        (dimensionless; 0: off), the residual's low-pass length and its RMS window (s). Off by
        default: it did not help on the shared BROAD trials (module docstring).
    """

    gyr_noise_density_rad_s_sqrt_hz: float = 1.0e-4
    gyr_rate_noise_sqrt_s: float = 0.003
    gyr_bias_walk_rad_s_sqrt_s: float = 3.0e-5
    gyr_bias_init_rad_s: float = 0.02
    acc_noise_ms2: float = 0.05
    acc_motion_ms2: float = 0.5
    acc_motion_corr_s: float = 0.5
    acc_lever_arm_m: float = 0.1
    acc_smooth_window_s: float = 2.0
    acc_level_window_s: float = 1.0
    acc_reject_ms2: float = 3.0
    acc_dev_scale_ms2: float = 3.0
    tilt_acc_motion_ms2: float = 0.15
    tilt_acc_lever_arm_m: float = 0.0
    mag_noise_ut: float = 1.0
    mag_corr_s: float = 2.0
    mag_norm_tol_ut: float = 4.0
    mag_dip_tol_deg: float = 5.0
    mag_min_horizontal_ut: float = 2.0
    rest_window_s: float = 0.5
    rest_gyr_std_rad_s: float = 0.01
    rest_gyr_max_rad_s: float = 0.05
    rest_acc_std_ms2: float = 0.2
    init_window_s: float = 0.1
    init_angle_sigma_deg: float = 10.0
    update_period_s: float = 0.1
    sigma_scale: float = 0.58
    sigma_heading_scale: float = 1.05
    sigma_tilt_scale: float = 3.25
    sigma_residual_gain: float = 0.0
    sigma_residual_lowpass_s: float = 5.0
    sigma_residual_window_s: float = 10.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
                raise FusionError(
                    "invalid parameter",
                    where=f"SmootherParams.{f.name}",
                    expected="a finite number",
                    found=repr(v),
                )
            zero_ok = f.name in (
                "gyr_rate_noise_sqrt_s",
                "acc_motion_ms2",
                "gyr_bias_walk_rad_s_sqrt_s",
                "acc_lever_arm_m",
                "acc_smooth_window_s",
                "update_period_s",
                "tilt_acc_motion_ms2",
                "tilt_acc_lever_arm_m",
                "sigma_residual_gain",
            )
            if v < 0 or (v == 0 and not zero_ok):
                raise FusionError(
                    "invalid parameter",
                    where=f"SmootherParams.{f.name}",
                    expected=">= 0" if zero_ok else "> 0",
                    found=repr(v),
                )


# --------------------------------------------------------------------------------------------------
# Preparation (vectorised numpy, shared by the fast kernel and the slow reference)
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Prepared:
    """Everything the kernels need, derived once from the inputs and the parameters.

    ``acc`` (N, 3) the acc measurement (gyro-compensated average when smoothing); ``acc_var`` (N,)
    variance of the acc direction per sample, rad² (inf = not used); ``acc_rejected`` (N,) the
    samples flagged (raw specific force away from g, or not used); ``rest`` (N,)
    bool; ``mag`` (N, 3) µT with NaN rows where absent; ``prm`` the packed kernel parameters;
    ``q0`` (4,), ``b0`` (3,), ``P0`` (6, 6) the initial state; ``gravity_ms2``, ``mag_norm_ut``,
    ``mag_dip_deg`` the references used.
    """

    gyr: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    dt: np.ndarray
    acc_var: np.ndarray
    rest: np.ndarray
    prm: np.ndarray
    q0: np.ndarray
    b0: np.ndarray
    P0: np.ndarray
    has_mag: bool
    gravity_ms2: float
    mag_norm_ut: float
    mag_dip_deg: float
    acc_rejected: np.ndarray | None = None
    epoch: int = 1
    acc_var_tilt: np.ndarray | None = None


def _window_std(x: np.ndarray, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Centred moving mean and per-axis std of (N, 3) over ``w`` samples (edges use what exists)."""
    n = len(x)
    c1 = np.vstack([np.zeros((1, 3)), np.cumsum(x, axis=0)])
    c2 = np.vstack([np.zeros((1, 3)), np.cumsum(x * x, axis=0)])
    half = w // 2
    lo = np.clip(np.arange(n) - half, 0, n)
    hi = np.clip(np.arange(n) + half + 1, 0, n)
    cnt = (hi - lo)[:, None].astype(float)
    mean = (c1[hi] - c1[lo]) / cnt
    var = np.maximum((c2[hi] - c2[lo]) / cnt - mean * mean, 0.0)
    return mean, np.sqrt(var)


def _moving_mean(x: np.ndarray, w: int) -> np.ndarray:
    """Centred moving mean of (N,) over ``w`` samples (edges use what exists)."""
    n = len(x)
    c1 = np.concatenate([[0.0], np.cumsum(x)])
    idx = np.arange(n)
    lo = np.clip(idx - w // 2, 0, n)
    hi = np.clip(idx + w // 2 + 1, 0, n)
    return (c1[hi] - c1[lo]) / (hi - lo)


def detect_rest(
    gyr: np.ndarray, acc: np.ndarray, sample_rate_hz: float, params: SmootherParams
) -> np.ndarray:
    """(N,) bool: samples at rest (centred window of ``params.rest_window_s``; numba kernel).

    Not :func:`omotion.calibration.gyro.detect_rest`, on purpose: that one keeps only sure rest runs
    (at least 1 s, edges trimmed) to average a bias over; this one flags every sample for the
    zero-rate update and the acc noise level, short pauses included (see that function's Notes for
    the measured disagreement).
    """
    w = max(3, int(round(params.rest_window_s * sample_rate_hz)))
    out = np.empty(len(gyr), dtype=np.bool_)
    K.rest_kernel(
        np.ascontiguousarray(gyr, dtype=float),
        np.ascontiguousarray(acc, dtype=float),
        w // 2,
        params.rest_gyr_std_rad_s,
        params.rest_gyr_max_rad_s,
        params.rest_acc_std_ms2,
        out,
    )
    return out


def detect_rest_numpy(
    gyr: np.ndarray, acc: np.ndarray, sample_rate_hz: float, params: SmootherParams
) -> np.ndarray:
    """Vectorised numpy version of :func:`detect_rest` (the reference the tests compare with)."""
    w = max(3, int(round(params.rest_window_s * sample_rate_hz)))
    gm, gs = _window_std(gyr - np.median(gyr, axis=0), w)
    _, as_ = _window_std(acc - np.median(acc, axis=0), w)
    gm = gm + np.median(gyr, axis=0)
    return (
        (np.linalg.norm(gs, axis=1) < params.rest_gyr_std_rad_s)
        & (np.linalg.norm(gm, axis=1) < params.rest_gyr_max_rad_s)
        & (np.linalg.norm(as_, axis=1) < params.rest_acc_std_ms2)
    )


def smooth_acc(
    gyr: np.ndarray,
    acc: np.ndarray,
    dt: np.ndarray,
    rest: np.ndarray,
    use: np.ndarray,
    sample_rate_hz: float,
    window_s: float,
) -> np.ndarray:
    """Gyro-compensated centred average of the specific force (numba kernel).

    Parameters
    ----------
    gyr : (N, 3) rad/s; acc : (N, 3) m/s²; dt : (N,) s; rest : (N,) bool (its median gyro is the
    bias removed before integrating); use : (N,) bool, the samples that enter the averages;
    window_s : window length, s.

    Returns
    -------
    (N, 3) m/s², sensor frame of each sample; NaN rows where the window holds no usable sample.
    """
    bias = np.median(gyr[rest], axis=0) if rest.sum() >= 10 else np.zeros(3)
    half = max(0, int(round(0.5 * window_s * sample_rate_hz)))
    out = np.empty_like(acc)
    weight = np.empty(len(acc))
    K.acc_smooth_kernel(
        np.ascontiguousarray(gyr),
        np.ascontiguousarray(acc),
        np.ascontiguousarray(dt),
        np.ascontiguousarray(bias, dtype=float),
        np.ascontiguousarray(use, dtype=np.bool_),
        half,
        out,
        weight,
    )
    return out


def smooth_acc_numpy(gyr, acc, dt, bias, use, half):
    """Slow reference of the acc smoothing (scipy Rotation, explicit windows), for the tests."""
    from scipy.spatial.transform import Rotation

    n = len(acc)
    steps = Rotation.from_rotvec((gyr - bias) * dt[:, None])
    rots = [Rotation.identity()]
    for k in range(1, n):
        rots.append(rots[-1] * steps[k])
    ag = np.array([r.apply(a) for r, a in zip(rots, acc, strict=True)])
    out = np.full((n, 3), np.nan)
    for k in range(n):
        sl = slice(max(0, k - half), min(n, k + half + 1))
        u = use[sl]
        if u.any():
            out[k] = rots[k].inv().apply(ag[sl][u].mean(axis=0))
    return out


def _triad(acc: np.ndarray, mag: np.ndarray | None) -> np.ndarray:
    """Quaternion wxyz sensor → ENU from one acc (3,) and optionally one mag (3,) sample."""
    from scipy.spatial.transform import Rotation

    up = acc / np.linalg.norm(acc)
    if mag is not None and np.all(np.isfinite(mag)):
        east = np.cross(mag, up)
        if np.linalg.norm(east) > 1e-6 * np.linalg.norm(mag):
            east /= np.linalg.norm(east)
            north = np.cross(up, east)
            rot = np.vstack([east, north, up])  # rows: earth axes in sensor coordinates
            return xyzw_to_wxyz(Rotation.from_matrix(rot).as_quat())
    roll = math.atan2(up[1], up[2])
    pitch = math.atan2(-up[0], math.hypot(up[1], up[2]))
    return quat_from_euler(roll, pitch, 0.0)


def _rows_finite(a: np.ndarray) -> np.ndarray:
    """(N,) bool: rows of (N, 3) with three finite values (column-wise, much faster than
    ``isfinite(a).all(axis=1)`` on long arrays).
    """
    return np.isfinite(a[:, 0]) & np.isfinite(a[:, 1]) & np.isfinite(a[:, 2])


def _norm3(a: np.ndarray) -> np.ndarray:
    """(N,) Euclidean norm of the rows of (N, 3)."""
    return np.sqrt(a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1] + a[:, 2] * a[:, 2])


def _check_inputs(inputs: FusionInputs) -> int:
    n = len(inputs.time_ns)
    if n < 2:
        raise FusionError(
            "recording too short for the smoother",
            where="FusionInputs",
            expected="at least 2 samples",
            found=f"{n}",
        )
    for name in ("acc", "gyr") + (("mag",) if inputs.mag is not None else ()):
        a = getattr(inputs, name)
        if a.shape != (n, 3):
            raise FusionError(
                f"wrong shape of {name}", where="FusionInputs", expected=f"({n}, 3)", found=f"{a.shape}"
            )
    for name in ("acc", "gyr"):
        a = getattr(inputs, name)
        if np.isfinite(a).all():
            continue
        bad = ~_rows_finite(a)
        if bad.any():
            raise FusionError(
                f"non-finite {name} sample",
                where=f"sample {int(np.argmax(bad))}",
                expected="finite values",
                found=f"{int(bad.sum())} bad rows",
            )
    dt = np.asarray(inputs.dt_s, dtype=float)
    if dt.shape != (n,) or not (np.isfinite(dt).all() and (dt > 0).all()):
        raise FusionError(
            "invalid sample periods dt_s",
            where="FusionInputs",
            expected=f"({n},) positive finite seconds",
            found=f"shape {dt.shape}",
        )
    return n


def _acc_var_numpy(acc, gyr, rest, raw_reject, p: SmootherParams, g: float, fs: float, colour_a: float):
    """Vectorised numpy version of ``K.acc_var_kernel`` (the reference): returns the acc with NaN
    → 0 (N, 3), the direction variance (N,) rad² and the ``acc_rejected`` flags (N,).
    """
    n = len(acc)
    dev = _norm3(acc) - g
    w2 = np.einsum("ij,ij->i", gyr, gyr)
    wl = max(1, int(round(p.acc_level_window_s * fs)))
    lin2 = p.acc_motion_ms2**2 + (p.acc_lever_arm_m * w2) ** 2 + _moving_mean(dev * dev, wl)
    var_motion = (p.acc_noise_ms2**2 + lin2 * colour_a) * (1.0 + (dev / p.acc_dev_scale_ms2) ** 2)
    acc_var = np.where(rest, np.full(n, p.acc_noise_ms2**2), var_motion) / (g * g)
    # without smoothing a rejected sample is not used; with smoothing it is flagged, and its
    # window average is used unless that itself departs from g by more than acc_reject_ms2
    skip = np.abs(dev) > p.acc_reject_ms2
    if p.acc_smooth_window_s <= 0:
        skip |= raw_reject
    acc_var[skip | ~np.isfinite(acc_var)] = np.inf
    return np.where(np.isfinite(acc), acc, 0.0), acc_var, raw_reject | skip


def _mag_ref_numpy(acc, mag):
    """Vectorised numpy version of ``K.mag_ref_kernel``: field norm (N,) µT, dip (N,) degrees
    (meaningful where valid) and validity (N,).
    """
    an = _norm3(acc)
    mn = _norm3(mag)
    valid = np.isfinite(mn) & (mn > 0) & np.isfinite(an) & (an > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        am = acc[:, 0] * mag[:, 0] + acc[:, 1] * mag[:, 1] + acc[:, 2] * mag[:, 2]
        dip = np.degrees(np.arcsin(np.clip(-am / (an * mn), -1.0, 1.0)))
    return mn, dip, valid


def _field_refs(
    inputs: FusionInputs, acc: np.ndarray, mag: np.ndarray, rest: np.ndarray, has_mag: bool
) -> tuple[float, float]:
    """Reference field norm (µT) and dip (degrees): the calibration's if given, else the medians
    over the rest samples (all valid samples if fewer than 10 at rest); NaN without a magnetometer.
    """
    if not has_mag:
        return float("nan"), float("nan")
    n = len(acc)
    mn = np.empty(n)
    dip = np.empty(n)
    valid = np.empty(n, dtype=np.bool_)
    K.mag_ref_kernel(acc, mag, mn, dip, valid)  # one pass; numpy version: _mag_ref_numpy
    use = valid & rest if (valid & rest).sum() >= 10 else valid
    mag_norm = float(np.median(mn[use])) if inputs.mag_field_ut is None else float(inputs.mag_field_ut)
    mag_dip = float(np.median(dip[use])) if inputs.mag_dip_deg is None else float(inputs.mag_dip_deg)
    return mag_norm, mag_dip


def prepare(inputs: FusionInputs, params: SmootherParams) -> Prepared:
    """Derive the kernel inputs (rest flags, acc variances, references, initial state)."""
    n = _check_inputs(inputs)
    fs = float(inputs.sample_rate_hz)
    gyr = np.ascontiguousarray(inputs.gyr, dtype=float)
    acc = np.ascontiguousarray(inputs.acc, dtype=float)
    dt = np.ascontiguousarray(inputs.dt_s, dtype=float)
    mag_in = inputs.mag
    mag_ok = _rows_finite(np.asarray(mag_in, dtype=float)) if mag_in is not None else None
    has_mag = mag_ok is not None and bool(mag_ok.any())
    if has_mag:
        mag = np.asarray(mag_in, dtype=float)
        bad = ~mag_ok
        if bad.any() and not np.isnan(mag[bad]).all():  # a partly bad row: blank it, on a copy
            mag = mag.copy()
            mag[bad] = np.nan
    else:
        mag = np.full((n, 3), np.nan)

    rest = detect_rest(gyr, acc, fs, params)
    an = _norm3(acc)
    if not (an > 0).any():
        raise FusionError(
            "the accelerometer reads 0 in every sample",
            where="FusionInputs",
            expected="gravity (about 1 g) in the accelerometer: the smoother levels on it",
            found=f"|acc| = 0 in all {n} samples",
        )
    g = float(np.median(an[rest])) if rest.sum() >= 10 else STANDARD_GRAVITY

    p = params
    use_all = np.ones(n, dtype=bool)
    # every sample enters the acc averages: leaving out the large ones would bias the mean of the
    # linear acceleration, which is what averages to zero
    if p.acc_smooth_window_s > 0 and _parallel(n):
        # long recording: the (GIL-free) smoothing kernel runs in a second thread meanwhile
        with ThreadPoolExecutor(max_workers=1) as ex:
            fut = ex.submit(smooth_acc, gyr, acc, dt, rest, use_all, fs, p.acc_smooth_window_s)
            mag_norm, mag_dip = _field_refs(inputs, acc, mag, rest, has_mag)
            acc_s = fut.result()
    else:
        mag_norm, mag_dip = _field_refs(inputs, acc, mag, rest, has_mag)
        acc_s = acc
        if p.acc_smooth_window_s > 0:
            acc_s = smooth_acc(gyr, acc, dt, rest, use_all, fs, p.acc_smooth_window_s)

    # acc direction variance per sample (rad²)
    med_dt = float(np.median(dt))
    colour_a = max(1.0, 2.0 * p.acc_motion_corr_s / med_dt)
    raw_reject = np.abs(an - g) > p.acc_reject_ms2
    acc = acc_s
    # one fused numba pass (the numpy version, same arithmetic, is _acc_var_numpy)
    acc_out = acc if p.acc_smooth_window_s > 0 else np.empty_like(acc)  # never write the input
    wl = max(1, int(round(p.acc_level_window_s * fs)))
    scratch = np.empty(n + 1)

    def acc_variance(a_in, motion_ms2, lever_m, a_out, rejected):
        var = np.empty(n)
        K.acc_var_kernel(
            a_in,
            gyr,
            rest,
            raw_reject,
            p.acc_smooth_window_s <= 0,
            g,
            wl,
            p.acc_noise_ms2**2,
            motion_ms2**2,
            lever_m,
            colour_a,
            p.acc_dev_scale_ms2,
            p.acc_reject_ms2,
            a_out,
            var,
            rejected,
            scratch,
        )
        return var

    acc_rejected = np.empty(n, dtype=np.bool_)
    acc_var = acc_variance(acc, p.acc_motion_ms2, p.acc_lever_arm_m, acc_out, acc_rejected)
    acc = acc_out
    # the tilt pass's own motion terms (same flags: they depend on the deviation from g only)
    acc_var_tilt = acc_var
    if (p.tilt_acc_motion_ms2, p.tilt_acc_lever_arm_m) != (p.acc_motion_ms2, p.acc_lever_arm_m):
        acc_var_tilt = acc_variance(
            acc, p.tilt_acc_motion_ms2, p.tilt_acc_lever_arm_m, acc, np.empty(n, dtype=np.bool_)
        )

    colour_m = max(1.0, 2.0 * p.mag_corr_s / med_dt)
    prm = np.zeros(K.N_PARAMS)
    prm[K.P_Q_ANGLE] = p.gyr_noise_density_rad_s_sqrt_hz**2
    prm[K.P_Q_ANGLE_RATE] = p.gyr_rate_noise_sqrt_s**2
    prm[K.P_Q_BIAS] = p.gyr_bias_walk_rad_s_sqrt_s**2
    prm[K.P_ZR_VAR] = p.gyr_noise_density_rad_s_sqrt_hz**2 / med_dt
    prm[K.P_MAG_VAR] = p.mag_noise_ut**2 * colour_m
    prm[K.P_MAG_NORM_REF] = mag_norm if has_mag else 1.0
    prm[K.P_MAG_DIP_REF] = mag_dip * DEG if has_mag else 0.0
    prm[K.P_MAG_NORM_TOL] = p.mag_norm_tol_ut
    prm[K.P_MAG_DIP_TOL] = p.mag_dip_tol_deg * DEG
    prm[K.P_MAG_MIN_H] = p.mag_min_horizontal_ut
    prm[K.P_MAG_TILT_COUPLING] = 0.0

    m0 = max(1, int(round(p.init_window_s * fs)))
    a0 = acc[:m0].mean(axis=0)
    mag0 = None
    if has_mag:
        mrows = mag[:m0][np.isfinite(mag[:m0]).all(axis=1)]
        if len(mrows) == 0:
            first = int(np.argmax(np.isfinite(mag).all(axis=1)))
            mrows = mag[first : first + 1]
        mag0 = mrows.mean(axis=0)
    q0 = _triad(a0, mag0)
    P0 = np.zeros((6, 6))
    s0 = (p.init_angle_sigma_deg * DEG) ** 2
    P0[0, 0] = P0[1, 1] = P0[2, 2] = s0
    P0[3, 3] = P0[4, 4] = P0[5, 5] = p.gyr_bias_init_rad_s**2
    return Prepared(
        gyr=gyr,
        acc=acc,
        mag=np.ascontiguousarray(mag),
        dt=dt,
        acc_var=acc_var,
        acc_var_tilt=acc_var_tilt,
        rest=np.ascontiguousarray(rest),
        prm=prm,
        q0=np.asarray(q0, dtype=float),
        b0=np.zeros(3),
        P0=P0,
        has_mag=has_mag,
        gravity_ms2=g,
        mag_norm_ut=mag_norm,
        mag_dip_deg=mag_dip,
        acc_rejected=acc_rejected,
        epoch=max(1, int(round(p.update_period_s * fs))),
    )


# --------------------------------------------------------------------------------------------------
# Runs
# --------------------------------------------------------------------------------------------------


_TRIU_I = np.array([i for i, _ in K.TRIU])
_TRIU_J = np.array([j for _, j in K.TRIU])
# packed index of each entry of the 3×3 attitude block, row-major
_ATT_FROM_PACKED = np.array([K.TRIU.index((min(i, j), max(i, j))) for i in range(3) for j in range(3)])


def unpack_cov(packed: np.ndarray) -> np.ndarray:
    """(E, 21) upper triangles as stored by the forward kernel → (E, 6, 6) symmetric matrices."""
    full = np.empty((len(packed), 6, 6))
    full[:, _TRIU_I, _TRIU_J] = packed
    full[:, _TRIU_J, _TRIU_I] = packed
    return full


# the stored Kalman gains (only the backward pass reads them) in single precision: 72 B less per
# sample and pass; the smoothed estimates change by < 1e-6 rad (tests compare with the float64 classic RTS)
_GAIN_DTYPE = np.float32
# the stored filtered covariances, same reasoning (the float64 path is what the sample-by-sample
# test against the reference checks; the smoother test compares this one with the classic RTS)
_STORE_COV_DTYPE = np.float32


def _forward_arrays(pr: Prepared, cov_dtype=np.float64, per_sample: bool = True) -> dict[str, np.ndarray]:
    """Run the forward kernel (epochs of ``pr.epoch`` samples, see :func:`K.forward_kernel`).

    Per sample: ``q`` (N, 4) nominal (filtered at epoch samples), ``b`` (N, 3), ``flags`` (N,),
    ``diag`` (N, 4). Per epoch: ``qe`` (E, 4), ``be`` (E, 3), ``P`` (E, 21) packed (see
    :func:`unpack_cov`) stored as ``cov_dtype`` (the kernel computes in float64 either way),
    ``x``, ``G``, and the update records the backward pass reads. Without ``per_sample`` the
    per-sample ``b`` and ``diag`` are not computed (None).
    """
    n = len(pr.gyr)
    e = K.n_epochs(n, pr.epoch)
    q = np.empty((n, 4))
    b = np.empty((n if per_sample else 0, 3))
    fl = np.empty(n, dtype=np.int8)
    diag = np.empty((n if per_sample else 0, 4))
    qe = np.empty((e, 4))
    be = np.empty((e, 3))
    P = np.empty((e, 21), dtype=cov_dtype)
    x = np.empty((e, 6))
    G = np.empty((e, 9))
    gain = np.empty((e, 6, 6), dtype=_GAIN_DTYPE)
    innov = np.empty((e, 6))
    sinv = np.zeros((e, 6))
    hvec = np.zeros((e, 2))
    K.forward_kernel(
        pr.gyr,
        pr.acc,
        pr.mag,
        pr.dt,
        pr.acc_var,
        pr.rest,
        pr.q0,
        pr.b0,
        pr.P0,
        pr.prm,
        pr.epoch,
        q,
        b,
        fl,
        diag,
        qe,
        be,
        P,
        x,
        G,
        gain,
        innov,
        sinv,
        hvec,
    )
    return {
        "q": q,
        "b": b if per_sample else None,
        "flags": fl,
        "diag": diag if per_sample else None,
        "qe": qe,
        "be": be,
        "P": P,
        "x": x,
        "G": G,
        "gain": gain,
        "innov": innov,
        "sinv": sinv,
        "hvec": hvec,
    }


def _backward_arrays(
    pr: Prepared, fw: dict[str, np.ndarray], in_place: bool = False, with_bias: bool = True
) -> dict[str, np.ndarray]:
    """Run the backward kernel: per-sample smoothed ``q`` (N, 4), ``b`` (N, 3) (None without
    ``with_bias``), per-epoch ``cov_ep`` (E, 9) (per sample: :func:`sample_cov`).
    With ``in_place`` they overwrite the forward pass's per-sample ``fw["q"]``, ``fw["b"]`` (the
    kernel reads each nominal quaternion before it writes the smoothed one there; never the bias).
    """
    n = len(pr.gyr)
    qs = fw["q"] if in_place else np.empty((n, 4))
    bs = (fw["b"] if in_place else np.empty((n, 3))) if with_bias else np.empty((0, 3))
    ce = np.empty((len(fw["qe"]), 9))
    K.backward_kernel(
        pr.epoch,
        fw["q"],
        fw["qe"],
        fw["be"],
        fw["P"],
        fw["x"],
        fw["G"],
        fw["gain"],
        fw["innov"],
        fw["sinv"],
        fw["hvec"],
        qs,
        bs,
        ce,
    )
    return {"q": qs, "b": bs if with_bias else None, "cov_ep": ce}


def sample_cov(n: int, epoch: int, cov_ep: np.ndarray) -> np.ndarray:
    """(N, ...) per-sample values of the per-epoch ``cov_ep`` (E, ...): linear interpolation between
    the epochs ``k_e = min(e·epoch, n-1)`` around each sample (what :func:`K.finish_kernel` does).
    """
    k_ep = K.epoch_samples(n, epoch)
    k = np.arange(n)
    e1 = np.clip(np.searchsorted(k_ep, k), 0, len(k_ep) - 1)
    e0 = np.maximum(e1 - 1, 0)
    span = np.where(k_ep[e1] > k_ep[e0], k_ep[e1] - k_ep[e0], 1)
    a = np.where(e1 > e0, (k - k_ep[e0]) / span, 0.0).reshape((n,) + (1,) * (cov_ep.ndim - 1))
    return (1.0 - a) * cov_ep[e0] + a * cov_ep[e1]


def epoch_nis(innov: np.ndarray, sinv: np.ndarray) -> np.ndarray:
    """(E, 2) normalised innovation squared per epoch, per scalar update: column 0 the mean over the
    acc updates (slots 0, 1), column 1 the heading update (slot 2); NaN where there was none.
    ``innov``, ``sinv`` (E, 6) as stored by the forward kernel (``sinv`` = 0: no update).
    """
    used = sinv[:, :3] > 0.0
    nu = np.where(used, innov[:, :3], 0.0)  # innov is not written where there was no update
    nis = nu * nu * sinv[:, :3]
    out = np.full((len(innov), 2), np.nan)
    na = used[:, 0].astype(int) + used[:, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        acc = np.where(used[:, 0], nis[:, 0], 0.0) + np.where(used[:, 1], nis[:, 1], 0.0)
        out[:, 0] = np.where(na > 0, acc, np.nan) / na
    out[:, 1] = np.where(used[:, 2], nis[:, 2], np.nan)
    return out


def sample_epoch(n: int, epoch: int) -> np.ndarray:
    """(N,) index of the epoch whose update follows each sample (sample k belongs to the epoch
    ``ceil(k / epoch)``, the block that ends at ``min(e·epoch, n-1)``).
    """
    k = np.arange(n)
    return np.minimum((k + epoch - 1) // epoch, K.n_epochs(n, epoch) - 1)


def _filtered_cov(fw: dict[str, np.ndarray]) -> np.ndarray:
    """(E, 9) attitude block of the filtered covariance per epoch (forward filter output)."""
    return np.ascontiguousarray(fw["P"][:, _ATT_FROM_PACKED], dtype=float)


def euler_sigma_deg(
    quat: np.ndarray, cov_rad2: np.ndarray, euler_rad: np.ndarray | None = None
) -> np.ndarray:
    """1σ of roll, pitch, yaw (degrees) from an earth-frame attitude covariance.

    Parameters
    ----------
    quat : (N, 4) wxyz sensor → ENU.
    cov_rad2 : (N, 3, 3) covariance of the earth-frame small rotation δθ (``q_true = exp(δθ) ⊗ q``), rad².
    euler_rad : (N, 3) roll, pitch, yaw of ``quat`` when already known (saves recomputing them).

    Returns
    -------
    (N, 3) degrees. With the z-y'-x'' angles (φ, θ, ψ) an earth-frame rotation ω changes them by
    ``J ω`` with ``J = [[cψ/cθ, sψ/cθ, 0], [-sψ, cψ, 0], [sθ cψ/cθ, sθ sψ/cθ, 1]]``; Σ = J cov Jᵀ.
    Infinite at |pitch| = 90° (gimbal lock).
    """
    eul = quat_to_euler(quat) if euler_rad is None else euler_rad
    th, ps = eul[:, 1], eul[:, 2]
    ct = np.cos(th)
    c = cov_rad2
    c00, c01, c02, c11, c12, c22 = c[:, 0, 0], c[:, 0, 1], c[:, 0, 2], c[:, 1, 1], c[:, 1, 2], c[:, 2, 2]
    cps, sps = np.cos(ps), np.sin(ps)
    # rows of J written out: J0 = (cψ, sψ, 0)/cθ, J1 = (-sψ, cψ, 0), J2 = tθ (cψ, sψ, 0) + (0, 0, 1)
    horiz = cps * cps * c00 + 2.0 * cps * sps * c01 + sps * sps * c11
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = np.where(np.abs(ct) > 1e-12, 1.0 / ct, np.inf)
        tt = np.sin(th) * inv
        var = np.empty((len(quat), 3))
        var[:, 0] = horiz * inv * inv
        var[:, 1] = sps * sps * c00 - 2.0 * sps * cps * c01 + cps * cps * c11
        var[:, 2] = tt * tt * horiz + 2.0 * tt * (cps * c02 + sps * c12) + c22
    var = np.clip(var, 0.0, None)
    return np.degrees(np.sqrt(var))


def _orientation(
    name: str,
    inputs: FusionInputs,
    pr: Prepared,
    q_t: np.ndarray,
    cov_t: np.ndarray,
    b: np.ndarray,
    fw: dict[str, np.ndarray],
    params: SmootherParams,
    q_h: np.ndarray | None = None,
    cov_h: np.ndarray | None = None,
    fw_acc: dict[str, np.ndarray] | None = None,
) -> Orientation:
    """Build the record; with ``q_h``/``cov_h`` the heading of those is composed onto ``q_t``.
    ``cov_t``, ``cov_h`` (E, 9): per epoch (interpolated to the samples by the finish kernel).
    """
    n = len(q_t)
    compose = q_h is not None
    q = np.empty((n, 4))
    cov = np.empty((n, 9))
    eul = np.empty((n, 3))
    sig = np.empty((n, 3))
    qh, ch = (q_h, cov_h) if compose else (q_t, cov_t)
    outs = (q, cov, eul, sig)

    def finish(lo: int, hi: int) -> None:
        K.finish_kernel(
            qh[lo:hi],
            ch,
            q_t[lo:hi],
            cov_t,
            compose,
            pr.epoch,
            lo,
            n,
            1.0 / DEG,
            params.sigma_scale,
            *(o[lo:hi] for o in outs),
        )

    if _parallel(n):  # independent per sample: two halves on two cores (the kernel releases the GIL)
        h = n // 2
        with ThreadPoolExecutor(max_workers=2) as ex:
            fut = ex.submit(finish, h, n)
            finish(0, h)
            fut.result()
    else:
        finish(0, n)
    if not pr.has_mag:
        eul[:, 2] = np.nan
        sig[:, 2] = np.nan
    fl = fw["flags"]
    fl_acc = fl if fw_acc is None else fw_acc["flags"]
    acc_rej = (fl_acc & K.BIT_ACC_UNUSED).astype(bool)
    if pr.acc_rejected is not None:
        acc_rej |= pr.acc_rejected
    flags = {
        FLAG_ACC_REJECTED: acc_rej,
        FLAG_MAG_DISTURBED: (fl & K.BIT_MAG_DISTURBED).astype(bool),
        FLAG_REST: pr.rest.copy(),
    }
    diag = fw["diag"]
    diagnostics = {
        "acc_innovation_rad": diag[:, :2],
        "mag_innovation_rad": diag[:, 2],
        "mag_dip_deviation_rad": diag[:, 3],
        "mag_used": (fl & K.BIT_MAG_USED).astype(bool),
    }
    if "nis" in fw:
        # per sample, the value of its epoch: acc from the pass whose tilt is the result, heading
        # from the coupled pass (NaN: no such update in that epoch)
        ep = sample_epoch(n, pr.epoch)
        diagnostics["acc_nis"] = (fw["nis"] if fw_acc is None else fw_acc["nis"])[ep, 0]
        diagnostics["mag_nis"] = fw["nis"][ep, 1]
    info = dataclasses.asdict(params)
    # references actually used (None without a magnetometer: strict JSON has no NaN)
    info.update(
        gravity_ms2=pr.gravity_ms2,
        mag_norm_ref_ut=pr.mag_norm_ut if pr.has_mag else None,
        mag_dip_ref_deg=pr.mag_dip_deg if pr.has_mag else None,
    )
    o = Orientation(
        filter=name,
        time_ns=np.asarray(inputs.time_ns),
        quat=q,
        euler_deg=eul,
        sigma_deg=sig,
        cov_rad2=cov.reshape(n, 3, 3),
        gyro_bias_rad_s=b,
        flags=flags,
        diagnostics=diagnostics,
        heading_available=pr.has_mag,
        params=info,
    )
    # the σ rule (uncertainty calibration; the estimates above are final)
    return apply_sigma_model(
        o, pr.mag if pr.has_mag else None, float(inputs.sample_rate_hz), sigma_model(params)
    )


def sigma_model(params: SmootherParams) -> SigmaModelParams:
    """The σ rule's parameters held in ``params`` (its ``sigma_*`` keys after ``sigma_scale``)."""
    return SigmaModelParams(
        heading_scale=params.sigma_heading_scale,
        tilt_scale=params.sigma_tilt_scale,
        residual_gain=params.sigma_residual_gain,
        residual_lowpass_s=params.sigma_residual_lowpass_s,
        residual_window_s=params.sigma_residual_window_s,
    )


def _with_coupling(pr: Prepared, coupling: float) -> Prepared:
    prm = pr.prm.copy()
    prm[K.P_MAG_TILT_COUPLING] = coupling
    return dataclasses.replace(pr, prm=prm)


def compose_heading_tilt(
    q_heading: np.ndarray, cov_heading: np.ndarray, q_tilt: np.ndarray, cov_tilt: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Orientation with the heading of ``q_heading`` and the inclination of ``q_tilt``.

    Parameters
    ----------
    q_heading, q_tilt : (N, 4) wxyz sensor → ENU.
    cov_heading, cov_tilt : (N, 3, 3) earth-frame attitude covariances, rad².

    Returns
    -------
    q : (N, 4) ``Rz(φ) ⊗ q_tilt`` with φ the rotation about up of ``q_heading ⊗ q_tilt⁻¹`` (a
    rotation about the vertical leaves the inclination unchanged).
    cov : (N, 3, 3) with the tilt variances of ``cov_tilt``, the heading variance of
    ``cov_heading`` and the correlations of ``cov_heading`` (positive definite by construction).
    """
    d = quat_mul(q_heading, quat_conj(q_tilt))
    phi = 2.0 * np.arctan2(d[:, 3], d[:, 0])
    twist = np.stack([np.cos(0.5 * phi), np.zeros_like(phi), np.zeros_like(phi), np.sin(0.5 * phi)], axis=1)
    q = quat_normalize(quat_mul(twist, q_tilt))
    sd_h = np.sqrt(np.clip(np.einsum("nii->ni", cov_heading), 1e-300, None))
    sd_t = np.sqrt(np.clip(np.einsum("nii->ni", cov_tilt), 1e-300, None))
    corr = cov_heading / (sd_h[:, :, None] * sd_h[:, None, :])
    sd = np.concatenate([sd_t[:, :2], sd_h[:, 2:]], axis=1)
    return q, corr * sd[:, :, None] * sd[:, None, :]


# below this many samples a second thread costs more than it saves
_PARALLEL_MIN_SAMPLES = 20_000


def _parallel(n: int) -> bool:
    """Run the two passes in two threads? (long recordings on a machine with ≥ 2 CPUs)."""
    return n >= _PARALLEL_MIN_SAMPLES and (os.cpu_count() or 1) >= 2


def _two_pass(inputs: FusionInputs, params: SmootherParams, smooth: bool) -> Orientation:
    pr = prepare(inputs, params)
    n = len(pr.gyr)
    name = "smoother" if smooth else "ekf"

    def one(prx: Prepared):
        # the tilt pass's bias and diagnostics are not used (with a magnetometer)
        full = prx is not pr_t or not pr.has_mag
        fw = _forward_arrays(prx, _STORE_COV_DTYPE, per_sample=full or not smooth)
        if smooth:
            # in place: fw["q"], fw["b"] are not used afterwards
            bw = _backward_arrays(prx, fw, in_place=True, with_bias=full)
            out = fw, bw["q"], bw["b"], bw["cov_ep"]
        else:
            out = fw, fw["q"], fw["b"], _filtered_cov(fw)
        # the normalised innovation squared per epoch (the σ rule's consistency statistic)
        fw["nis"] = epoch_nis(fw["innov"], fw["sinv"])
        # free the per-epoch covariances, gains and states (~0.5 kB per epoch) as soon as possible
        for key in ("P", "gain", "innov", "sinv", "hvec", "qe", "be", "x", "G"):
            del fw[key]
        return out

    # the tilt pass ignores the magnetometer entirely (-1), so no field error can reach the inclination
    pr_t = _with_coupling(pr, -1.0)
    if pr.acc_var_tilt is not None:
        pr_t = dataclasses.replace(pr_t, acc_var=pr.acc_var_tilt)
    if not pr.has_mag:
        fw_t, q_t, b_t, cov_t = one(pr_t)
        return _orientation(name, inputs, pr, q_t, cov_t, b_t, fw_t, params)
    # the two passes are independent: the kernels release the GIL, so they run on two cores
    pr_h = _with_coupling(pr, 1.0)
    if _parallel(n):
        with ThreadPoolExecutor(max_workers=2) as ex:
            fut_h = ex.submit(one, pr_h)
            fw_t, q_t, b_t, cov_t = one(pr_t)
            fw_h, q_h, b_h, cov_h = fut_h.result()
    else:
        fw_t, q_t, b_t, cov_t = one(pr_t)
        fw_h, q_h, b_h, cov_h = one(pr_h)
    return _orientation(name, inputs, pr, q_t, cov_t, b_h, fw_h, params, q_h=q_h, cov_h=cov_h, fw_acc=fw_t)


def forward_filter(inputs: FusionInputs, params: SmootherParams | None = None) -> Orientation:
    """The forward error-state Kalman filter passes alone, no backward smoothing (filter ``ekf``).

    Parameters
    ----------
    inputs : the recording (see :class:`~omotion.fusion.base.FusionInputs`).
    params : :class:`SmootherParams`, defaults when None.

    Returns
    -------
    Orientation with the filtered quaternion, bias, covariance, σ and flags, composed from the
    two forward passes as in :func:`run_smoother`. Not causal: the acc average, the rest detector
    and the references still use the whole recording.
    """
    return _two_pass(inputs, params or SmootherParams(), smooth=False)


def run_smoother(inputs: FusionInputs, params: SmootherParams | None = None) -> Orientation:
    """Forward filter then Rauch–Tung–Striebel smoother over the whole recording.

    Parameters
    ----------
    inputs : the recording (see :class:`~omotion.fusion.base.FusionInputs`).
    params : :class:`SmootherParams`, defaults when None.

    Returns
    -------
    Orientation (filter ``smoother``): smoothed quaternion (N, 4) wxyz sensor → ENU, bias (N, 3)
    rad/s, ``cov_rad2`` (N, 3, 3) earth-frame attitude covariance rad², ``sigma_deg`` (N, 3),
    flags and diagnostics (from the forward passes). With a magnetometer, the heading comes from
    the pass with the full magnetometer Jacobian and the inclination from the heading-only pass
    (module docstring).
    """
    return _two_pass(inputs, params or SmootherParams(), smooth=True)


register(
    FilterSpec(
        name="smoother",
        run=run_smoother,
        params_type=SmootherParams,
        description="error-state quaternion Kalman filter + RTS smoother (offline): "
        "gyro bias, rest detection, magnetic/acc disturbance rejection, "
        "heading and inclination from two passes",
        needs_mag=False,
    )
)
register(
    FilterSpec(
        name="ekf",
        run=forward_filter,
        params_type=SmootherParams,
        description="forward passes of the smoother's error-state Kalman filter (no backward smoothing)",
        needs_mag=False,
    )
)
