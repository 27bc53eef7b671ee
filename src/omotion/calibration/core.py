"""The calibration stage: :func:`calibrate` builds the whole record, :func:`apply` uses it."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from .. import __version__
from .._memory import trim
from .._spill import released_behind
from ..errors import CalibrationError
from ..records import AccCalibration, Calibration, MagCalibration, Recording
from .accelerometer import fit_accelerometer, static_positions
from .blocks import applied, calibrated_norms, release, selected_values
from .consistency import Decision, fit_consistent, held_out_decision
from .gate import evaluate_gate
from .gyro import check_accelerometer, detect_rest, estimate_gyro_bias
from .magnetometer import model_on_session
from .metrics import norm3
from .params import CalibrationParams, load_params
from .store import check_stored
from .validate import check_device, limits_for, validate_calibration


def calibrate(
    recording: Recording,
    *,
    sweep: Recording | None = None,
    method: str = "auto",
    params: CalibrationParams | None = None,
    stored: Calibration | None = None,
    stored_info: dict[str, Any] | None = None,
) -> Calibration:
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
    stored
        The device's latest stored calibration (:mod:`omotion.calibration.store`), or None. It is
        checked against the session first (field norm and dip); when it fits, it is the incumbent a
        fitted calibration must beat, and the model used when the session cannot be calibrated on its
        own (planar, too short, disturbed). ``stored_info``: where it came from (``id``, path), recorded.

    The magnetometer fit uses only the samples consistent with the gyroscope
    (:func:`omotion.calibration.consistency.fit_consistent`) and is adopted only when it beats the
    incumbent (the stored calibration when it fits, else the identity: the field as recorded) on
    held-out blocks (:func:`omotion.calibration.consistency.held_out_decision`); otherwise ``mag`` is
    the incumbent, with its metrics on this session. ``mag_choice`` says which and why.

    Returns
    -------
    Calibration
        mag fit and metrics, gyroscope bias (rad/s) with the rest spans used, accelerometer check,
        gate (verdict and reasons), source (session name and sha256; the sweep's too when given),
        provenance (omotion version, the method asked for, the fit and rest parameters used),
        ``mag_choice`` and ``stored``.

    Raises
    ------
    CalibrationError
        Bad magnetometer input (none, NaN, constant, too few samples, planar, low coverage) or a
        degenerate fit, and no stored calibration that fits the session (its refusal is in the
        message). A fit that is merely poor is not an error: it is a ``fail`` verdict.
    """
    arrays = [recording.acc, recording.gyr, recording.mag]
    if sweep is not None:
        arrays += [sweep.acc, sweep.gyr, sweep.mag]
    try:
        # every step reads the recording (and the sweep) whole at least once (rest detection, the
        # stored model's check, the fit, the metrics, the accelerometer check): a spilled
        # recording's pages are dropped behind them as they go (released_behind), so that the
        # stage holds what a step touches in 10 ms and its temporaries, not every page it has read
        with released_behind(*arrays):
            return _calibrate(recording, sweep, method, params, stored, stored_info)
    finally:
        # a spilled recording (omotion.runinput): what the steps read leaves the process's memory, also
        # when the session cannot be calibrated (an error), and the heap the blocks' temporaries freed
        # goes back to the OS (omotion._memory.trim)
        release(recording.acc, recording.gyr, recording.mag)
        trim()


def _calibrate(
    recording: Recording,
    sweep: Recording | None,
    method: str,
    params: CalibrationParams | None,
    stored: Calibration | None,
    stored_info: dict[str, Any] | None,
) -> Calibration:
    """:func:`calibrate`'s steps (it releases the recording's pages after them)."""
    p = params if params is not None else load_params()
    rest = detect_rest(recording, p.rest)
    bias, gyro_check = estimate_gyro_bias(recording, p.rest, rest=rest)
    mag_source = sweep if sweep is not None else recording
    if sweep is not None:
        src_rest = detect_rest(sweep, p.rest)
        src_bias = estimate_gyro_bias(sweep, p.rest, rest=src_rest)[0]
    else:
        src_rest, src_bias = rest, bias
    stored_rec: dict[str, Any] = {}
    incumbent = None
    incumbent_name = "identity (the field as recorded)"
    if stored is not None:
        check = check_stored(recording, stored, p)
        stored_rec = {**(stored_info or {}), **check.to_dict()}
        if check.fits:
            incumbent, incumbent_name = stored.mag, f"stored calibration {stored_rec.get('id', '')}".strip()
    cand = exclude = None
    cand_error = ""
    # the fit and the held-out decision read the source's samples whole (mag_samples, the
    # consistency check): calibrate's released_behind drops a spilled recording's pages behind them
    try:
        cand, exclude, _ = fit_consistent(
            mag_source,
            method,
            params=p.mag,
            gate=p.gate,
            consistency_params=p.consistency,
            gyro_bias_rad_s=src_bias,
        )
    except CalibrationError as exc:
        if incumbent is None:
            if stored_rec:
                raise CalibrationError(
                    f"{exc.args[0] if exc.args else exc}; and the stored calibration "
                    f"{stored_rec.get('id', '')} was refused: "
                    f"{stored_rec['reason']}"
                ) from exc
            raise
        cand_error = str(exc)
    if cand is None:
        choice = {
            "chosen": "stored",
            "candidate": None,
            "reason": f"the session cannot be calibrated on its own ({cand_error}); the stored "
            "calibration "
            f"{stored_rec.get('id', '')} fits it and is used",
        }
        mag = _on_session(mag_source, incumbent, "stored", p, exclude)
    else:
        inc_model = incumbent if incumbent is not None else _identity(mag_source, p, exclude)
        if not p.consistency.enabled:
            dec = Decision(
                True, "adopted: the consistency check is disabled ([consistency] enabled = false)", {}
            )
        else:
            dec = held_out_decision(
                mag_source,
                cand,
                inc_model,
                incumbent_name,
                params=p.mag,
                gate=p.gate,
                consistency_params=p.consistency,
                gyro_bias_rad_s=src_bias,
                exclude=exclude,
                rest_mask=src_rest[0],
            )
        chosen = "fitted" if dec.adopt else ("stored" if incumbent is not None else "identity")
        choice = {
            "chosen": chosen,
            "reason": dec.reason,
            **dec.numbers,
            "candidate": None if dec.adopt else _model_dict(cand),
        }
        if dec.adopt:
            mag = cand
        else:
            mag = _on_session(mag_source, inc_model, chosen, p, exclude)
            mag = dataclasses.replace(
                mag,
                excluded_spans_s=cand.excluded_spans_s,
                metrics=dataclasses.replace(
                    mag.metrics,
                    inconsistent_samples=cand.metrics.inconsistent_samples,
                    inconsistent_episodes=cand.metrics.inconsistent_episodes,
                    optimizer_evaluations=cand.metrics.optimizer_evaluations,
                ),
            )
    if stored_rec:
        stored_rec["used"] = choice["chosen"] == "stored"
    if choice["chosen"] == "stored" and stored is not None and stored.mag is not None:
        # the stored model's coverage is its sweep's; the session's own (a planar knee swing) is reported
        # beside it but does not fail a calibration that was not fitted on it
        cov = stored.mag.metrics.coverage_pct
        k = dataclasses.replace(
            mag.metrics,
            session_coverage_pct=mag.metrics.coverage_pct,
            coverage_pct=None if cov is None else float(cov),
        )
        mag = dataclasses.replace(mag, metrics=k)
    # the session's finite samples under the sweep's fit, block by block (a day-long session); none:
    # the session has no magnetometer (``recording.has_mag`` false, which would read it whole)
    n = calibrated_norms(recording.mag, mag) if sweep is not None and recording.mag is not None else ()
    if len(n):
        mean, std = float(n.mean()), float(100.0 * n.std() / mag.field_ut)
        n -= mag.field_ut
        np.square(n, out=n)  # (n - B) ** 2 in place: ``** 2`` is ``np.square``
        mag = dataclasses.replace(
            mag,
            metrics=dataclasses.replace(
                mag.metrics,
                session_norm_mean_ut=mean,
                session_norm_std_pct=std,
                session_residual_ut=float(np.sqrt(np.mean(n))),
            ),
        )
        del n
    acc_check = check_accelerometer(recording, rest[0], p.gate)
    acc, acc_text = _fit_acc(recording, rest[0], sweep, p)
    acc_check = dataclasses.replace(acc_check, calibration=acc_text)
    if acc is not None and acc_check.rest_samples:
        n = selected_values(recording.acc, rest[0], lambda rows: norm3(applied(acc, rows)))
        acc_check = dataclasses.replace(
            acc_check,
            calibrated_norm_error_pct=float(
                100.0 * (n.mean() - acc.metrics["gravity_m_s2"]) / acc.metrics["gravity_m_s2"]
            ),
        )
    gate = evaluate_gate(mag, p.gate, acc_check=acc_check, gyro_check=gyro_check)
    info = recording.info
    source = {"session": info.session, "sha256": info.source_sha256}
    if sweep is not None:
        source.update(sweep=sweep.info.session, sweep_sha256=sweep.info.source_sha256)
    if info.start_time:
        source["start_time"] = info.start_time
    device = {
        k: v for k, v in (("device", info.device), ("serial", info.serial), ("firmware", info.firmware)) if v
    }
    provenance = {
        "omotion": __version__,
        "method_requested": method,
        "magnetometer_params": dataclasses.asdict(p.mag),
        "rest_params": dataclasses.asdict(p.rest),
    }
    provenance["accelerometer_params"] = dataclasses.asdict(p.acc)
    provenance["consistency_params"] = dataclasses.asdict(p.consistency)
    return Calibration(
        mag=mag,
        gyro_bias_rad_s=bias,
        gate=gate,
        source=source,
        rest_spans_s=rest[1],
        acc_check=acc_check,
        gyro_check=gyro_check,
        device=device,
        provenance=provenance,
        acc=acc,
        mag_choice=choice,
        stored=stored_rec,
    )


def _identity(recording: Recording, p: CalibrationParams, exclude) -> MagCalibration:
    """The field as recorded (offset 0, fitting I), B the median norm of the consistent samples."""
    m = np.asarray(recording.mag, dtype=float)
    ok = np.isfinite(m).all(axis=1)
    if exclude is not None and (ok & ~exclude).sum() >= p.mag.min_samples:
        ok &= ~exclude
    b = float(np.median(norm3(m[ok])))
    return MagCalibration(method="identity", offset_ut=np.zeros(3), fitting=np.eye(3), field_ut=b)


def _on_session(
    recording: Recording, model: MagCalibration, method: str, p: CalibrationParams, exclude
) -> MagCalibration:
    """``model`` with its metrics on ``recording`` (nothing fitted)."""
    return model_on_session(
        recording,
        model.offset_ut,
        model.fitting,
        model.field_ut,
        "identity" if method == "identity" else model.method,
        params=p.mag,
        exclude=exclude,
    )


def _model_dict(m: MagCalibration) -> dict[str, Any]:
    keep = (
        "norm_std_pct",
        "residual_ut",
        "coverage_pct",
        "dip_deg",
        "dip_std_deg",
        "samples_excluded",
        "inconsistent_samples",
    )
    return {
        "method": m.method,
        "offset_ut": [float(v) for v in m.offset_ut],
        "fitting": np.asarray(m.fitting, dtype=float).tolist(),
        "field_ut": float(m.field_ut),
        "metrics": {k: float(v) for k in keep if (v := getattr(m.metrics, k)) is not None},
    }


def _fit_acc(
    recording: Recording, rest_mask: np.ndarray, sweep: Recording | None, p: CalibrationParams
) -> tuple[AccCalibration | None, str]:
    """The accelerometer fit from the static positions of the session and of the sweep (same sensor),
    and a sentence saying what was done.
    """
    pos, _, spans = static_positions(recording, rest_mask, p.acc.min_segment_s)
    spans = [["session", *s] for s in spans]
    if sweep is not None:
        sp, _, ss = static_positions(sweep, detect_rest(sweep, p.rest)[0], p.acc.min_segment_s)
        pos = np.vstack([pos, sp])
        spans += [["sweep", *s] for s in ss]
    if len(pos) < p.acc.min_positions:
        return None, (
            f"not fitted: {len(pos)} static position(s), at least {p.acc.min_positions} needed "
            "(hold the sensor still in several orientations for a few seconds each)"
        )
    acc = fit_accelerometer(pos, p.acc, spans)
    est = acc.metrics["estimated"]
    if not est:
        return None, (
            f"not fitted: the {len(pos)} static positions are too alike in orientation to "
            "determine any parameter"
        )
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
