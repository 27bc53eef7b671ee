"""Parameters of the paper's method: :class:`PaperParams` (defaults in ``configs/fusion/paper.toml``)."""

from __future__ import annotations

from dataclasses import dataclass, fields

from ...errors import FusionError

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
