"""The calibration stage: :func:`calibrate` builds the whole record, :func:`apply` uses it."""

from __future__ import annotations

import dataclasses

import numpy as np

from .. import __version__
from ..records import AccCalibration, Calibration, Recording
from .accelerometer import fit_accelerometer, static_positions
from .gate import evaluate_gate
from .gyro import check_accelerometer, detect_rest, estimate_gyro_bias
from .magnetometer import fit_magnetometer
from .metrics import norm3
from .params import CalibrationParams, load_params
from .validate import check_device, limits_for, validate_calibration


def calibrate(recording: Recording, *, sweep: Recording | None = None, method: str = "auto",
              params: CalibrationParams | None = None) -> Calibration:
    """The per-session calibration record (DESIGN §6).

    Parameters
    ----------
    recording
        The session. Its rest segments give the gyroscope bias and the accelerometer check; its
        magnetometer is fitted when no ``sweep`` is given. The static positions (rest segments) of
        the session and of the sweep give the accelerometer calibration
        (:mod:`omotion.calibration.accelerometer`) when there are enough of them.
    sweep
        A dedicated magnetometer sweep of the same sensor (rotated through many orientations): the
        magnetometer is fitted from it, and the session's own field norm under that fit is reported
        (``session_norm_std_pct``, ``session_residual_ut``) as a check for disturbances in the session.
    method
        ``auto`` | ``minmax`` | ``sphere`` | ``ellipsoid``.
    params
        :class:`CalibrationParams`; None loads ``configs/calibration.toml`` (defaults when absent).

    Returns
    -------
    Calibration
        mag fit and metrics, gyroscope bias (rad/s) with the rest spans used, accelerometer check,
        gate (verdict and reasons), source (session name and sha256; the sweep's too when given),
        provenance (omotion version, the method asked for, the fit and rest parameters used).

    Raises
    ------
    CalibrationError
        Bad magnetometer input (none, NaN, constant, too few samples, planar, low coverage) or a
        degenerate fit. A fit that is merely poor is not an error: it is a ``fail`` verdict.
    """
    p = params if params is not None else load_params()
    mag_source = sweep if sweep is not None else recording
    mag = fit_magnetometer(mag_source, method, params=p.mag, gate=p.gate)
    if sweep is not None and recording.has_mag:
        m = np.asarray(recording.mag, dtype=float)
        ok = np.isfinite(m).all(axis=1)
        n = norm3(mag.apply(m[ok]))
        mag = dataclasses.replace(mag, metrics=dict(
            mag.metrics, session_norm_mean_ut=float(n.mean()),
            session_norm_std_pct=float(100.0 * n.std() / mag.field_ut),
            session_residual_ut=float(np.sqrt(np.mean((n - mag.field_ut) ** 2)))))
    rest = detect_rest(recording, p.rest)
    bias, gyro_check = estimate_gyro_bias(recording, p.rest, rest=rest)
    acc_check = check_accelerometer(recording, rest[0], p.gate)
    acc, acc_check["calibration"] = _fit_acc(recording, rest[0], sweep, p)
    if acc is not None and acc_check.get("rest_samples"):
        n = norm3(acc.apply(np.asarray(recording.acc, dtype=float)[rest[0]]))
        acc_check["calibrated_norm_error_pct"] = float(100.0 * (n.mean() - acc.metrics["gravity_m_s2"])
                                                       / acc.metrics["gravity_m_s2"])
    gate = evaluate_gate(mag, p.gate, acc_check=acc_check, gyro_check=gyro_check)
    info = recording.info
    source = {"session": info.session, "sha256": info.source_sha256}
    if sweep is not None:
        source.update(sweep=sweep.info.session, sweep_sha256=sweep.info.source_sha256)
    device = {k: v for k, v in (("device", info.device), ("serial", info.serial),
                                ("firmware", info.firmware)) if v}
    provenance = {"omotion": __version__, "method_requested": method,
                  "magnetometer_params": dataclasses.asdict(p.mag), "rest_params": dataclasses.asdict(p.rest)}
    provenance["accelerometer_params"] = dataclasses.asdict(p.acc)
    return Calibration(mag=mag, gyro_bias_rad_s=bias, gate=gate, source=source, rest_spans_s=rest[1],
                       acc_check=acc_check, gyro_check=gyro_check, device=device, provenance=provenance,
                       acc=acc)


def _fit_acc(recording: Recording, rest_mask: np.ndarray, sweep: Recording | None,
             p: CalibrationParams) -> tuple[AccCalibration | None, str]:
    """The accelerometer fit from the static positions of the session and of the sweep (same sensor),
    and a sentence saying what was done."""
    pos, _, spans = static_positions(recording, rest_mask, p.acc.min_segment_s)
    spans = [["session", *s] for s in spans]
    if sweep is not None:
        sp, _, ss = static_positions(sweep, detect_rest(sweep, p.rest)[0], p.acc.min_segment_s)
        pos = np.vstack([pos, sp])
        spans += [["sweep", *s] for s in ss]
    if len(pos) < p.acc.min_positions:
        return None, (f"not fitted: {len(pos)} static position(s), at least {p.acc.min_positions} needed "
                      "(hold the sensor still in several orientations for a few seconds each)")
    acc = fit_accelerometer(pos, p.acc, spans)
    est = acc.metrics["estimated"]
    if not est:
        return None, (f"not fitted: the {len(pos)} static positions are too alike in orientation to "
                      "determine any parameter")
    return acc, f"fitted from {len(pos)} static positions; determined by the data: {', '.join(est)}"


def apply(calibration: Calibration, recording: Recording) -> Recording:
    """A copy of ``recording`` with the calibration applied.

    * ``mag``: ``FITTING · (m − OFFSET)``, µT (NaN rows stay NaN); unchanged when the calibration has
      no magnetometer part; None stays None.
    * ``gyr``: ``ω − bias`` (rad/s).
    * ``acc``: ``matrix · (a − bias)`` (m/s²) when the calibration has an accelerometer part,
      else unchanged.

    ``info``, ``qc``, ``truth`` and ``extra`` are kept.

    Raises
    ------
    CalibrationError
        The calibration is unusable (:func:`omotion.calibration.validate.validate_calibration`, with
        the bounds of ``recording``'s device profile) or of another device than ``recording``
        (:func:`omotion.calibration.validate.check_device`).
    """
    where = recording.info.session or "recording"
    validate_calibration(calibration, where=f"{where}: calibration", limits=limits_for(recording))
    check_device(calibration, recording, where=where)
    bias = np.asarray(calibration.gyro_bias_rad_s, dtype=float)
    mag = recording.mag
    if mag is not None and calibration.mag is not None:
        mag = calibration.mag.apply(mag)
    gyr = np.asarray(recording.gyr, dtype=float) - bias
    acc = recording.acc
    if calibration.acc is not None:
        acc = calibration.acc.apply(acc)
    return dataclasses.replace(recording, gyr=gyr, mag=mag, acc=acc)
