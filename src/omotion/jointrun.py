"""Joint angles in the pipeline: ``omotion run --sensor thigh=A --sensor shank=B --joint knee`` and
``omotion fuse SESSION --joint knee``.

The library (:mod:`omotion.anatomy`) computes; this module names the sensors a joint needs, runs the
joint calibration on the session's first seconds (a refusal is a :class:`CalibrationError` with its
reasons, never a silent fallback), turns the angles into the fused file's ``/joint/<name>/angles``
track (:class:`omotion.mcap.JointTrack`) and writes ``joint_<name>.csv`` and ``joint.<name>.json``.

Sensor names: the knee's sensors are ``thigh`` and ``shank``, the elbow's ``upper_arm`` and
``forearm`` (:data:`omotion.anatomy.JOINTS`). ``--joint knee:left`` names the side (default right).
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .conventions import NS_PER_S
from .errors import CalibrationError, ConfigError

__all__ = [
    "JointRequest",
    "JointResult",
    "parse_joint",
    "require_sensors",
    "calibrate_session_joint",
    "compute_joint",
    "joint_track",
    "joint_csv_text",
    "CSV_COLUMNS",
    "strip_mag",
    "check_anatomical_range",
    "ANATOMICAL_FLEXION_DEG",
    "require_mag_calibrations",
    "write_joint_files",
]

#: Columns of ``joint_<name>.csv`` (degrees; time from the session's first sample).
CSV_COLUMNS = (
    "time_s",
    "flexion_deg",
    "adduction_deg",
    "rotation_deg",
    "flexion_sigma_deg",
    "adduction_sigma_deg",
    "rotation_sigma_deg",
)


#: Flexion a joint can reach, degrees (a knee hyperextends ~5-10° at most and flexes to ~140-160°;
#: an elbow hyperextends ~10°, flexes to ~150°), with a margin for the angles' noise. Angles outside
#: on more than :data:`OUT_OF_RANGE_MAX_FRACTION` of the samples mean a wrong calibration (measured:
#: a session with walking instead of swings calibrates "pass" and reads -44.6° flexion), and the
#: joint is refused rather than reported.
ANATOMICAL_FLEXION_DEG = {"knee": (-20.0, 170.0), "elbow": (-25.0, 170.0)}
OUT_OF_RANGE_MAX_FRACTION = 0.01


@dataclass(frozen=True)
class JointRequest:
    """A ``--joint NAME[:SIDE]`` value: the joint, its side, its two sensors (proximal first)."""

    joint: str
    side: str
    proximal: str
    distal: str

    @property
    def csv_name(self) -> str:
        return f"joint_{self.joint}.csv"

    @property
    def json_name(self) -> str:
        return f"joint.{self.joint}.json"


@dataclass(frozen=True)
class JointResult:
    """A joint computed for a session: its request, calibration and angles."""

    request: JointRequest
    calibration: Any  # omotion.anatomy.JointCalibration
    angles: Any  # omotion.anatomy.JointAngles
    t0_ns: int


def parse_joint(text: str) -> JointRequest:
    """``knee``, ``knee:left``, ``elbow:right`` → :class:`JointRequest` (ConfigError otherwise)."""
    from .anatomy import JOINTS

    name, _, side = str(text).strip().partition(":")
    side = side or "right"
    if name not in JOINTS or side not in ("right", "left"):
        raise ConfigError(
            "unknown joint",
            where="--joint",
            expected=" | ".join(f"{j}[:left|right]" for j in JOINTS),
            found=repr(text),
        )
    spec = JOINTS[name]
    return JointRequest(name, side, spec.proximal, spec.distal)


def require_sensors(req: JointRequest, sensors: Sequence[str]) -> None:
    """ConfigError naming the joint's sensors missing from the session."""
    missing = [s for s in (req.proximal, req.distal) if s not in sensors]
    if missing:
        raise ConfigError(
            f"the {req.joint} needs sensors named {req.proximal} and {req.distal}: "
            f"no sensor {' or '.join(missing)} in the session",
            where="--joint",
            expected=f"--sensor {req.proximal}=FILE --sensor {req.distal}=FILE",
            found=", ".join(sensors) or "no sensors",
        )


def require_mag_calibrations(req: JointRequest, cal_errors: Mapping[str, str]) -> None:
    """CalibrationError when one of the joint's sensors could not be calibrated (``cal_errors``:
    sensor → why): its magnetometer as recorded turns its heading by the uncorrected hard iron, and
    the joint's rotation and flexion with it (measured: flexion RMSE 12° on the simulated leg, against
    1° with ``--no-mag``), so the joint is refused rather than computed wrong.
    """
    bad = [s for s in (req.proximal, req.distal) if s in cal_errors]
    if bad:
        raise CalibrationError(
            f"the {req.joint} angles need both sensors' magnetometers calibrated: "
            + "; ".join(f"sensor {s}: {cal_errors[s]}" for s in bad),
            where="--joint",
            expected="a passing calibration of each sensor (a sweep filed with omotion calibrate "
            "--sweep, or the device's stored one), or --no-mag (heading from the hinge)",
            found="no calibration of " + " and ".join(bad),
        )


def strip_mag(rec: Any) -> Any:
    """The recording without its magnetometer (``--no-mag``: fused 6-D, heading from the hinge)."""
    return dataclasses.replace(rec, mag=None)


def calibrate_session_joint(req: JointRequest, recordings: Mapping[str, Any]) -> Any:
    """The joint's sensor-to-segment calibration from the session's first seconds (pose, swings).

    Raises
    ------
    CalibrationError
        A failed verdict (its reasons), no pose, no swings (from :func:`omotion.anatomy.calibrate_joint`).
    """
    from .anatomy import calibrate_joint

    require_sensors(req, tuple(recordings))
    try:
        return calibrate_joint(
            recordings[req.proximal], recordings[req.distal], joint=req.joint, side=req.side, strict=True
        )
    except CalibrationError as exc:
        raise CalibrationError(
            f"{req.joint} calibration refused: {exc}",
            where=f"sensors {req.proximal} and {req.distal}",
        ) from None


def compute_joint(
    req: JointRequest,
    calibration: Any,
    orientations: Mapping[str, Any],
    *,
    no_mag: bool = False,
) -> JointResult:
    """The joint angles from the two sensors' orientations (sensor → Orientation of the main filter)."""
    from .anatomy import joint_angles

    require_sensors(req, tuple(orientations))
    o1, o2 = orientations[req.proximal], orientations[req.distal]
    ja = joint_angles(o1, o2, calibration, no_mag=no_mag)
    check_anatomical_range(req, ja.angles_deg[:, 0])
    return JointResult(req, calibration, ja, int(min(o1.time_ns[0], o2.time_ns[0])))


def check_anatomical_range(req: JointRequest, flexion_deg: np.ndarray) -> None:
    """CalibrationError when the flexion leaves the joint's range (:data:`ANATOMICAL_FLEXION_DEG`) on
    more than :data:`OUT_OF_RANGE_MAX_FRACTION` of the samples.
    """
    lo, hi = ANATOMICAL_FLEXION_DEG[req.joint]
    fl = np.asarray(flexion_deg, dtype=float)
    out = ~((fl >= lo) & (fl <= hi))
    frac = float(np.mean(out)) if len(fl) else 0.0
    if frac > OUT_OF_RANGE_MAX_FRACTION:
        raise CalibrationError(
            f"{req.joint} angles outside the anatomical range: the joint calibration is wrong (were the "
            "swings done as the protocol asks, standing, after the still pose?)",
            where=f"sensors {req.proximal} and {req.distal}",
            expected=f"flexion within {lo:g}..{hi:g}° on ≥ {100 * (1 - OUT_OF_RANGE_MAX_FRACTION):g} % "
            "of the samples",
            found=f"{100 * frac:.1f} % outside (flexion {np.nanmin(fl):.1f} to {np.nanmax(fl):.1f}°)",
        )


def _sigma_deg(res: JointResult) -> np.ndarray:
    s = res.angles.sigma_deg
    return np.full_like(res.angles.angles_deg, np.nan) if s is None else np.asarray(s, dtype=float)


def joint_track(res: JointResult) -> Any:
    """The fused file's track of the joint (:class:`omotion.mcap.JointTrack`, radians)."""
    from .mcap import JointTrack

    ja = res.angles
    return JointTrack(
        name=res.request.joint,
        time_ns=np.asarray(ja.time_ns, dtype=np.int64),
        angles_rad=np.deg2rad(np.asarray(ja.angles_deg, dtype=float)),
        sigma_rad=np.deg2rad(_sigma_deg(res)),
        side=res.request.side,
        no_mag=bool(ja.no_mag),
        calibration=res.calibration.to_dict(),
    )


def joint_csv_text(time_ns: np.ndarray, angles_deg: np.ndarray, sigma_deg: np.ndarray, t0_ns: int) -> str:
    """``joint_<name>.csv``: :data:`CSV_COLUMNS`, time in s from ``t0_ns``, angles to 1e-4°."""
    t = (np.asarray(time_ns, dtype=np.int64) - int(t0_ns)) / NS_PER_S
    data = np.column_stack([t, angles_deg, sigma_deg])
    buf = io.StringIO()
    buf.write(",".join(CSV_COLUMNS) + "\n")
    np.savetxt(buf, data, fmt=["%.6f"] + ["%.4f"] * 6, delimiter=",")
    return buf.getvalue()


def write_joint_files(res: JointResult, out_dir: str | os.PathLike[str], *, overwrite: bool) -> list[str]:
    """``joint_<name>.csv`` and ``joint.<name>.json`` in ``out_dir`` (atomic); their names."""
    from pathlib import Path

    from .reports.html import write_text_atomic

    out = Path(out_dir)
    req = res.request
    write_text_atomic(
        out / req.csv_name,
        joint_csv_text(res.angles.time_ns, res.angles.angles_deg, _sigma_deg(res), res.t0_ns),
        overwrite=overwrite,
    )
    write_text_atomic(
        out / req.json_name,
        json.dumps(res.calibration.to_dict(), indent=2, sort_keys=True),
        overwrite=overwrite,
    )
    return [req.csv_name, req.json_name]
