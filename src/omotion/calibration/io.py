"""Reading and writing ``calibration.json`` (the same content as the ``omotion.calibration`` metadata)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from .._io import atomic_write, loads_json, read_json
from ..errors import CalibrationError, OutputExistsError
from ..records import VERDICTS, Calibration

SCHEMA_VERSION = 1


def save_calibration(cal: Calibration, path: str | os.PathLike[str], overwrite: bool = False) -> Path:
    """Write ``cal`` as JSON to ``path`` (a temporary name first, renamed when complete).

    Raises
    ------
    OutputExistsError
        ``path`` exists and ``overwrite`` is False.
    CalibrationError
        ``cal`` is unusable (:func:`~omotion.calibration.validate.validate_calibration`): nothing a
        later load would refuse is written.
    """
    from .validate import validate_calibration

    path = Path(path)
    validate_calibration(cal, where=str(path))
    if path.exists() and not overwrite:
        raise OutputExistsError("output exists (pass --overwrite to replace it)", where=str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "w", encoding="utf-8") as fh:
        fh.write(cal.to_json() + "\n")
    return path


def calibration_from_text(
    text: str, where: str = "calibration", *, require_device: bool = True
) -> Calibration:
    """Parse and validate calibration JSON text (see :func:`calibration_from_dict`).

    Numbers that do not fit a float (a 5,000-digit integer, ``1e999``) and ``NaN`` / ``Infinity``
    tokens are refused by the field they are in, never with a traceback; a text larger than
    :data:`omotion._io.MAX_JSON_BYTES` or nested deeper than :data:`omotion._io.MAX_JSON_DEPTH` is
    refused before it is parsed (:func:`omotion._io.loads_json`).
    """
    d = loads_json(text, where=where, what="calibration file", error=CalibrationError, parse_int=_parse_int)
    return calibration_from_dict(d, where=where, require_device=require_device)


def _parse_int(s: str) -> int | float:
    """A JSON integer; one over Python's 4,300-digit conversion limit becomes ±inf, so that the check
    of its field refuses it by name (a float beyond 1.8e308 already parses as inf).
    """
    try:
        return int(s)
    except ValueError:
        return float(s)


#: Keys every calibration record has (``device`` too unless ``require_device=False``).
REQUIRED_KEYS = ("schema_version", "method", "offset_ut", "fitting", "field_ut", "gyro_bias_rad_s", "gate")
_OBJECT_KEYS = ("metrics", "acc_check", "gyro_check", "provenance", "source")


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _numbers(d: dict[str, Any], key: str, shape: tuple[int, ...], where: str, unit: str) -> np.ndarray:
    """``d[key]`` as a float array of ``shape``: nested lists of JSON numbers, else CalibrationError."""
    v = d[key]

    def ok(x: Any, depth: int) -> bool:
        if depth == len(shape):
            return _number(x)
        return isinstance(x, list) and len(x) == shape[depth] and all(ok(y, depth + 1) for y in x)

    if not ok(v, 0):
        raise CalibrationError(
            f"{key} is malformed",
            where=where,
            expected=f"{' × '.join(map(str, shape)) or 'one'} number(s) ({unit})",
            found=_short(v),
        )
    try:
        return np.asarray(v, dtype=float)
    except OverflowError as exc:  # an integer beyond a float's range
        raise CalibrationError(
            f"{key} is not finite",
            where=where,
            expected=f"finite values ({unit})",
            found="a number beyond a float's range",
        ) from exc


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 80 else text[:77] + "..."


def _spans(d: dict[str, Any], key: str, where: str) -> None:
    v = d.get(key, [])
    if not isinstance(v, list) or not all(
        isinstance(s, list) and len(s) == 2 and all(_number(x) for x in s) for s in v
    ):
        raise CalibrationError(
            f"{key} is malformed", where=where, expected="a list of [start, end] numbers (s)", found=_short(v)
        )


def calibration_from_dict(d: Any, where: str = "calibration", *, require_device: bool = True) -> Calibration:
    """The :class:`Calibration` of a parsed calibration record, checked field by field and then by
    :func:`omotion.calibration.validate.validate_calibration` (the bounds of the default profile).

    ``require_device``: a record without its ``device`` key is refused (the device it was made on,
    hence the check at use, would be unknown); False is the explicit override.

    Raises
    ------
    CalibrationError
        Naming the missing, malformed or unusable field.
    """
    from .validate import validate_calibration

    if not isinstance(d, dict):
        raise CalibrationError(
            "malformed calibration file", where=where, expected="a JSON object", found=type(d).__name__
        )
    if "error" in d and "schema_version" in d and "gate" not in d:  # what `omotion run` writes on failure
        raise CalibrationError(
            f"not a calibration: the run that wrote it failed ({_short(d['error'])})", where=where
        )
    if "schema_version" not in d:
        raise CalibrationError(
            "not a calibration record (no schema_version)",
            where=where,
            expected=f"schema_version {SCHEMA_VERSION}",
        )
    if d["schema_version"] != SCHEMA_VERSION or isinstance(d["schema_version"], bool):
        raise CalibrationError(
            "unsupported calibration schema_version",
            where=where,
            expected=str(SCHEMA_VERSION),
            found=_short(d["schema_version"]),
        )
    missing = [k for k in REQUIRED_KEYS if k not in d]
    if require_device and "device" not in d:
        missing.append("device")
    if missing:
        hint = (
            (
                " (device: the device it was made on is unknown, so it cannot be checked against the "
                "session; --allow-other-device uses it anyway)"
            )
            if "device" in missing
            else ""
        )
        raise CalibrationError(f"calibration record lacks {', '.join(missing)}{hint}", where=where)
    if not isinstance(d["method"], str):
        raise CalibrationError(
            "method is malformed", where=where, expected="a string", found=_short(d["method"])
        )
    for key in _OBJECT_KEYS + ("device",):
        if key in d and not isinstance(d[key], dict):
            raise CalibrationError(
                f"{key} is malformed", where=where, expected="a JSON object", found=_short(d[key])
            )
    dev = d.get("device", {})
    if not all(isinstance(v, str) for v in dev.values()):
        raise CalibrationError(
            "device is malformed",
            where=where,
            expected="strings (device, serial, firmware)",
            found=_short(dev),
        )
    if d["offset_ut"] is None:
        if d["fitting"] is not None or d["field_ut"] is not None:
            raise CalibrationError(
                "offset_ut is null but fitting or field_ut is not",
                where=where,
                expected="all three null (no magnetometer model) or all three given",
            )
    else:
        _numbers(d, "offset_ut", (3,), where, "µT")
        _numbers(d, "fitting", (3, 3), where, "dimensionless")
        _numbers(d, "field_ut", (), where, "µT")
        _spans(d, "excluded_spans_s", where)
    _numbers(d, "gyro_bias_rad_s", (3,), where, "rad/s")
    _spans(d, "rest_spans_s", where)
    gate = d["gate"]
    if not isinstance(gate, dict) or gate.get("verdict") not in VERDICTS:
        raise CalibrationError(
            "gate verdict malformed",
            where=where,
            expected="pass | warn | fail",
            found=_short(gate.get("verdict") if isinstance(gate, dict) else gate),
        )
    if not isinstance(gate.get("reasons", []), list) or not isinstance(gate.get("thresholds", {}), dict):
        raise CalibrationError(
            "gate is malformed",
            where=where,
            expected="reasons: a list, thresholds: an object",
            found=_short(gate),
        )
    acc = d.get("acc")
    if acc is not None:
        if not isinstance(acc, dict) or "bias_m_s2" not in acc or "matrix" not in acc:
            raise CalibrationError(
                "acc is malformed",
                where=where,
                expected="null or an object with bias_m_s2 and matrix",
                found=_short(acc),
            )
        _numbers(acc, "bias_m_s2", (3,), f"{where}: acc", "m/s²")
        _numbers(acc, "matrix", (3, 3), f"{where}: acc", "dimensionless")
        met = acc.get("metrics", {})
        if (
            not isinstance(met, dict)
            or not isinstance(met.get("estimated", []), list)
            or not all(
                _number(met[k])
                for k in ("positions", "norm_rms_before_m_s2", "norm_rms_after_m_s2")
                if k in met
            )
        ):
            raise CalibrationError(
                "acc.metrics is malformed",
                where=where,
                expected="estimated: a list, positions and norm_rms_*: numbers",
                found=_short(met),
            )
    try:
        cal = Calibration.from_dict(d, where=where)
    except (TypeError, ValueError, KeyError, AttributeError, OverflowError) as exc:
        raise CalibrationError(f"malformed calibration record: {exc}", where=where) from exc
    return validate_calibration(cal, where=where)


def load_calibration(path: str | os.PathLike[str], *, require_device: bool = True) -> Calibration:
    """Read and validate a ``calibration.json`` (:func:`calibration_from_dict`).

    Raises
    ------
    CalibrationError
        The file is missing, larger than :data:`omotion._io.MAX_JSON_BYTES` (refused from its size,
        unread), nested deeper than :data:`omotion._io.MAX_JSON_DEPTH`, not JSON, of another
        ``schema_version``, lacks or malforms a field, has a value out of its physical bound, or
        (``require_device``) has no ``device``.
    """
    d = read_json(path, what="calibration file", error=CalibrationError, parse_int=_parse_int)
    return calibration_from_dict(d, where=str(path), require_device=require_device)
