"""Writer of the O-Motion raw text export (DESIGN §4), in every variant the reader must handle.

Used by the simulator (``omotion simulate``) and by the tests: ``read_raw(write_raw(rec, p, v))``
gives back ``rec`` to the written precision (``decimals`` digits in the written unit; times exact to
the nanosecond with ``time_ms``, to the microsecond with ``timestamp_us``).

Also home of the ISO 8601 ↔ UTC epoch nanosecond helpers used by reader and writer
(:func:`parse_iso8601_ns`, :func:`format_iso8601_ns`): :mod:`datetime` stops at microseconds, the
recordings' clock does not.
"""

from __future__ import annotations

import datetime as _dt
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._io import atomic_write
from ..conventions import NS_PER_S
from ..errors import OutputExistsError
from ..records import Recording
from .profiles import LSB_KEYS, unit_factor

__all__ = ["RawVariant", "write_raw", "parse_iso8601_ns", "format_iso8601_ns", "OMOTION_FORMAT_VERSION"]

#: Value of the ``# omotion_format:`` header line this writer produces and the reader accepts.
OMOTION_FORMAT_VERSION = "1"
_COUNTER_MOD = 2**32

_ISO_RE = re.compile(
    r"^\s*(\d{4})-(\d{2})-(\d{2})(?:[T ](\d{2}):(\d{2})(?::(\d{2})(?:[.,](\d{1,9})\d*)?)?)?"
    r"\s*(Z|[+-]\d{2}(?::?\d{2})?)?\s*$"
)
_EPOCH_ORDINAL = _dt.date(1970, 1, 1).toordinal()


def parse_iso8601_ns(text: str) -> tuple[int, bool]:
    """UTC epoch nanoseconds of an ISO 8601 date-time, and whether it carried a UTC offset.

    Accepts ``YYYY-MM-DD[THH:MM[:SS[.fffffffff]]][Z|±HH[:MM]]`` (space instead of ``T`` too, up to
    nine fractional digits, more are truncated). A time without offset is taken as UTC (the caller
    records that it had to assume so).

    Raises
    ------
    ValueError
        Not an ISO 8601 date-time, or an impossible date/time.
    """
    m = _ISO_RE.match(text)
    if not m:
        raise ValueError(f"not an ISO 8601 date-time: {text!r}")
    y, mo, d, hh, mi, ss, frac, tz = m.groups()
    date = _dt.date(int(y), int(mo), int(d))  # raises ValueError on an impossible date
    h, mi_, s = int(hh or 0), int(mi or 0), int(ss or 0)
    if h > 23 or mi_ > 59 or s > 60:
        raise ValueError(f"impossible time of day in {text!r}")
    offset_s = 0
    if tz and tz != "Z":
        sign = -1 if tz[0] == "-" else 1
        digits = tz[1:].replace(":", "")
        oh, om = int(digits[:2]), int(digits[2:4] or 0)
        if oh > 23 or om > 59:
            raise ValueError(f"impossible UTC offset in {text!r}")
        offset_s = sign * (oh * 3600 + om * 60)
    frac_ns = int((frac or "").ljust(9, "0")) if frac else 0
    secs = (date.toordinal() - _EPOCH_ORDINAL) * 86400 + h * 3600 + mi_ * 60 + s - offset_s
    return secs * NS_PER_S + frac_ns, tz is not None


def format_iso8601_ns(time_ns: int, utc_offset_s: int = 0) -> str:
    """ISO 8601 string of UTC epoch nanoseconds, in local time at ``utc_offset_s`` (exact to 1 ns).

    The fraction has 3, 6 or 9 digits, as few as represent the instant exactly.
    """
    local = int(time_ns) + utc_offset_s * NS_PER_S
    secs, frac = divmod(local, NS_PER_S)
    base = _dt.datetime(1970, 1, 1) + _dt.timedelta(seconds=secs)
    if frac % 1_000_000 == 0:
        f = f"{frac // 1_000_000:03d}"
    elif frac % 1000 == 0:
        f = f"{frac // 1000:06d}"
    else:
        f = f"{frac:09d}"
    if utc_offset_s == 0:
        tz = "Z"
    else:
        sign = "-" if utc_offset_s < 0 else "+"
        oh, om = divmod(abs(utc_offset_s) // 60, 60)
        tz = f"{sign}{oh:02d}:{om:02d}"
    return f"{base:%Y-%m-%dT%H:%M:%S}.{f}{tz}"


def _utc_offset_of(text: str) -> int:
    m = _ISO_RE.match(text or "")
    if not m or not m.group(8) or m.group(8) == "Z":
        return 0
    tz = m.group(8)
    digits = tz[1:].replace(":", "")
    return (-1 if tz[0] == "-" else 1) * (int(digits[:2]) * 3600 + int(digits[2:4] or 0) * 60)


@dataclass(frozen=True)
class RawVariant:
    r"""How to lay out the raw export (every variant of DESIGN §4).

    Attributes
    ----------
    delimiter
        ``","``, ``";"`` or ``"\t"``.
    decimal_comma
        Write ``0,0123`` (only with ``";"``).
    time_column
        ``time_ms`` (ms from ``start_time``, written exactly to the ns with 6 decimals) or
        ``timestamp_us`` (the device's unsigned 32-bit µs counter, which wraps at 2**32).
    timestamp_us_start
        The counter's value at the first sample (near 2**32 to force a wrap).
    mag_every
        Mag fields only on every k-th row (rows 0, k, 2k, ...), empty on the others.
    bom, crlf, trailing_blank_lines
        UTF-8 byte order mark; CRLF line ends; empty lines after the data.
    truncate_last_line
        Cut the last data row inside its second half of fields, without a line end (a recording
        that stopped mid-line); blank lines, if any, follow it.
    acc_unit, gyr_unit, mag_unit
        Units written (``g``/``m/s2``/``lsb``, ``dps``/``rad/s``/``lsb``, ``uT``/``nT``/``mG``/``G``/``lsb``).
    extra_columns
        Add ``temp_c`` and ``status`` (from ``recording.extra``, else 25.0 and 0).
    decimals
        Digits after the decimal separator of the sensor values.
    acc_lsb_per_g, gyr_lsb_per_dps, mag_lsb_per_ut
        Scales written in the header (and used) when the unit is ``lsb``; values are then rounded to
        whole counts and written as integers.
    """

    delimiter: str = ","  # ",", ";" or "\t"
    decimal_comma: bool = False  # only allowed with ";"
    time_column: str = "time_ms"  # or "timestamp_us"
    timestamp_us_start: int = 0  # initial device counter (set near 2**32 to force a wrap)
    mag_every: int = 1  # mag fields written on every k-th row only (others empty)
    bom: bool = False
    crlf: bool = False
    trailing_blank_lines: int = 0
    truncate_last_line: bool = False
    acc_unit: str = "g"
    gyr_unit: str = "dps"
    mag_unit: str = "uT"
    extra_columns: bool = False  # temp_c, status
    decimals: int = 6
    acc_lsb_per_g: float = 2048.0
    gyr_lsb_per_dps: float = 16.4
    mag_lsb_per_ut: float = 6.842

    def __post_init__(self) -> None:
        if self.delimiter not in (",", ";", "\t"):
            raise ValueError(f"RawVariant.delimiter: expected ',', ';' or '\\t', found {self.delimiter!r}")
        if self.decimal_comma and self.delimiter != ";":
            raise ValueError(
                "RawVariant.decimal_comma: only allowed with delimiter ';', "
                f"found delimiter {self.delimiter!r}"
            )
        if self.time_column not in ("time_ms", "timestamp_us"):
            raise ValueError(
                f"RawVariant.time_column: expected 'time_ms' or 'timestamp_us', found {self.time_column!r}"
            )
        if not 0 <= self.timestamp_us_start < _COUNTER_MOD:
            raise ValueError(
                f"RawVariant.timestamp_us_start: expected 0 <= value < 2**32, found {self.timestamp_us_start}"
            )
        if self.mag_every < 1:
            raise ValueError(f"RawVariant.mag_every: expected >= 1, found {self.mag_every}")
        if self.trailing_blank_lines < 0:
            raise ValueError(
                f"RawVariant.trailing_blank_lines: expected >= 0, found {self.trailing_blank_lines}"
            )
        if not 0 <= self.decimals <= 12:
            raise ValueError(f"RawVariant.decimals: expected 0..12, found {self.decimals}")
        for s in ("acc", "gyr", "mag"):
            unit_factor(s, getattr(self, f"{s}_unit"), getattr(self, LSB_KEYS[s]), where="RawVariant")


def _clean(v: object) -> str:
    return " ".join(str(v).split())


def _format_rate(v: float) -> str:
    return format(float(v), ".10g")


def write_raw(
    recording: Recording,
    path: str | os.PathLike[str],
    variant: RawVariant = RawVariant(),
    *,
    overwrite: bool = False,
) -> Path:
    """Write ``recording`` as an O-Motion raw text export laid out as ``variant`` says.

    The ``# key: value`` header comes from ``recording.info`` (omotion_format, device, serial,
    firmware, nominal sample_rate_hz, units, start_time, subject, session, activity, then the keys of
    ``info.extra``). Times are written relative to ``info.start_time_ns`` (``time_ms``), or as a
    32-bit microsecond counter starting at ``variant.timestamp_us_start`` (``timestamp_us``; the
    header's start_time is then the instant of the first sample, since a counter has no origin).
    Rows where ``recording.mag`` is NaN, and all rows but every ``mag_every``-th, have empty mag
    fields. The file is written to a temporary name and renamed when complete.

    Returns
    -------
    Path
        The path written.

    Raises
    ------
    OutputExistsError
        ``path`` exists and ``overwrite`` is false.
    ValueError
        The recording cannot be laid out this way (empty, times off the µs grid for a counter...).
    """
    import pandas as pd

    path = Path(path)
    if path.exists() and not overwrite:
        raise OutputExistsError("output exists", where=str(path), expected="a new file or --overwrite")
    n = len(recording)
    if n == 0:
        raise ValueError("write_raw: expected a recording with at least one sample, found 0")
    info = recording.info
    v = variant
    t_ns = np.asarray(recording.time_ns, dtype=np.int64)

    cols: dict[str, object] = {}
    if v.time_column == "time_ms":
        rel = t_ns - np.int64(info.start_time_ns)
        if (rel < 0).any():
            raise ValueError(
                "write_raw: time_ms must be >= 0; expected time_ns >= info.start_time_ns, "
                f"found a sample {int(-rel.min())} ns before it"
            )
        # integer arithmetic: exact to the nanosecond whatever the magnitude
        ms = pd.Series(rel // 1_000_000).astype(str)
        frac = pd.Series(rel % 1_000_000).astype(str).str.zfill(6)
        cols["time_ms"] = ms + ("," if v.decimal_comma else ".") + frac
        start_ns = int(info.start_time_ns)
    else:
        rel = t_ns - t_ns[0]
        if (rel % 1000 != 0).any():
            raise ValueError(
                "write_raw: timestamp_us needs times on a whole-microsecond grid; "
                "expected (time_ns - time_ns[0]) % 1000 == 0, found other values"
            )
        cols["timestamp_us"] = (np.int64(v.timestamp_us_start) + rel // 1000) % _COUNTER_MOD
        start_ns = int(t_ns[0])

    def scaled(a: np.ndarray, sensor: str) -> np.ndarray:
        unit = getattr(v, f"{sensor}_unit")
        f = unit_factor(sensor, unit, getattr(v, LSB_KEYS[sensor]))
        out = np.asarray(a, dtype=float) / f
        if unit.lower() == "lsb":
            out = np.round(out)
        return out

    for sensor in ("acc", "gyr", "mag"):
        a = getattr(recording, sensor)
        if a is None:
            continue
        s = scaled(a, sensor)
        if sensor == "mag" and v.mag_every > 1:
            s = s.copy()
            s[np.arange(n) % v.mag_every != 0] = np.nan
        is_lsb = getattr(v, f"{sensor}_unit").lower() == "lsb"
        for i, ax in enumerate("xyz"):
            # whole counts are written as integers (NaN → empty field)
            cols[f"{sensor}_{ax}"] = pd.array(s[:, i], dtype="Float64").astype("Int64") if is_lsb else s[:, i]
    if v.extra_columns:
        temp = recording.extra.get("temp_c")
        cols["temp_c"] = np.asarray(temp, dtype=float) if temp is not None else np.full(n, 25.0)
        status = recording.extra.get("status")
        st = np.zeros(n) if status is None else np.asarray(status, dtype=float)
        cols["status"] = pd.array(np.where(np.isfinite(st), st, np.nan), dtype="Float64").astype("Int64")

    header: list[tuple[str, str]] = [
        ("omotion_format", OMOTION_FORMAT_VERSION),
        ("device", info.device),
        ("serial", info.serial),
        ("firmware", info.firmware),
    ]
    rate = info.nominal_rate_hz if info.nominal_rate_hz is not None else info.measured_rate_hz
    if rate is None and n > 1:
        rate = recording.sample_rate_hz
    if rate is not None:
        header.append(("sample_rate_hz", _format_rate(rate)))
    for sensor in ("acc", "gyr", "mag"):
        if sensor == "mag" and recording.mag is None:
            continue
        unit = getattr(v, f"{sensor}_unit")
        header.append((f"{sensor}_unit", unit))
        if unit.lower() == "lsb":
            header.append((LSB_KEYS[sensor], _format_rate(getattr(v, LSB_KEYS[sensor]))))
    if v.time_column == "time_ms" and info.start_time:
        try:
            same = parse_iso8601_ns(info.start_time)[0] == start_ns
        except ValueError:
            same = False
        start_text = info.start_time if same else format_iso8601_ns(start_ns, _utc_offset_of(info.start_time))
    else:
        start_text = format_iso8601_ns(start_ns, _utc_offset_of(info.start_time))
    header += [
        ("start_time", start_text),
        ("subject", info.subject),
        ("session", info.session),
        ("activity", info.activity),
    ]
    reserved = {k for k, _ in header} | set(LSB_KEYS.values())
    header += [(k, val) for k, val in info.extra.items() if k not in reserved and re.fullmatch(r"\w+", k)]

    term = "\r\n" if v.crlf else "\n"
    df = pd.DataFrame(cols)
    body = df.to_csv(
        sep=v.delimiter,
        decimal="," if v.decimal_comma else ".",
        index=False,
        float_format=f"%.{v.decimals}f",
        na_rep="",
        lineterminator=term,
    )
    if v.truncate_last_line:
        body = body[: -len(term)]
        start = body.rfind(term) + len(term)
        last = body[start:]
        ncols = len(cols)
        # cut inside the field after the (ncols // 2)-th delimiter: fewer fields than the header
        pos = -1
        for _ in range(max(1, ncols // 2)):
            pos = last.find(v.delimiter, pos + 1)
        body = body[:start] + last[: pos + 2]
        if v.trailing_blank_lines:
            body += term
    body += term * v.trailing_blank_lines
    text = "".join(f"# {k}: {_clean(val)}{term}" for k, val in header) + body
    data = ("\ufeff" if v.bom else "").encode("utf-8") + text.encode("utf-8")

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "wb") as fh:
        fh.write(data)
    return path
