"""The raw reader's file, header and columns: reading the bytes (size, encoding, NUL, line length
checks), the ``#`` header and the column header row, the column layout, options against the header,
and unit factors. The fault table is in :mod:`omotion.ingest.raw`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ConfigError, IngestError
from ..records import FindingKind
from .profiles import LSB_KEYS, DeviceProfile, unit_factor
from .raw_findings import (
    _META_RE,
    _NUMBER_RE,
    _Findings,
)
from .rawwrite import OMOTION_FORMAT_VERSION, parse_iso8601_ns

# --------------------------------------------------------------------------------------------------
# file, header, columns
# --------------------------------------------------------------------------------------------------


@dataclass
class _Header:
    meta: dict[str, str]
    meta_lines: dict[str, int]
    columns: list[str]  # lower-cased, stripped
    raw_columns: list[str]
    header_line: int  # 1-based line number of the column header row
    delimiter: str
    body_offset: int  # byte offset of the first data line


def _long_line(data: bytes, limit: int) -> int:
    """Byte offset of the first line longer than ``limit`` bytes (excluding its newline), or -1.

    From each newline it jumps to the last newline within the next ``limit + 1`` bytes: none there
    means the line that starts after it is too long. About ``len(data) / limit`` ``rfind`` calls, no
    copy.
    """
    n = len(data)
    p = -1  # the newline before the current line (-1: start of file)
    while n - (p + 1) > limit:
        q = data.rfind(b"\n", p + 1, p + 2 + limit)
        if q < 0:
            return p + 1
        p = q
    return -1


def _decode(raw: bytes, findings: _Findings, line: int) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        if FindingKind.ENCODING not in findings.kinds:
            findings.add(
                FindingKind.ENCODING,
                "warning",
                "header is not valid UTF-8: decoded as Windows-1254 (Turkish)",
                [line],
            )
        return raw.decode("cp1254", errors="replace")


def _parse_header(data: bytes, start: int, name: str, findings: _Findings) -> _Header:
    meta: dict[str, str] = {}
    meta_lines: dict[str, int] = {}
    pos, line = start, 0
    n = len(data)
    while pos < n:
        end = data.find(b"\n", pos)
        end = n if end < 0 else end
        raw = data[pos:end].rstrip(b"\r")
        line += 1
        nxt = end + 1
        full = _decode(raw, findings, line).strip(" \r\n")  # keep tabs: trailing ones are empty columns
        text = full.strip()
        if not text:
            pos = nxt
            continue
        if text.startswith("#"):
            m = _META_RE.match(text)
            if m:
                key, value = m.group(1).lower(), m.group(2)
                if key in meta and meta[key] != value:
                    raise IngestError(
                        f"header key {key!r} given twice with different values",
                        where=f"{name}:{line}",
                        expected=f"{meta[key]!r} (line {meta_lines[key]})",
                        found=repr(value),
                    )
                meta.setdefault(key, value)
                meta_lines.setdefault(key, line)
            pos = nxt
            continue
        # the column header row
        counts = {d: text.count(d) for d in (",", ";", "\t")}
        delim = max(counts, key=lambda d: counts[d])
        if counts[delim] == 0:
            raise IngestError(
                "no delimited column header row",
                where=f"{name}:{line}",
                expected="a row like 'time_ms,acc_x,acc_y,...' delimited by ',', ';' or tab",
                found=repr(text[:80]),
            )
        raw_cols = [c.strip().strip('"').strip("'").strip() for c in full.split(delim)]
        if _NUMBER_RE.fullmatch(raw_cols[0].replace(",", ".")):
            raise IngestError(
                "no column header row",
                where=f"{name}:{line}",
                expected="a row of column names (time_ms,acc_x,...) before the data",
                found=f"a data row {text[:60]!r}",
            )
        cols = [c.lower() for c in raw_cols]
        dup = sorted({c for c in cols if cols.count(c) > 1})
        if dup:
            raise IngestError(
                "duplicate column names",
                where=f"{name}:{line}",
                expected="unique column names",
                found=", ".join(dup),
            )
        return _Header(meta, meta_lines, cols, raw_cols, line, delim, min(nxt, n))
    raise IngestError(
        "no column header row",
        where=f"{name}:{line}",
        expected="a row of column names (time_ms,acc_x,...) after the '#' header",
        found="end of file",
    )


@dataclass
class _Layout:
    time_index: int
    time_name: str
    time_kind: str
    acc: list[int]
    gyr: list[int]
    mag: list[int] | None
    extras: dict[str, int]  # name -> column index
    unknown_extras: list[str]


def _resolve_columns(hdr: _Header, profile: DeviceProfile, name: str) -> _Layout:
    cols = hdr.columns
    where = f"{name}:{hdr.header_line}"
    found = ",".join(hdr.raw_columns)
    time = next(((c.lower(), k) for c, k in profile.time_columns if c.lower() in cols), None)
    if time is None:
        raise IngestError(
            "missing time column",
            where=where,
            expected="one of " + ", ".join(c for c, _ in profile.time_columns),
            found=found,
        )

    def group(sensor: str, required: bool) -> list[int] | None:
        names = [c.lower() for c in getattr(profile, f"{sensor}_columns")]
        present = [c for c in names if c in cols]
        if not present and not required:
            return None
        if len(present) != 3:
            missing = [c for c in names if c not in cols]
            raise IngestError(
                f"missing {sensor} column{'s' if len(missing) > 1 else ''} " + ", ".join(missing),
                where=where,
                expected="columns " + ",".join(names),
                found=found,
            )
        return [cols.index(c) for c in names]

    acc = group("acc", True)
    gyr = group("gyr", True)
    mag = group("mag", profile.mag_required)
    used = {cols.index(time[0]), *acc, *gyr, *(mag or [])}
    known = {c.lower() for c in profile.extra_columns}
    other_time = {c.lower() for c, _ in profile.time_columns}
    extras = {}
    unknown = []
    for i, c in enumerate(cols):
        if i in used or not c:
            continue
        extras[hdr.raw_columns[i]] = i
        if c not in known and c not in other_time:
            unknown.append(hdr.raw_columns[i])
    assert acc is not None and gyr is not None
    return _Layout(cols.index(time[0]), time[0], time[1], acc, gyr, mag, extras, unknown)


# --------------------------------------------------------------------------------------------------
# options, units
# --------------------------------------------------------------------------------------------------


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, int | float) or isinstance(b, int | float):
        try:
            fa, fb = float(a), float(b)
        except (TypeError, ValueError):
            return False
        return abs(fa - fb) <= 1e-9 * max(abs(fa), abs(fb))
    return str(a).strip().lower() == str(b).strip().lower()


def _same_value(key: str, a: Any, b: Any) -> bool:
    """Whether an option and a header value say the same (units by their factor, times by instant)."""
    if _same(a, b):
        return True
    try:
        if key.endswith("_unit"):
            sensor = key.split("_")[0]
            return unit_factor(sensor, str(a), 1.0) == unit_factor(sensor, str(b), 1.0)
        if key == "start_time":
            return parse_iso8601_ns(str(a)) == parse_iso8601_ns(str(b))
    except (ConfigError, ValueError):
        return False
    return False


def _merge(key: str, hdr: _Header, options: dict[str, Any], name: str) -> tuple[Any, str]:
    """Value of ``key`` from an explicit option or the header (option and header must agree)."""
    opt = options.get(key)
    h = hdr.meta.get(key)
    if h is not None and h == "":
        h = None
    if opt is not None and h is not None and not _same_value(key, opt, h):
        raise IngestError(
            f"the header contradicts the option {key}",
            where=f"{name}:{hdr.meta_lines[key]}",
            expected=f"{key}: {opt} (given as an option)",
            found=f"{key}: {h} in the header",
        )
    if opt is not None:
        return opt, "option"
    if h is not None:
        return h, "header"
    return None, ""


def _float_meta(key: str, value: Any, hdr: _Header, name: str) -> float:
    try:
        v = float(str(value).replace(",", "."))
    except ValueError:
        v = float("nan")
    if not (np.isfinite(v) and v > 0):
        where = f"{name}:{hdr.meta_lines[key]}" if key in hdr.meta_lines else name
        raise IngestError(f"invalid {key}", where=where, expected="a positive number", found=repr(value))
    return v


def _unit_factors(
    hdr: _Header, profile: DeviceProfile, options: dict[str, Any], name: str, sensors: tuple[str, ...]
) -> tuple[dict[str, float], dict[str, str]]:
    factors, units = {}, {}
    for s in sensors:
        key = f"{s}_unit"
        unit, src = _merge(key, hdr, options, name)
        if unit is None:
            unit, src = getattr(profile, key), "profile"
        where = f"{name}:{hdr.meta_lines[key]}" if src == "header" else name
        if unit is None:
            raise IngestError(
                f"no {key}",
                where=name,
                expected=f"'# {key}: ...' in the header, the profile or an option",
                found="none of them",
            )
        lsb_key = LSB_KEYS[s]
        lsb, lsb_src = _merge(lsb_key, hdr, options, name)
        if lsb is None:
            lsb = getattr(profile, lsb_key)
        elif lsb_src == "header":
            lsb = _float_meta(lsb_key, lsb, hdr, name)
        try:
            factors[s] = unit_factor(s, str(unit), None if lsb is None else float(lsb), where=where)
        except ConfigError as exc:
            raise IngestError(str(exc).removeprefix(f"{where}: "), where=where) from exc
        units[s] = str(unit)
    return factors, units


#: header keys whose option value must agree with the file's header (checked by :func:`read_header`)
IDENTITY_KEYS = ("session", "subject", "activity", "device", "serial", "firmware")


def read_header(
    data: bytes, name: str, findings: _Findings, profile: DeviceProfile, options: dict[str, Any]
) -> tuple[_Header, _Layout, dict[str, float], dict[str, str]]:
    """The one reading of an export's header, for ``omotion ingest`` and ``omotion record``.

    Parses the ``#`` lines and the column row of ``data`` (a UTF-8 BOM skipped), resolves the columns
    against ``profile``, checks the export format version, derives the unit factors of every sensor
    present and checks that the identity keys (:data:`IDENTITY_KEYS`) of ``options`` agree with the
    header. Returns the header, the column layout, the unit factors to SI and the unit names.

    Raises
    ------
    IngestError
        The header is not understood, has another format version, or contradicts an option.
    """
    start = 3 if data.startswith(b"\xef\xbb\xbf") else 0
    hdr = _parse_header(data, start, name, findings)
    layout = _resolve_columns(hdr, profile, name)
    fmt = hdr.meta.get("omotion_format")
    if fmt is not None and fmt.strip() != OMOTION_FORMAT_VERSION:
        raise IngestError(
            "unsupported export format version",
            where=f"{name}:{hdr.meta_lines['omotion_format']}",
            expected=f"omotion_format: {OMOTION_FORMAT_VERSION}",
            found=f"omotion_format: {fmt}",
        )
    sensors = ("acc", "gyr") + (("mag",) if layout.mag is not None else ())
    factors, units = _unit_factors(hdr, profile, options, name, sensors)
    for key in IDENTITY_KEYS:
        _merge(key, hdr, options, name)  # a contradiction is an error
    return hdr, layout, factors, units


def _count_byte(data: bytes, byte: bytes, lo: int, hi: int, chunk: int = 1 << 22) -> int:
    """Occurrences of one ``byte`` in ``data[lo:hi]``: numpy over 4 MiB chunks (cache-sized, no
    copy), several times faster than ``bytes.count`` on large files.
    """
    view = np.frombuffer(data, dtype=np.uint8)
    b = byte[0]
    return sum(int(np.count_nonzero(view[i : min(i + chunk, hi)] == b)) for i in range(lo, hi, chunk))


def _rstrip_ws(data: bytes, lo: int, hi: int, ws: bytes = b" \r\n") -> int:
    """End index of ``data[lo:hi]`` without trailing ``ws`` bytes (no copy of the data).

    Tabs are not stripped: in a tab-delimited file, trailing tabs are empty fields.
    """
    while hi > lo and data[hi - 1] in ws:
        hi -= 1
    return hi
