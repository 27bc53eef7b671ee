"""Reading and writing ``calibration.json`` (the same content as the ``omotion.calibration`` metadata)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .._io import atomic_write
from ..errors import CalibrationError, OutputExistsError
from ..records import Calibration

SCHEMA_VERSION = 1


def save_calibration(cal: Calibration, path: str | os.PathLike[str], overwrite: bool = False) -> Path:
    """Write ``cal`` as JSON to ``path`` (a temporary name first, renamed when complete).

    Raises
    ------
    OutputExistsError
        ``path`` exists and ``overwrite`` is False.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise OutputExistsError("output exists (pass --overwrite to replace it)", where=str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "w", encoding="utf-8") as fh:
        fh.write(cal.to_json() + "\n")
    return path


def calibration_from_text(text: str, where: str = "calibration") -> Calibration:
    """Parse and validate calibration JSON text (used by :func:`load_calibration` and the MCAP reader)."""
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"malformed calibration file: {exc.msg}",
                               where=f"{where}:{exc.lineno}:{exc.colno}", expected="JSON") from exc
    if not isinstance(d, dict):
        raise CalibrationError("malformed calibration file", where=where, expected="a JSON object",
                               found=type(d).__name__)
    if "schema_version" not in d:
        raise CalibrationError("not a calibration record (no schema_version)", where=where,
                               expected=f"schema_version {SCHEMA_VERSION}")
    if d["schema_version"] != SCHEMA_VERSION:
        raise CalibrationError("unsupported calibration schema_version", where=where,
                               expected=str(SCHEMA_VERSION), found=repr(d["schema_version"]))
    missing = [k for k in ("method", "offset_ut", "fitting", "field_ut", "gyro_bias_rad_s", "gate")
               if k not in d]
    if missing:
        raise CalibrationError(f"calibration record lacks {', '.join(missing)}", where=where)
    try:
        if d["offset_ut"] is not None:
            off = np.asarray(d["offset_ut"], dtype=float)
            fit = np.asarray(d["fitting"], dtype=float)
            if off.shape != (3,) or fit.shape != (3, 3) or not (np.isfinite(off).all()
                                                                and np.isfinite(fit).all()):
                raise CalibrationError("calibration offset_ut/fitting malformed", where=where,
                                       expected="offset_ut: 3 numbers, fitting: 3×3 numbers, finite",
                                       found=f"shapes {off.shape}, {fit.shape}")
        bias = np.asarray(d["gyro_bias_rad_s"], dtype=float)
        if bias.shape != (3,):
            raise CalibrationError("gyro_bias_rad_s malformed", where=where, expected="3 numbers",
                                   found=f"shape {bias.shape}")
        if d["gate"].get("verdict") not in ("pass", "warn", "fail"):
            raise CalibrationError("gate verdict malformed", where=where, expected="pass | warn | fail",
                                   found=repr(d["gate"].get("verdict")))
        return Calibration.from_dict(d)
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        raise CalibrationError(f"malformed calibration record: {exc}", where=where) from exc


def load_calibration(path: str | os.PathLike[str]) -> Calibration:
    """Read a ``calibration.json``.

    Raises
    ------
    CalibrationError
        The file is missing, not JSON, of another ``schema_version``, or lacks or malforms a field.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise CalibrationError(f"cannot read calibration file: {exc.strerror}", where=str(path)) from exc
    return calibration_from_text(text, where=str(path))
