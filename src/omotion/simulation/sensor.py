"""The simulated sensor's error model (:class:`SensorModel`) and magnetic disturbance episodes.

Measurement model, per sample ``k`` (sensor frame; ``R`` = rotation sensor → ENU of the truth):

* accelerometer ``a = clip(T_a · Rᵀ(a_lin + (0, 0, g)) + b_a + n_a)``;
* gyroscope ``w = clip(T_g · ω + b_g(t) + n_g)`` with ``b_g`` a random walk from ``b_g(0)``;
* magnetometer ``m = clip(S · Rᵀ(m_E + d_E(t)) + h + n_m)``, ``m_E = B·(0, cos dip, −sin dip)`` µT ENU,
  ``d_E`` the earth-fixed field of disturbance episodes (a magnet or steel object near the sensor).

``T = (I + diag(scale)) · (I + misalignment)`` (scale error per axis, small cross-axis coupling with
zero diagonal), ``S`` the soft iron, ``h`` the hard iron. The calibration model of DESIGN §6,
``M = FITTING·(m − OFFSET)``, inverts the distortion with ``FITTING = S⁻¹`` and ``OFFSET = h``; the
simulator records both forms in the truth params.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..config import reject_unknown_keys
from ..conventions import DEG, STANDARD_GRAVITY
from ..errors import ConfigError


def _vec3(value: Any, name: str) -> tuple[float, float, float] | None:
    if value is None:
        return None
    a = np.asarray(value, dtype=float)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise ConfigError(
            f"SensorModel.{name}: invalid value", expected="3 finite numbers (µT)", found=repr(value)
        )
    return (float(a[0]), float(a[1]), float(a[2]))


def _mat3(value: Any, name: str) -> tuple[tuple[float, ...], ...] | None:
    if value is None:
        return None
    a = np.asarray(value, dtype=float)
    if a.shape != (3, 3) or not np.isfinite(a).all():
        raise ConfigError(
            f"SensorModel.{name}: invalid value", expected="a finite 3×3 matrix", found=repr(value)
        )
    return tuple(tuple(float(x) for x in row) for row in a)


@dataclass(frozen=True)
class SensorModel:
    """Errors of a simulated 9-axis AHRS. Stds are per axis; random quantities are drawn per session.

    Attributes
    ----------
    acc_noise_mps2, gyr_noise_rad_s, mag_noise_ut : float
        White-noise standard deviation per sample (m/s², rad/s, µT).
    acc_bias_mps2 : float
        Std of the constant accelerometer bias per axis, m/s².
    gyr_bias_rad_s : float
        Std of the initial gyroscope bias per axis, rad/s.
    gyr_bias_walk_rad_s2 : float
        Gyroscope bias random-walk density, rad/s per √s (the bias std grows as this · √t; each
        sample's increment has std ``gyr_bias_walk_rad_s2 · √dt``).
    acc_scale, gyr_scale : float
        Std of the scale-factor error per axis (fraction; 0.01 = 1 %).
    misalignment_rad : float
        Std of the cross-axis coupling terms (off-diagonal, rad ≈ fraction), accelerometer and gyro.
    hard_iron_ut : tuple of 3 float or None
        Hard-iron offset ``h`` in µT (sensor frame); None draws it with std ``hard_iron_std_ut``.
    hard_iron_std_ut : float
        Std per axis of the random hard iron (used when ``hard_iron_ut`` is None), µT.
    soft_iron : 3×3 tuple or None
        Soft-iron matrix ``S`` (dimensionless); None draws ``I + E`` with ``E`` symmetric, entries of
        std ``soft_iron_std``.
    soft_iron_std : float
        Std of the random soft-iron deviation from identity (used when ``soft_iron`` is None).
    acc_range_mps2, gyr_range_rad_s, mag_range_ut : float or None
        Measurement range (±); values beyond are clipped to it (saturation). None: unlimited.
    drop_rate : float
        Fraction of samples dropped by the transport (time gaps in the export), in [0, 0.5).
    name : str
        A label recorded in the truth params.
    """

    acc_noise_mps2: float = 0.0
    gyr_noise_rad_s: float = 0.0
    mag_noise_ut: float = 0.0
    acc_bias_mps2: float = 0.0
    gyr_bias_rad_s: float = 0.0
    gyr_bias_walk_rad_s2: float = 0.0
    acc_scale: float = 0.0
    gyr_scale: float = 0.0
    misalignment_rad: float = 0.0
    hard_iron_ut: tuple[float, float, float] | None = (0.0, 0.0, 0.0)
    hard_iron_std_ut: float = 0.0
    soft_iron: tuple[tuple[float, ...], ...] | None = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    soft_iron_std: float = 0.0
    acc_range_mps2: float | None = None
    gyr_range_rad_s: float | None = None
    mag_range_ut: float | None = None
    drop_rate: float = 0.0
    name: str = "custom"

    def __post_init__(self) -> None:
        object.__setattr__(self, "hard_iron_ut", _vec3(self.hard_iron_ut, "hard_iron_ut"))
        object.__setattr__(self, "soft_iron", _mat3(self.soft_iron, "soft_iron"))
        for f in (
            "acc_noise_mps2",
            "gyr_noise_rad_s",
            "mag_noise_ut",
            "acc_bias_mps2",
            "gyr_bias_rad_s",
            "gyr_bias_walk_rad_s2",
            "acc_scale",
            "gyr_scale",
            "misalignment_rad",
            "hard_iron_std_ut",
            "soft_iron_std",
        ):
            v = getattr(self, f)
            if not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise ConfigError(
                    f"SensorModel.{f}: invalid value", expected="a finite number ≥ 0", found=repr(v)
                )
        for f in ("acc_range_mps2", "gyr_range_rad_s", "mag_range_ut"):
            v = getattr(self, f)
            if v is not None and (not isinstance(v, int | float) or not v > 0 or not math.isfinite(v)):
                raise ConfigError(
                    f"SensorModel.{f}: invalid value", expected="a finite number > 0 or None", found=repr(v)
                )
        if not isinstance(self.drop_rate, int | float) or not 0.0 <= self.drop_rate < 0.5:
            raise ConfigError(
                "SensorModel.drop_rate: invalid value",
                expected="a fraction in [0, 0.5)",
                found=repr(self.drop_rate),
            )
        if self.soft_iron is not None:
            s = np.asarray(self.soft_iron)
            if np.linalg.det(s) <= 0 or np.linalg.cond(s) > 10.0:
                raise ConfigError(
                    "SensorModel.soft_iron: not a plausible soft-iron matrix",
                    expected="an invertible matrix near identity (det > 0, condition ≤ 10)",
                    found=f"det {np.linalg.det(s):.3g}, condition {np.linalg.cond(s):.3g}",
                )

    @classmethod
    def ideal(cls) -> SensorModel:
        """No errors at all: noiseless, unbiased, no hard or soft iron, unlimited range, no drops."""
        return cls(name="ideal")

    @classmethod
    def typical(cls) -> SensorModel:
        """A low-cost MEMS AHRS at 100 Hz (MPU-9250/ICM-20948 class, factory-trimmed).

        Accelerometer noise 0.02 m/s² (~300 µg/√Hz over 50 Hz), bias 0.05 m/s², ±16 g; gyroscope
        noise 0.0012 rad/s (0.07 °/s), bias 0.5 °/s with a 2e-5 rad/s/√s walk, ±2000 °/s; 1 % scale
        and 0.3° misalignment; magnetometer noise 0.4 µT, hard iron ~20 µT per axis, soft iron ~3 %,
        ±4900 µT. No dropped samples (set ``drop_rate`` for a lossy link).
        """
        return cls(
            acc_noise_mps2=0.02,
            gyr_noise_rad_s=0.0012,
            mag_noise_ut=0.4,
            acc_bias_mps2=0.05,
            gyr_bias_rad_s=0.5 * DEG,
            gyr_bias_walk_rad_s2=2e-5,
            acc_scale=0.01,
            gyr_scale=0.01,
            misalignment_rad=0.3 * DEG,
            hard_iron_ut=None,
            hard_iron_std_ut=20.0,
            soft_iron=None,
            soft_iron_std=0.03,
            acc_range_mps2=16 * STANDARD_GRAVITY,
            gyr_range_rad_s=2000 * DEG,
            mag_range_ut=4900.0,
            drop_rate=0.0,
            name="typical",
        )

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, where: str = "sensor") -> SensorModel:
        """Build from a mapping (e.g. a TOML table). ``base = "ideal" | "typical"`` starts from a preset
        (default ``ideal``); every other key must be a field name (unknown keys are an error).
        """
        d = dict(d)
        base_name = d.pop("base", "ideal")
        presets = {"ideal": cls.ideal, "typical": cls.typical}
        if base_name not in presets:
            raise ConfigError(
                "unknown sensor preset",
                where=where,
                expected="base = 'ideal' or 'typical'",
                found=repr(base_name),
            )
        reject_unknown_keys(
            d,
            (f.name for f in dataclasses.fields(cls)),
            where=where,
            error=ConfigError,
            section="sensor model",
        )
        base = presets[base_name]()
        if "name" not in d:
            d["name"] = base_name if not d else f"{base_name}+custom"
        return dataclasses.replace(base, **d)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able mapping (lists for the vector and matrix)."""
        d = dataclasses.asdict(self)
        if self.hard_iron_ut is not None:
            d["hard_iron_ut"] = list(self.hard_iron_ut)
        if self.soft_iron is not None:
            d["soft_iron"] = [list(r) for r in self.soft_iron]
        return d


@dataclass(frozen=True)
class MagDisturbance:
    """A magnetic disturbance episode: an extra field ``field_ut`` (ENU, µT, fixed in the room: a magnet
    or steel object near the sensor) present from ``start_s`` for ``duration_s`` seconds, faded in and
    out over ``ramp_s`` (smoothstep).
    """

    start_s: float
    duration_s: float
    field_ut: tuple[float, float, float]
    ramp_s: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, "field_ut", _vec3(self.field_ut, "MagDisturbance.field_ut"))
        if not (self.duration_s > 0 and self.ramp_s > 0 and 2 * self.ramp_s <= self.duration_s):
            raise ConfigError(
                "invalid magnetic disturbance episode",
                expected="duration_s > 0 and 0 < ramp_s ≤ duration_s/2",
                found=f"duration_s={self.duration_s}, ramp_s={self.ramp_s}",
            )

    @property
    def stop_s(self) -> float:
        return self.start_s + self.duration_s

    def to_dict(self) -> dict[str, Any]:
        return {
            "start_s": float(self.start_s),
            "stop_s": float(self.stop_s),
            "duration_s": float(self.duration_s),
            "field_enu_ut": list(self.field_ut),
            "ramp_s": float(self.ramp_s),
            "frame": "ENU",
        }


def auto_disturbances(duration_s: float, rng: np.random.Generator) -> tuple[MagDisturbance, ...]:
    """Random episodes for ``disturbances="auto"``: one per ~45 s (none under 20 s), 3–8 s long, 15–40 µT
    in a random direction, each placed at random within its own slot of the middle 15–85 % of the
    session (so they never overlap and leave rest at both ends).
    """
    if duration_s < 20.0:
        return ()
    n = max(1, int(round(duration_s / 45.0)))
    lo, hi = 0.15 * duration_s, 0.85 * duration_s
    slot = (hi - lo) / n
    out = []
    for i in range(n):
        dur = min(rng.uniform(3.0, 8.0), 0.9 * slot)
        start = lo + i * slot + rng.uniform(0.0, slot - dur)
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        out.append(
            MagDisturbance(
                float(start), float(dur), tuple(rng.uniform(15.0, 40.0) * direction), ramp_s=min(0.5, dur / 4)
            )
        )
    return tuple(out)
