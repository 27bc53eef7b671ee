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
* Magnetic disturbance rejection from the gyroscope (``mag_reject_z``, **off** by default): samples
  whose field is inconsistent with the integrated gyro (``R(t)·M(t)`` must stay constant; the
  calibration's rule, :mod:`omotion.calibration.consistency`) are left out of the heading updates
  (:mod:`~omotion.fusion.smoother.rejection`). Measured on the 14 shared BROAD trials at z = 5, 8, 12
  it made the mean worse (1.282° → 1.296-1.337°: trial 35 1.41° → 0.86°, but 33 0.68° → 1.18° and 30
  2.33° → 2.50°): there the norm/dip tolerances already catch the disturbances it sees, and leaving
  more field out lets the gyro's scale error through. Kept for sessions with disturbance episodes
  (on the test generator's sessions with a disturbed start it halves the heading error).
* Sample delay (``sample_delay_s``, :mod:`~omotion.fusion.smoother.latency`): the estimate is advanced
  by the delay of the device's samples behind their timestamps, ``q ⊗ exp((ω_{k+1} − b) τ)``, so it is
  the orientation at the timestamp. The delay is the device's (``SessionInfo.device`` looked up in
  the ``[sample_delay]`` of its device profile: BROAD's IMU 2.6 ms, measured; 0 for devices not listed, the
  O-Motion among them) unless the parameter sets one. On BROAD it lowers the mean RMSE from 1.282° to
  1.131° (inclination 0.492° → 0.311°): every trial's best shift is 0.5-1.0 sample of 3.5 ms.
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

Memory (issue 15 item 1): the backward pass reads per epoch only what the forward pass stored per
epoch (≈ 0.5 kB per epoch, 52 B per sample at 100 Hz and 0.1 s epochs); per sample it reads the
nominal quaternion, in the buffer it then overwrites with the smoothed one. Both kernels run over
chunks of ``passes.CHUNK_EPOCHS`` epochs with their state handed over (bit for bit the same result,
tested). Every large array of the stage lives in an :class:`omotion._spill._Store`: in memory, or
above ``omotion._spill.SPILL_BYTES`` (64 MiB) in an unlinked memory-mapped temporary file whose
pages are released as soon as a chunk or block is done with them (page cache the OS can write out,
not anonymous memory): the prepared acc and its variances (released after each preparation kernel
and each forward chunk), each pass's per-epoch records, per-sample arrays (quaternion, bias, flags,
diagnostics) and per-epoch results (covariance, NIS, heading correction). The acc smoothing keeps
only its window (rings). ``fuse_to_file`` takes the record block by block
(``FilterSpec.run_blocks``: :func:`run_smoother_blocks`): with the σ rule's windowed terms off
(the default) each block is made from the passes' arrays in one sweep (the sample delay's advance,
the composition, the angles, the covariance, σ, flags, diagnostics), nothing of the output whole;
with them on the quaternion and angles are made whole first (they need them). When the recording
itself is spilled (``omotion run``: :mod:`omotion.runinput`; its calibrated copies,
``omotion.fusion.api.prepare_inputs``), the stage drops the pages of the inputs it has read, step
by step, and during the preparation's whole-array steps a helper thread drops them behind the
kernels (``omotion._spill.released_behind``). What stays in memory per sample: the rest and acc-rejected flags
(1 B each). Measured: ``docs/decisions.md``, "The smoother's stage in bounded memory".
Not a block-by-block (online) filter: the backward pass needs every later epoch and the preparation
uses centred windows and whole-recording medians (gravity, field reference, gyro bias of the acc
average), so a recording cut in blocks would give other numbers; ``run_online`` stays None.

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

Layout (issue 10 item 9: one concern per module): :mod:`~omotion.fusion.smoother.params`
(:class:`SmootherParams`), :mod:`~omotion.fusion.smoother.preparation` (input preparation:
:func:`prepare` → :class:`Prepared`), :mod:`~omotion.fusion.smoother.passes` (the forward and
backward passes and the records they keep), :mod:`~omotion.fusion.smoother.output` (epoch values to
samples, heading and tilt composed, Euler σ, the record and the σ rule),
:mod:`~omotion.fusion.smoother.threads` (when to use two threads); the numba kernels in
:mod:`omotion.fusion._smoother_kernels`. This ``__init__`` keeps the model's description (above),
the two-pass driver and the registration; the public names import from here as before the split.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..._spill import _Store
from ...records import Orientation
from .. import _smoother_kernels as K
from ..base import FilterSpec, FusionInputs, register
from ..uncertainty import heading_difference_rad
from .output import (
    _orientation,
    _orientation_blocks,
    compose_heading_tilt,
    epoch_nis,
    euler_sigma_deg,
    sample_cov,
    sample_epoch,
    sigma_model,
)
from .params import SmootherParams
from .passes import (
    _STORE_COV_DTYPE,
    PassResult,
    _backward_arrays,
    _filtered_cov,
    _forward_arrays,
    unpack_cov,
)
from .preparation import (
    Prepared,
    _column_medians,
    _with_coupling,
    detect_rest,
    detect_rest_numpy,
    prepare,
    smooth_acc,
    smooth_acc_numpy,
)
from .threads import _parallel

__all__ = [
    "K",
    "Prepared",
    "SmootherParams",
    "compose_heading_tilt",
    "detect_rest",
    "detect_rest_numpy",
    "epoch_nis",
    "euler_sigma_deg",
    "forward_filter",
    "prepare",
    "run_smoother",
    "sample_cov",
    "sample_epoch",
    "sigma_model",
    "smooth_acc",
    "smooth_acc_numpy",
    "unpack_cov",
]


def _two_pass(inputs: FusionInputs, params: SmootherParams, smooth: bool) -> Orientation:
    name, pr, res_t, res_h = _passes(inputs, params, smooth)
    return _orientation(name, inputs, pr, res_t, params, heading=res_h)


def _two_pass_blocks(
    inputs: FusionInputs, params: SmootherParams, smooth: bool, block: int
) -> Iterator[Orientation]:
    """:func:`_two_pass` in consecutive blocks of ``block`` samples (its output stage per block:
    :func:`~omotion.fusion.smoother.output._orientation_blocks`; joined, the same record bit for bit).
    """
    name, pr, res_t, res_h = _passes(inputs, params, smooth)
    yield from _orientation_blocks(name, inputs, pr, res_t, params, heading=res_h, block=block)


def _passes(
    inputs: FusionInputs, params: SmootherParams, smooth: bool
) -> tuple[str, Prepared, PassResult, PassResult | None]:
    """The preparation and the two passes: (name, the prepared inputs for the output stage, the
    tilt pass, the heading pass or None without a magnetometer).
    """
    pr = prepare(inputs, params)
    n = len(pr.gyr)
    name = "smoother" if smooth else "ekf"
    rest_bias = _column_medians(pr.gyr, pr.rest) if pr.rest.sum() >= 10 else np.zeros(3)

    def one(prx: Prepared, tilt: bool) -> PassResult:
        # the tilt pass's bias and diagnostics are not used (with a magnetometer)
        full = not tilt or not pr.has_mag
        e = K.n_epochs(n, prx.epoch)
        f8 = np.dtype(np.float64)
        # what the output stage reads per epoch (in memory or spilled, as the records)
        out = _Store({"cov_ep": ((e, 9), f8), "nis": ((e, 2), f8), "hc": ((e if smooth else 0,), f8)})
        nis = out.arrays["nis"]

        def nis_of(lo: int, hi: int, ep: dict[str, np.ndarray]) -> None:
            # the normalised innovation squared per epoch (the σ rule's consistency statistic)
            nis[lo:hi] = epoch_nis(ep["innov"][lo:hi], ep["sinv"][lo:hi])
            out.release(lo, hi, ("nis",))  # written: out of the process's memory (spilled only)

        fw = _forward_arrays(prx, _STORE_COV_DTYPE, per_sample=full or not smooth, after_chunk=nis_of)
        corr = None
        if smooth:
            # the backward pass's heading correction at the epochs (the σ rule's observable), per
            # chunk from the smoothed attitude it has just written and the filtered one (``qe``)
            k_ep = K.epoch_samples(n, prx.epoch)
            corr = out.arrays["hc"]

            def correction(lo: int, hi: int) -> None:
                corr[lo:hi] = heading_difference_rad(fw["q"][k_ep[lo:hi]], fw["qe"][lo:hi])
                out.release(lo, hi, ("cov_ep", "hc"))  # this chunk's results, written

            # in place: fw["q"], fw["b"] are not used afterwards
            bw = _backward_arrays(
                prx, fw, in_place=True, with_bias=full, after_chunk=correction, cov_ep=out.arrays["cov_ep"]
            )
            q, b = bw["q"], bw["b"]
        else:
            q, b = fw["q"], fw["b"]
            _filtered_cov(fw, out=out.arrays["cov_ep"])
        # the per-epoch covariances, gains and states (~0.5 kB per epoch) are freed on return; the
        # per-epoch results leave the process's memory until the output stage reads them (spilled
        # only); the sample delay (latency module) is the output stage's, as it takes the samples
        out.release(0, e)
        return PassResult(
            q=q,
            b=b,
            cov_ep=out.arrays["cov_ep"],
            flags=fw["flags"],
            diag=fw["diag"],
            nis=nis,
            heading_correction_ep=corr,
            samples=fw["samples"],
            epochs=out,
        )

    # the tilt pass ignores the magnetometer entirely (-1), so no field error can reach the inclination
    pr_t = _with_coupling(pr, -1.0)
    if pr.acc_var_tilt is not None:
        pr_t = dataclasses.replace(pr_t, acc_var=pr.acc_var_tilt)
    res_h = None
    if not pr.has_mag:
        res_t = one(pr_t, True)
    elif _parallel(n):
        # the two passes are independent: the kernels release the GIL, so they run on two cores
        with ThreadPoolExecutor(max_workers=2) as ex:
            fut_h = ex.submit(one, _with_coupling(pr, 1.0), False)
            res_t = one(pr_t, True)
            res_h = fut_h.result()
    else:
        res_t = one(pr_t, True)
        res_h = one(_with_coupling(pr, 1.0), False)
    # the output stage needs neither the acc measurement nor its variances: release them first
    # (a frozen record: the same one with empty arrays in their place)
    del pr_t
    pr = dataclasses.replace(
        pr, acc=np.empty((0, 3)), acc_var=np.empty(0), acc_var_tilt=None, rest_bias=rest_bias, kept=None
    )
    return name, pr, res_t, res_h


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


def run_smoother_blocks(
    inputs: FusionInputs, params: SmootherParams | None, block: int
) -> Iterator[Orientation]:
    """:func:`run_smoother`'s record in consecutive blocks of ``block`` samples (the last shorter),
    its output stage (covariance, σ, flags, diagnostics) made block by block: joined, the whole
    record bit for bit (``FilterSpec.run_blocks``; ``omotion.fusion.api.fuse_to_file`` writes them
    as they come).
    """
    return _two_pass_blocks(inputs, params or SmootherParams(), True, block)


def forward_filter_blocks(
    inputs: FusionInputs, params: SmootherParams | None, block: int
) -> Iterator[Orientation]:
    """:func:`forward_filter` in blocks, as :func:`run_smoother_blocks`."""
    return _two_pass_blocks(inputs, params or SmootherParams(), False, block)


register(
    FilterSpec(
        name="smoother",
        run=run_smoother,
        run_blocks=run_smoother_blocks,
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
        run_blocks=forward_filter_blocks,
        params_type=SmootherParams,
        description="forward passes of the smoother's error-state Kalman filter (no backward smoothing)",
        needs_mag=False,
    )
)
