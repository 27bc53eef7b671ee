"""Parameters of the error-state Kalman filter and its RTS smoother: :class:`SmootherParams`."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from ...errors import FusionError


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
    sigma_floor_deg, sigma_correction_gain, sigma_correction_window_s, sigma_tilt_rate_s, sigma_rate_window_s
        The σ rule's per-session terms (:class:`~omotion.fusion.uncertainty.SigmaModelParams` without
        the prefix): a σ floor added to heading and tilt (deg); heading σ per unit of the local RMS
        (window s) of the backward pass's correction of the forward heading (dimensionless); tilt σ
        per unit of the local RMS (window s) of the horizontal rotation rate (s: a timing error).
    sample_delay_s
        Delay of the IMU's samples behind their timestamps (its internal low-pass filters), s: the
        estimate is advanced by it (:mod:`~omotion.fusion.smoother.latency`), so it is the orientation at
        the timestamp. 0: the samples' own instants (bit for bit the estimate without it). Negative
        (the default, -1): the recording's device's measured delay
        (``[sample_delay]`` of its device profile, ``latency.device_sample_delay_s``; 0 for a device
        not listed or not measured, the O-Motion among them).
    mag_reject_z, mag_reject_z_low
        Magnetic disturbance rejection (:mod:`~omotion.fusion.smoother.rejection`): a sample whose field
        is inconsistent with the gyroscope beyond ``mag_reject_z`` robust standard deviations of the
        session's own (direction of ``R(t)·M(t)``, norm or dip; the calibration's rule), with its run
        beyond ``mag_reject_z_low``, is left out of the heading updates (flag ``mag_disturbed``);
        dimensionless. ``mag_reject_z`` = 0: off (the estimates are then those without it, bit for bit).
    mag_reject_lag_s, mag_reject_smooth_s
        Lag of the direction residual ``|w(t + lag) − w(t)|/B`` and its moving-mean length, s.
    mag_reject_gap_s, mag_reject_margin_s
        Rejected runs closer than ``mag_reject_gap_s`` are joined, and every episode is widened by
        ``mag_reject_margin_s`` on both sides, s.
    mag_reject_dip_acc_tol_ms2, mag_reject_dip_max_gyr_rad_s
        The dip is judged where ``||a| − g|`` is below this (m/s²) and ``|ω|`` below this (rad/s).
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
    sigma_floor_deg: float = 0.0
    sigma_correction_gain: float = 0.0
    sigma_correction_window_s: float = 10.0
    sigma_tilt_rate_s: float = 0.0
    sigma_rate_window_s: float = 0.5
    sample_delay_s: float = -1.0
    mag_reject_z: float = 0.0
    mag_reject_z_low: float = 3.0
    mag_reject_lag_s: float = 1.0
    mag_reject_smooth_s: float = 0.5
    mag_reject_gap_s: float = 1.0
    mag_reject_margin_s: float = 0.1
    mag_reject_dip_acc_tol_ms2: float = 0.5
    mag_reject_dip_max_gyr_rad_s: float = 1.0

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
                "sigma_floor_deg",
                "sigma_correction_gain",
                "sigma_tilt_rate_s",
                "mag_reject_z",
                "sample_delay_s",
                "mag_reject_gap_s",
                "mag_reject_margin_s",
            )
            if f.name == "sample_delay_s":
                continue  # any finite value: negative = the device's
            if v < 0 or (v == 0 and not zero_ok):
                raise FusionError(
                    "invalid parameter",
                    where=f"SmootherParams.{f.name}",
                    expected=">= 0" if zero_ok else "> 0",
                    found=repr(v),
                )
