"""The anatomy package's typed records: joints, calibration parameters, segment and joint calibrations.

Frozen dataclasses with ``to_dict`` / ``from_dict`` (JSON-able: ``calibration.json``'s anatomy part and
the session metadata); ``from_dict`` rejects unknown keys and malformed values with the calibration
error's message shape. The algorithms that fill them are in :mod:`omotion.anatomy.segment`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..config import reject_unknown_keys
from ..errors import CalibrationError
from ..records import GateResult

__all__ = ["JOINTS", "JointCalibration", "JointSpec", "SegmentCalibration", "SegmentCalibrationParams"]

LEVELS = ("pass", "warn", "fail")


@dataclass(frozen=True)
class JointSpec:
    """A hinge joint: its segments (proximal first) and the sign that makes flexion positive.

    ``flexion_sign``: flexion = this × the distal segment's rotation about the proximal ``z``
    (knee −1: the shank's distal end goes back; elbow +1: the forearm comes forward).
    """

    name: str
    proximal: str
    distal: str
    flexion_sign: float


#: The joints :func:`calibrate_joint` knows.
JOINTS: dict[str, JointSpec] = {
    "knee": JointSpec("knee", "thigh", "shank", -1.0),
    "elbow": JointSpec("elbow", "upper_arm", "forearm", +1.0),
}


@dataclass(frozen=True)
class SegmentCalibrationParams:
    """Thresholds and settings of the sensor-to-segment calibration (units in the names).

    Attributes
    ----------
    still_min_s : float
        Shortest still pose accepted, s (3).
    still_gyr_rad_s : float
        Still when every sensor's |ω| (1-s median filtered) stays under this, rad/s (0.15: the
        gyroscope's uncorrected bias is ≤ ~0.05 rad/s).
    still_acc_dev_mps2 : float
        ... and every |a| stays within this of 1 g, m/s² (0.3: an uncalibrated accelerometer is
        within ~0.15).
    swings_max_s : float
        Default swing window: from the end of the pose, at most this long, s (25) ...
    swings_pause_s : float
        ... ending earlier at the first still span this long after the swings began, s (1).
    swings_min : int
        Fewest swings accepted (5).
    swing_min_deg : float
        A swing is a flexion peak over this, returning below half of it, degrees (20).
    motion_min_deg : float
        Least excursion of the proximal segment about the axis that tells its front from its
        back, degrees (10).
    axis_sigma_deg_warn, axis_sigma_deg_fail : float
        1σ of either joint axis, degrees (1, 3).
    residual_ratio_warn, residual_ratio_fail : float
        Rms residual of ``‖ω1×j1‖ − ‖ω2×j2‖`` over the rms of ``‖ω2×j2‖`` (0.2, 0.4).
    perpendicular_deg_warn, perpendicular_deg_fail : float
        Largest departure of the angle between axis and long axis from 90°, degrees (20, 35).
    axis_tilt_mismatch_deg_warn, axis_tilt_mismatch_deg_fail : float
        The axis' tilt from the horizontal in the pose seen by the two sensors: largest difference,
        degrees (6, 15) (a hinge's axis is one line; in the pose both see it at the same tilt).
    posture_sigma_deg : float
        Prior 1σ of the pose's segments from vertical, degrees (2).
    axis_sigma_floor_deg : float
        Systematic 1σ added (in quadrature) to the fitted axis' 1σ in the mounting's uncertainty,
        degrees (2: the simulator's typical 1 % gyroscope scale and 0.3° misalignment bias the axis
        by 1–3° while the fit's own 1σ says 0.3–0.5°; not used by the gate).
    gyr_lowpass_hz : float
        The gyroscopes are low-passed (zero phase) before the fit, Hz (5: flexion–extension lives
        below; the soft tissue's wobble above; 0 turns it off).
    gn_iterations : int
        Gauss–Newton iterations (30).
    """

    still_min_s: float = 3.0
    still_gyr_rad_s: float = 0.15
    still_acc_dev_mps2: float = 0.3
    swings_max_s: float = 25.0
    swings_pause_s: float = 1.0
    swings_min: int = 5
    swing_min_deg: float = 20.0
    motion_min_deg: float = 10.0
    axis_sigma_deg_warn: float = 1.0
    axis_sigma_deg_fail: float = 3.0
    residual_ratio_warn: float = 0.2
    residual_ratio_fail: float = 0.4
    perpendicular_deg_warn: float = 20.0
    perpendicular_deg_fail: float = 35.0
    axis_tilt_mismatch_deg_warn: float = 6.0
    axis_tilt_mismatch_deg_fail: float = 15.0
    posture_sigma_deg: float = 2.0
    axis_sigma_floor_deg: float = 2.0
    gyr_lowpass_hz: float = 5.0
    gn_iterations: int = 30

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, int | float) or not np.isfinite(v) or v < 0:
                raise CalibrationError(
                    f"SegmentCalibrationParams.{f.name}: invalid value",
                    expected="a finite number ≥ 0",
                    found=repr(v),
                )

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, where: str = "anatomy parameters") -> SegmentCalibrationParams:
        reject_unknown_keys(
            d,
            (f.name for f in dataclasses.fields(cls)),
            where=where,
            error=CalibrationError,
            section="anatomy",
        )
        return cls(**d)


@dataclass(frozen=True)
class SegmentCalibration:
    """How one sensor sits on its segment.

    ``segment_to_sensor``: (4,) wxyz, rotates segment-frame vectors into the sensor frame
    (``Q_segment = q_sensor ⊗ segment_to_sensor``). ``sigma_deg``: (3,) 1σ of small rotations of the
    segment frame about its x, y, z. ``long_axis`` / ``joint_axis``: (3,) unit vectors in the sensor
    frame (gravity in the pose; the fitted hinge axis, sign fixed). ``gyr_bias_rad_s``: (3,) mean
    gyroscope of the pose.
    """

    segment: str
    segment_to_sensor: np.ndarray
    sigma_deg: np.ndarray
    long_axis: np.ndarray
    joint_axis: np.ndarray
    gyr_bias_rad_s: np.ndarray
    serial: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "segment": self.segment,
            "segment_to_sensor_wxyz": [float(x) for x in self.segment_to_sensor],
            "sigma_deg": [float(x) for x in self.sigma_deg],
            "long_axis": [float(x) for x in self.long_axis],
            "joint_axis": [float(x) for x in self.joint_axis],
            "gyr_bias_rad_s": [float(x) for x in self.gyr_bias_rad_s],
            "serial": self.serial,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SegmentCalibration:
        reject_unknown_keys(
            d,
            (
                "segment",
                "segment_to_sensor_wxyz",
                "sigma_deg",
                "long_axis",
                "joint_axis",
                "gyr_bias_rad_s",
                "serial",
            ),
            where="segment calibration",
            error=CalibrationError,
            section="segment",
        )

        def vec(key: str, n: int) -> np.ndarray:
            a = np.asarray(d.get(key), dtype=float)
            if a.shape != (n,) or not np.isfinite(a).all():
                raise CalibrationError(
                    f"segment calibration: invalid {key}",
                    expected=f"{n} finite numbers",
                    found=repr(d.get(key)),
                )
            return a

        q = vec("segment_to_sensor_wxyz", 4)
        if abs(np.linalg.norm(q) - 1.0) > 1e-6:
            raise CalibrationError(
                "segment calibration: segment_to_sensor_wxyz is not a unit quaternion",
                expected="norm 1 ± 1e-6",
                found=f"norm {np.linalg.norm(q):.6g}",
            )
        return cls(
            segment=str(d["segment"]),
            segment_to_sensor=q,
            sigma_deg=vec("sigma_deg", 3),
            long_axis=vec("long_axis", 3),
            joint_axis=vec("joint_axis", 3),
            gyr_bias_rad_s=vec("gyr_bias_rad_s", 3),
            serial=d.get("serial"),
        )


@dataclass(frozen=True)
class JointCalibration:
    """The sensor-to-segment calibration of a hinge joint's two sensors, with its verdict.

    ``still_s`` / ``swings_s``: the windows used (s from the recordings' first sample); ``swings``:
    the flexion–extension swings counted; ``metrics``: axis 1σ, residual ratio, angles (degrees).
    """

    joint: str
    side: str
    proximal: SegmentCalibration
    distal: SegmentCalibration
    gate: GateResult
    still_s: tuple[float, float]
    swings_s: tuple[float, float]
    swings: int
    metrics: dict[str, float] = field(default_factory=dict)

    @property
    def spec(self) -> JointSpec:
        return JOINTS[self.joint]

    def to_dict(self) -> dict[str, Any]:
        """JSON-able (``calibration.json`` ``anatomy`` section; the session metadata)."""
        return {
            "joint": self.joint,
            "side": self.side,
            "proximal": self.proximal.to_dict(),
            "distal": self.distal.to_dict(),
            "gate": {
                "verdict": self.gate.verdict,
                "reasons": list(self.gate.reasons),
                "thresholds": dict(self.gate.thresholds),
            },
            "still_s": [float(x) for x in self.still_s],
            "swings_s": [float(x) for x in self.swings_s],
            "swings": int(self.swings),
            "metrics": {k: float(v) for k, v in self.metrics.items()},
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> JointCalibration:
        keys = ("joint", "side", "proximal", "distal", "gate", "still_s", "swings_s", "swings", "metrics")
        reject_unknown_keys(d, keys, where="joint calibration", error=CalibrationError, section="anatomy")
        if d.get("joint") not in JOINTS:
            raise CalibrationError(
                "joint calibration: unknown joint", expected=" or ".join(JOINTS), found=repr(d.get("joint"))
            )
        if d.get("side") not in ("right", "left"):
            raise CalibrationError(
                "joint calibration: invalid side", expected="right or left", found=repr(d.get("side"))
            )
        g = d.get("gate") or {}
        if g.get("verdict") not in LEVELS:
            raise CalibrationError(
                "joint calibration: invalid verdict",
                expected="pass, warn or fail",
                found=repr(g.get("verdict")),
            )
        return cls(
            joint=d["joint"],
            side=d["side"],
            proximal=SegmentCalibration.from_dict(d["proximal"]),
            distal=SegmentCalibration.from_dict(d["distal"]),
            gate=GateResult(g["verdict"], tuple(g.get("reasons", ())), dict(g.get("thresholds", {}))),
            still_s=(float(d["still_s"][0]), float(d["still_s"][1])),
            swings_s=(float(d["swings_s"][0]), float(d["swings_s"][1])),
            swings=int(d["swings"]),
            metrics={k: float(v) for k, v in (d.get("metrics") or {}).items()},
        )
