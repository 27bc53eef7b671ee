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

Online form: :func:`run_paper_online` returns the complete filter state, a :class:`PaperState`
(stage-1 and stage-3 states and covariances, the cached gains, the last sample time); handing it
to the next call continues exactly (contract test: blocks anywhere, bit for bit).

Layout (issue 10 items 6 and 9: one concern per module, as VQF keeps parameters, state and
coefficients apart): :mod:`~omotion.fusion.paper.params` (:class:`PaperParams`),
:mod:`~omotion.fusion.paper.state` (:class:`PaperState`, what the online form hands over),
:mod:`~omotion.fusion.paper.kernels` (every numba kernel and the per-sample helpers the reference
shares), :mod:`~omotion.fusion.paper.pipeline` (the two-thread chunk pipeline),
:mod:`~omotion.fusion.paper.online` (the fast path :func:`run_paper_online`) and
:mod:`~omotion.fusion.paper.reference` (the filterpy reference and its typed
:class:`~omotion.fusion.paper.reference.ReferenceRun`). This package's ``__init__`` keeps the
method's description (above) and registers the filter; ``from omotion.fusion.paper import ...``
gives every public name as before the split.
"""

from __future__ import annotations

from ..base import FilterSpec, register, register_alias
from .kernels import (
    choose_representation,
    euler_rates,
    fast_atan2,
    innovation_gate,
    measurement_masks,
    noise_scale,
    process_noise,
)
from .online import run_paper, run_paper_online, with_mag_reference
from .params import NAME, OLD_NAME, PaperParams
from .reference import run_reference
from .state import PaperState

__all__ = [
    "NAME",
    "OLD_NAME",
    "PaperParams",
    "PaperState",
    "choose_representation",
    "euler_rates",
    "fast_atan2",
    "innovation_gate",
    "measurement_masks",
    "noise_scale",
    "process_noise",
    "run_paper",
    "run_paper_online",
    "run_reference",
]

SPEC = register(
    FilterSpec(
        name=NAME,
        run=run_paper,
        params_type=PaperParams,
        description="the paper's method: noise filtering, tilt compensation (eq. 5), "
        "per-angle Kalman stage A=[1 -dt 0;0 1 0;0 0 1], C=[1 0 0;0 1 1]",
        run_online=run_paper_online,
        state_type=PaperState,
        block_inputs=with_mag_reference,
    )
)
register_alias(OLD_NAME, NAME)
