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
    "joint_time_base",
    "recordings_on_time_base",
    "orientation_at",
    "result_from_track",
    "auto_no_mag_reason",
    "MAG_DISTURBED_MAX_FRACTION",
    "JointFusion",
    "fuse_for_joint",
]

#: A joint sensor whose main filter flags the magnetic field disturbed on more than this fraction of
#: its samples gives the joint no heading to trust (measured on the simulated leg: 0.0 % flagged with
#: calibrated magnetometers, 47-76 % uncalibrated, 48 % with a 40 s disturbance in 80 s).
MAG_DISTURBED_MAX_FRACTION = 0.10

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
    #: Why the heading came from the hinge although ``--no-mag`` was not asked for ("" otherwise).
    no_mag_reason: str = ""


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


def auto_no_mag_reason(
    req: JointRequest,
    cal_errors: Mapping[str, str] | None = None,
    orientations: Mapping[str, Any] | None = None,
) -> str:
    """Why the joint's heading must come from the hinge (automatic ``--no-mag``), "" when both
    magnetometers can be used.

    Either sensor is enough: the joint angles depend on the two segments' *relative* heading, which
    one wrong magnetometer spoils as much as two (measured: an uncalibrated pair gives flexion RMSE
    12.1°, rotation 65°, against 1.02° / 1.15° from the hinge). Reasons: a joint sensor without a
    usable calibration (``cal_errors``: sensor → why), or whose orientation (``orientations``: sensor
    → the main filter's Orientation) flags the field disturbed on more than
    :data:`MAG_DISTURBED_MAX_FRACTION` of its samples.
    """
    reasons = []
    for s in (req.proximal, req.distal):
        if cal_errors and s in cal_errors:
            reasons.append(f"sensor {s}: magnetometer not calibrated ({cal_errors[s]})")
            continue
        o = (orientations or {}).get(s)
        flags = getattr(o, "flags", None) or {}
        fl = flags.get("mag_disturbed")
        if fl is not None and len(fl):
            frac = float(np.mean(np.asarray(fl, dtype=bool)))
            if frac > MAG_DISTURBED_MAX_FRACTION:
                reasons.append(
                    f"sensor {s}: magnetic field disturbed on {100 * frac:.0f} % of the samples "
                    f"(more than {100 * MAG_DISTURBED_MAX_FRACTION:.0f} %)"
                )
    return "; ".join(reasons)


@dataclass(frozen=True)
class JointFusion:
    """Every sensor of a session fused, with the joint's magnetometer decision applied.

    ``recordings``: what was fused (without the magnetometer where the heading comes from the hinge;
    the fused file stores these); ``orientations``: sensor → filter name → Orientation, the main
    filter first; ``no_mag_reason``: why the joint's sensors were fused without their magnetometers
    although ``--no-mag`` was not asked for ("" otherwise).
    """

    recordings: dict[str, Any]
    orientations: dict[str, dict[str, Any]]
    no_mag_reason: str = ""


def fuse_for_joint(
    req: JointRequest | None,
    recordings: Mapping[str, Any],
    fuse_one: Any,
    *,
    no_mag: bool = False,
    cal_errors: Mapping[str, str] | None = None,
) -> JointFusion:
    """Fuse every sensor (``fuse_one(sensor, recording) -> {filter: Orientation}``, main filter first)
    and decide the joint's heading source: the one rule for ``omotion run`` and ``omotion fuse``.

    ``no_mag`` (asked for): every sensor without its magnetometer. Otherwise, for a joint, the
    automatic ``--no-mag`` of :func:`auto_no_mag_reason`: first on the calibrations (``cal_errors``,
    known before fusing), then on the main filter's disturbance flags (known after): the joint's two
    sensors are fused again without their magnetometers; the other sensors keep theirs.
    """
    joint_sensors = () if req is None else (req.proximal, req.distal)
    auto = auto_no_mag_reason(req, cal_errors) if req is not None and not no_mag else ""

    def six_d(n: str) -> bool:
        return no_mag or (bool(auto) and n in joint_sensors)

    used = {n: strip_mag(r) if six_d(n) else r for n, r in recordings.items()}
    out = {n: fuse_one(n, r) for n, r in used.items()}
    if req is not None and not no_mag and not auto:
        main = {n: next(iter(out[n].values())) for n in joint_sensors}
        auto = auto_no_mag_reason(req, None, main)
        if auto:
            for n in joint_sensors:
                used[n] = strip_mag(recordings[n])
                out[n] = fuse_one(n, used[n])
    return JointFusion(used, out, auto)


def strip_mag(rec: Any) -> Any:
    """The recording without its magnetometer (``--no-mag``: fused 6-D, heading from the hinge)."""
    return dataclasses.replace(rec, mag=None)


def joint_time_base(req: JointRequest, times: Mapping[str, np.ndarray]) -> np.ndarray:
    """The joint's sample times (int64 ns, the reference clock): the proximal sensor's samples inside
    the distal sensor's span. Aligned sensors keep their own timestamps (``omotion.ingest.align``);
    the distal one is interpolated onto these.
    """
    tp = np.asarray(times[req.proximal], dtype=np.int64)
    td = np.asarray(times[req.distal], dtype=np.int64)
    if len(tp) == len(td) and np.array_equal(tp, td):
        return tp
    t = tp[(tp >= td[0]) & (tp <= td[-1])]
    if len(t) < 2:
        raise CalibrationError(
            f"the {req.joint}'s two sensors do not overlap in time",
            where=f"sensors {req.proximal} and {req.distal}",
            expected="recordings on one clock covering the same span (omotion ingest aligns them)",
            found=f"{len(t)} common samples",
        )
    return t


def _interp_rows(t_new: np.ndarray, t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Linear interpolation of the rows of ``x`` (N, ...) from times ``t`` to ``t_new`` (int64 ns)."""
    x = np.asarray(x, dtype=np.float64)
    tn = (np.asarray(t_new, dtype=np.int64) - t[0]).astype(np.float64)
    to = (np.asarray(t, dtype=np.int64) - t[0]).astype(np.float64)
    flat = x.reshape(len(x), -1)
    out = np.stack([np.interp(tn, to, flat[:, k]) for k in range(flat.shape[1])], axis=1)
    return out.reshape((len(tn),) + x.shape[1:])


def recordings_on_time_base(req: JointRequest, recordings: Mapping[str, Any]) -> tuple[Any, Any]:
    """(proximal, distal) recordings on :func:`joint_time_base`: the proximal's own samples, the
    distal's acc, gyr and mag linearly interpolated at those times (within a sample of each other at
    the same rate; the joint calibration needs one time base). Unchanged when they share one already.
    """
    from .ingest.align import cut_recording

    rp, rd = recordings[req.proximal], recordings[req.distal]
    t = joint_time_base(req, {req.proximal: rp.time_ns, req.distal: rd.time_ns})
    if len(t) == len(rd) and np.array_equal(t, rd.time_ns) and np.array_equal(t, rp.time_ns):
        return rp, rd
    tp = np.asarray(rp.time_ns, dtype=np.int64)
    a = int(np.searchsorted(tp, t[0]))
    rp = cut_recording(rp, a, a + len(t))
    td = np.asarray(rd.time_ns, dtype=np.int64)
    rd = dataclasses.replace(
        rd,
        time_ns=t.copy(),
        acc=_interp_rows(t, td, rd.acc),
        gyr=_interp_rows(t, td, rd.gyr),
        mag=None if rd.mag is None else _interp_rows(t, td, rd.mag),
        truth=None,
        extra={},
    )
    return rp, rd


def orientation_at(o: Any, time_ns: np.ndarray) -> Any:
    """An Orientation at other times (inside its span): quaternions by slerp, the 1σ and covariance
    linearly; flags and diagnostics dropped (not used by the joint).
    """
    from scipy.spatial.transform import Rotation, Slerp

    from .conventions import wxyz_to_xyzw, xyzw_to_wxyz

    t = np.asarray(time_ns, dtype=np.int64)
    to = np.asarray(o.time_ns, dtype=np.int64)
    if len(t) == len(to) and np.array_equal(t, to):
        return o
    rel = lambda x: (np.asarray(x, dtype=np.int64) - to[0]).astype(np.float64)  # noqa: E731
    q = xyzw_to_wxyz(Slerp(rel(to), Rotation.from_quat(wxyz_to_xyzw(o.quat)))(rel(t)).as_quat())
    return dataclasses.replace(
        o,
        time_ns=t.copy(),
        quat=q,
        euler_deg=_interp_rows(t, to, o.euler_deg),
        sigma_deg=None if o.sigma_deg is None else _interp_rows(t, to, o.sigma_deg),
        cov_rad2=None if o.cov_rad2 is None else _interp_rows(t, to, o.cov_rad2),
        gyro_bias_rad_s=None,
        flags={},
        diagnostics={},
    )


def calibrate_session_joint(req: JointRequest, recordings: Mapping[str, Any]) -> Any:
    """The joint's sensor-to-segment calibration from the session's first seconds (pose, swings), on
    the joint's time base (:func:`recordings_on_time_base`).

    Raises
    ------
    CalibrationError
        A failed verdict (its reasons), no pose, no swings (from :func:`omotion.anatomy.calibrate_joint`).
    """
    from .anatomy import calibrate_joint

    require_sensors(req, tuple(recordings))
    rp, rd = recordings_on_time_base(req, recordings)
    try:
        return calibrate_joint(rp, rd, joint=req.joint, side=req.side, strict=True)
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
    no_mag_reason: str = "",
) -> JointResult:
    """The joint angles from the two sensors' orientations (sensor → Orientation of the main filter);
    ``no_mag_reason`` (:func:`auto_no_mag_reason`) implies ``no_mag``.
    """
    from .anatomy import joint_angles

    require_sensors(req, tuple(orientations))
    o1, o2 = orientations[req.proximal], orientations[req.distal]
    t0 = int(min(o1.time_ns[0], o2.time_ns[0]))
    t = joint_time_base(req, {req.proximal: o1.time_ns, req.distal: o2.time_ns})
    o1, o2 = orientation_at(o1, t), orientation_at(o2, t)
    ja = joint_angles(o1, o2, calibration, no_mag=no_mag or bool(no_mag_reason))
    check_anatomical_range(req, ja.angles_deg[:, 0])
    return JointResult(req, calibration, ja, t0, no_mag_reason)


def result_from_track(track: Any, t0_ns: int) -> JointResult:
    """The :class:`JointResult` a fused file's joint track holds (:class:`omotion.mcap.JointTrack`:
    angles, 1σ, side, heading and the calibration record), for a report of that file; ``t0_ns`` the
    session's first sample (the CSV's and the report's time origin).
    """
    from .anatomy import JointAngles, JointCalibration

    req = parse_joint(f"{track.name}:{track.side}")
    sig = np.asarray(track.sigma_deg, dtype=float)
    return JointResult(
        request=req,
        calibration=JointCalibration.from_dict(track.calibration),
        angles=JointAngles(
            joint=track.name,
            side=track.side,
            time_ns=np.asarray(track.time_ns, dtype=np.int64),
            angles_deg=np.asarray(track.angles_deg, dtype=float),
            sigma_deg=sig if np.isfinite(sig).any() else None,
            no_mag=bool(track.no_mag),
        ),
        t0_ns=int(t0_ns),
        no_mag_reason=str(track.no_mag_reason),
    )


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
        no_mag_reason=res.no_mag_reason,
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
