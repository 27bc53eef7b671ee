"""Is a calibration usable? One validator for every way a calibration comes in and every use of it.

:func:`validate_calibration` checks the values of a :class:`~omotion.records.Calibration` against
physical bounds (:class:`CalibrationLimits`); :func:`check_device` checks that a calibration belongs to
the recording it is applied to, :func:`check_sweep_device` that a sweep belongs to the session it
calibrates. They are called by :func:`omotion.calibration.io.calibration_from_dict` (so on every load
of ``calibration.json`` and of a fused file's calibration), by :func:`omotion.calibration.apply` (on
every use, so ``fusion.prepare_inputs`` too), before :func:`~omotion.calibration.io.save_calibration`
writes a record and by the report. Every refusal is a :class:`~omotion.errors.CalibrationError` naming
the field, what was expected and what was found.

Bounds (docs/decisions.md, "Calibration validation", gives the measured values they were set against:
4 Tyrex phone sweeps and 7 fitted BROAD trials have FITTING singular values 0.93–1.08, condition number
≤ 1.16, offsets ≤ 553 µT, field 44–47 µT, gyroscope bias ≤ 0.009 rad/s):

* magnetometer ``fitting`` (``M = FITTING · (m − OFFSET)``): finite, ``det > 0`` (a negative
  determinant is a reflection: it swaps the frame's handedness and so mirrors every heading), singular
  values in ``[0.2, 5]`` (a raw 50 µT reads 10–250 µT calibrated) and condition number ``σmax/σmin ≤ 10``.
  The condition number is the axis ratio of the raw field ellipsoid; real soft iron gives ≤ 1.16, and
  above 10 one axis of the field barely varies in the data (not a 3-D sweep, or a corrupted matrix),
  while the noise along that axis is amplified ten times more than along the others.
* ``offset_ut``: finite and ``|OFFSET_i| ≤`` the magnetometer's full-scale range, taken from the device
  profile (``mag_range_ut``: 4900 µT for ``o-motion``), else :data:`FALLBACK_MAG_RANGE_UT`: a
  magnetometer cannot read an offset beyond its range.
* ``field_ut``: finite, in ``[10, 200]`` µT: the geomagnetic field is 22–67 µT at the Earth's surface,
  so both ends leave a margin of about 2–3× for indoor distortion.
* ``gyro_bias_rad_s``: finite, ``|b_i| ≤ 0.5`` rad/s (28.6 °/s): six times the ±5 °/s zero-rate offset
  of consumer MEMS gyroscopes (MPU-9250 class) and above anything the rest detector can measure
  (``RestParams.gyr_mean_max_rad_s``, 0.15 rad/s by default).
* accelerometer ``bias_m_s2``: finite, ``|b_i| ≤ 3`` m/s² (0.31 g; consumer MEMS zero-g offsets are
  ±40–150 mg); ``matrix``: finite, ``det > 0``, singular values in ``[0.8, 1.25]`` (so condition number
  ≤ 1.56): datasheet sensitivity tolerances are ±3 %.
* ``metrics.dip_deg`` (used by the filters): absent, null, or finite in ``[−90, 90]`` (checked with the
  other metrics' kinds by :class:`~omotion.calibration.metrics.MagMetrics` when it is made).
* ``gate``: a verdict ``pass`` | ``warn`` | ``fail`` is required: a calibration without one is refused
  when used or saved, never taken as a pass.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import CalibrationError
from ..records import VERDICTS, Calibration, GateResult, Recording
from .metrics import MagMetrics

#: Magnetometer full-scale range (µT) used when the device profile gives none: above the ±4912 µT of
#: the AK8963 class, the widest of common MEMS magnetometers (LIS3MDL ±1600, BMM150 ±1300/±2500 µT).
FALLBACK_MAG_RANGE_UT = 5000.0

#: ``provenance`` key where an explicit ``--allow-other-device`` is recorded.
OTHER_DEVICE_KEY = "other_device_allowed"


@dataclass(frozen=True)
class CalibrationLimits:
    """Physical bounds a usable calibration lies within (see the module docstring for why).

    Attributes
    ----------
    mag_range_ut
        Largest ``|offset_ut|`` component, µT (the magnetometer's full-scale range).
    fitting_sv_min, fitting_sv_max
        Range of the singular values of FITTING (gain, calibrated µT per raw µT).
    fitting_max_condition
        Largest condition number ``σmax / σmin`` of FITTING.
    field_min_ut, field_max_ut
        Range of ``field_ut``, µT.
    gyro_bias_max_rad_s
        Largest ``|gyro_bias_rad_s|`` component, rad/s.
    acc_bias_max_m_s2
        Largest ``|acc.bias_m_s2|`` component, m/s².
    acc_sv_min, acc_sv_max
        Range of the singular values of the accelerometer matrix.
    """

    mag_range_ut: float = FALLBACK_MAG_RANGE_UT
    fitting_sv_min: float = 0.2
    fitting_sv_max: float = 5.0
    fitting_max_condition: float = 10.0
    field_min_ut: float = 10.0
    field_max_ut: float = 200.0
    gyro_bias_max_rad_s: float = 0.5
    acc_bias_max_m_s2: float = 3.0
    acc_sv_min: float = 0.8
    acc_sv_max: float = 1.25


def limits_for(recording: Recording | None = None) -> CalibrationLimits:
    """The limits for a calibration of ``recording``: the magnetometer range of its device profile
    (the profile named by ``info.source_format``; the default profile when ``recording`` is None or its
    format names no profile), else :data:`FALLBACK_MAG_RANGE_UT`.
    """
    from ..ingest.profiles import DEFAULT_PROFILE, available_profiles, load_profile

    name = DEFAULT_PROFILE
    if recording is not None:
        fmt = str(recording.info.source_format or "")
        fmt = DEFAULT_PROFILE if fmt == "omotion" else fmt
        if fmt in available_profiles():
            name = fmt
    rng = load_profile(name).mag_range_ut
    return CalibrationLimits(mag_range_ut=float(rng) if rng else FALLBACK_MAG_RANGE_UT)


def _fmt(a: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in np.asarray(a, dtype=float).ravel()) + "]"


def _finite(where: str, field: str, a: Any, shape: tuple[int, ...], unit: str) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise CalibrationError(
            f"{field} is not numeric", where=where, expected=f"{shape} numbers ({unit})", found=str(exc)
        ) from exc
    if arr.shape != shape:
        raise CalibrationError(
            f"{field} has the wrong shape", where=where, expected=f"shape {shape}", found=f"shape {arr.shape}"
        )
    if not np.isfinite(arr).all():
        raise CalibrationError(
            f"{field} is not finite", where=where, expected=f"finite values ({unit})", found=_fmt(arr)
        )
    return arr


def _bounded(where: str, field: str, v: np.ndarray, limit: float, unit: str, why: str) -> None:
    worst = float(np.abs(v).max())
    if worst > limit:
        raise CalibrationError(
            f"{field} is out of the physical range ({why})",
            where=where,
            expected=f"|{field}| <= {limit:g} {unit} on every axis",
            found=f"{_fmt(v)} {unit}",
        )


def _matrix(
    where: str, field: str, a: Any, sv_min: float, sv_max: float, max_cond: float | None, what: str
) -> None:
    m = _finite(where, field, a, (3, 3), "dimensionless gain")
    sv = np.linalg.svd(m, compute_uv=False)
    sign, _ = np.linalg.slogdet(m)
    found = f"singular values {_fmt(sv)}, det {float(np.linalg.det(m)):.6g}"
    if not sv[-1] > sv[0] * 1e-12:
        raise CalibrationError(
            f"{field} is singular (rank < 3): it cannot map {what}",
            where=where,
            expected="a 3×3 matrix of rank 3 with det > 0",
            found=found,
        )
    if sign < 0:
        raise CalibrationError(
            f"{field} is a reflection (det < 0): it would mirror every direction",
            where=where,
            expected="det > 0",
            found=found,
        )
    cond = float(sv[0] / sv[-1])
    if max_cond is not None and cond > max_cond:
        raise CalibrationError(
            f"{field} is ill-conditioned (condition number {cond:.4g})",
            where=where,
            expected=f"condition number <= {max_cond:g}",
            found=found,
        )
    if sv[-1] < sv_min or sv[0] > sv_max:
        raise CalibrationError(
            f"{field} scale is out of the physical range",
            where=where,
            expected=f"singular values in [{sv_min:g}, {sv_max:g}]",
            found=found,
        )


def validate_calibration(
    calibration: Calibration, *, where: str = "calibration", limits: CalibrationLimits | None = None
) -> Calibration:
    """Check that ``calibration``'s numbers are usable (module docstring); return it unchanged.

    Raises
    ------
    CalibrationError
        No gate verdict, or naming the first field that is non-finite, of the wrong shape, or out of
        its bound.
    """
    lim = limits if limits is not None else limits_for(None)
    gate = calibration.gate
    if not isinstance(gate, GateResult) or gate.verdict not in VERDICTS:
        raise CalibrationError(
            "calibration has no gate verdict" if gate is None else "gate verdict malformed",
            where=where,
            expected="a gate verdict pass | warn | fail (a calibration without one is never a pass)",
            found=repr(getattr(gate, "verdict", gate))[:80],
        )
    bias = _finite(where, "gyro_bias_rad_s", calibration.gyro_bias_rad_s, (3,), "rad/s")
    _bounded(
        where,
        "gyro_bias_rad_s",
        bias,
        lim.gyro_bias_max_rad_s,
        "rad/s",
        "a gyroscope zero-rate offset is a few °/s",
    )
    m = calibration.mag
    if m is not None:
        off = _finite(where, "offset_ut", m.offset_ut, (3,), "µT")
        _bounded(where, "offset_ut", off, lim.mag_range_ut, "µT", "the magnetometer's full-scale range")
        _matrix(
            where,
            "fitting",
            m.fitting,
            lim.fitting_sv_min,
            lim.fitting_sv_max,
            lim.fitting_max_condition,
            "the raw field to a calibrated one",
        )
        f = _finite(where, "field_ut", m.field_ut, (), "µT")
        if not lim.field_min_ut <= float(f) <= lim.field_max_ut:
            raise CalibrationError(
                "field_ut is not a geomagnetic field strength",
                where=where,
                expected=f"{lim.field_min_ut:g}–{lim.field_max_ut:g} µT",
                found=f"{float(f):.6g} µT",
            )
        # the metrics' kinds and bounds (every number a float a report can show, ``dip_deg`` in
        # [-90, 90]) are checked when a MagMetrics is made (omotion.calibration.metrics)
        if not isinstance(m.metrics, MagMetrics):
            raise CalibrationError(
                "metrics is malformed", where=where, expected="MagMetrics", found=type(m.metrics).__name__
            )
    a = calibration.acc
    if a is not None:
        ab = _finite(where, "acc.bias_m_s2", a.bias_m_s2, (3,), "m/s²")
        _bounded(
            where,
            "acc.bias_m_s2",
            ab,
            lim.acc_bias_max_m_s2,
            "m/s²",
            "an accelerometer zero-g offset is at most about 0.15 g",
        )
        _matrix(
            where,
            "acc.matrix",
            a.matrix,
            lim.acc_sv_min,
            lim.acc_sv_max,
            None,
            "the raw specific force to a calibrated one",
        )
    return calibration


def _serial(x: Any) -> str:
    return str(x or "").strip()


def check_device(calibration: Calibration, recording: Recording, *, where: str | None = None) -> None:
    """Raise CalibrationError unless ``calibration`` was made on ``recording``'s device.

    The serials (``calibration.device["serial"]``, ``recording.info.serial``) must be equal; both
    absent passes (formats without serials, e.g. BROAD). A calibration without a serial for a recording
    with one is refused too (it cannot be checked). An override made with :func:`allow_other_device`
    for exactly these two serials, recorded in ``calibration.provenance``, passes.
    """
    cal_serial = _serial((calibration.device or {}).get("serial"))
    rec_serial = _serial(recording.info.serial)
    if cal_serial == rec_serial:
        return
    ok = (calibration.provenance or {}).get(OTHER_DEVICE_KEY)
    if (
        isinstance(ok, dict)
        and _serial(ok.get("session_serial")) == rec_serial
        and _serial(ok.get("calibration_serial")) == cal_serial
    ):
        return
    src = _serial((calibration.source or {}).get("session"))
    raise CalibrationError(
        "calibration was made on another device"
        + (f" (session {src})" if src else "")
        + "; --allow-other-device uses it anyway (recorded in the output)",
        where=where or recording.info.session or "recording",
        expected=f"a calibration of device serial {rec_serial or '(none)'}",
        found=f"serial {cal_serial or '(none: the calibration names no device serial)'}",
    )


def allow_other_device(calibration: Calibration, recording: Recording, command: str) -> Calibration:
    """``calibration`` with an explicit override of :func:`check_device` for ``recording`` recorded in
    its provenance (unchanged when the serials already match).
    """
    cal_serial = _serial((calibration.device or {}).get("serial"))
    rec_serial = _serial(recording.info.serial)
    if cal_serial == rec_serial:
        return calibration
    note = {
        "session": recording.info.session,
        "session_serial": rec_serial,
        "calibration_serial": cal_serial,
        "by": command,
    }
    return dataclasses.replace(
        calibration, provenance={**(calibration.provenance or {}), OTHER_DEVICE_KEY: note}
    )


def check_sweep_device(recording: Recording, sweep: Recording, *, allow_other_device: bool = False) -> None:
    """Raise CalibrationError, with both serials, when ``sweep`` is of another device than ``recording``
    (serials differ; both absent passes), unless ``allow_other_device``.
    """
    a, b = _serial(recording.info.serial), _serial(sweep.info.serial)
    if a == b or allow_other_device:
        return
    raise CalibrationError(
        f"the sweep {sweep.info.session or ''} is of another device than the session; "
        "`omotion calibrate SESSION --sweep SWEEP --allow-other-device` makes the calibration anyway "
        "(recorded in it; `omotion run` has no such override: fuse with that calibration)",
        where=recording.info.session or "session",
        expected=f"a sweep of device serial {a or '(none)'}",
        found=f"serial {b or '(none)'}",
    )


def record_sweep_override(
    calibration: Calibration, recording: Recording, sweep: Recording, command: str
) -> Calibration:
    """``calibration`` with the use of another device's sweep recorded in its provenance and the sweep's
    serial in its source (unchanged when the serials match).
    """
    a, b = _serial(recording.info.serial), _serial(sweep.info.serial)
    if a == b:
        return calibration
    note = {"session_serial": a, "sweep_serial": b, "by": command}
    return dataclasses.replace(
        calibration,
        source={**(calibration.source or {}), "sweep_serial": b},
        provenance={**(calibration.provenance or {}), "sweep_of_other_device": note},
    )


def is_finite_number(v: Any) -> bool:
    """A JSON number (not a bool) that is finite."""
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(float(v))
