"""Device profiles: what a raw export's header may leave out (units, ranges, column names, rate).

A profile is a frozen :class:`DeviceProfile`, loaded from ``configs/devices/<name>.toml`` (or any
TOML path) by :func:`load_profile`. Two profiles are built in and used when the configs folder is
absent: ``o-motion`` (the O-Motion export of DESIGN §4, the default) and ``generic-csv`` (a column
map and units for other CSV exports: ``t_s, ax, ay, az, gx, gy, gz, mx, my, mz``).

Precedence when reading a file: an explicit option (``read_raw(..., acc_unit="g")``, the CLI's
``--acc-unit``) > the file's ``# key: value`` header > the profile. A header that contradicts an
explicit option is an error; the profile only fills what the header lacks.

TOML layout (every key optional except ``name``; see ``configs/devices/o-motion.toml``)::

    name = "o-motion"
    description = "..."
    nominal_rate_hz = 100.0
    mag_required = false
    max_bad_row_fraction = 0.01
    [units]      acc = "g", gyr = "dps", mag = "uT", acc_lsb_per_g = ..., gyr_lsb_per_dps = ...,
                 mag_lsb_per_ut = ...
    [ranges]     acc_range_g = 16.0, gyr_range_dps = 2000.0, mag_range_ut = 4900.0
    [columns]    acc = ["acc_x", "acc_y", "acc_z"], gyr = [...], mag = [...],
                 extra = ["temp_c", "status"]
    [time]       time_ms = "ms", timestamp_us = "counter_us32"   # candidate columns → kind
    [rate]       warn_fraction = 0.005, error_fraction = 0.10
    [sample_delay]  devices = ["o-motion"], delay_s = 0.0026   # see DeviceProfile.sample_delay_s
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import config_dir, load_toml, reject_unknown_keys
from ..conventions import ACC_UNITS, DEG, GYR_UNITS, MAG_UNITS, STANDARD_GRAVITY
from ..errors import ConfigError

#: Time column kinds: float milliseconds / seconds / microseconds from the start, or the O-Motion
#: unsigned 32-bit microsecond counter that wraps at 2**32.
TIME_KINDS = ("ms", "s", "us", "counter_us32")

SENSORS = ("acc", "gyr", "mag")
#: Name of the LSB scale key of each sensor (counts per display unit).
LSB_KEYS = {"acc": "acc_lsb_per_g", "gyr": "gyr_lsb_per_dps", "mag": "mag_lsb_per_ut"}
#: SI value of one "display unit" the LSB scale refers to (g, °/s, µT).
_LSB_BASE = {"acc": STANDARD_GRAVITY, "gyr": DEG, "mag": 1.0}
_UNIT_TABLES = {"acc": ACC_UNITS, "gyr": GYR_UNITS, "mag": MAG_UNITS}


def known_units(sensor: str) -> list[str]:
    """The unit names accepted for ``sensor`` (``acc``, ``gyr``, ``mag``), ``lsb`` included."""
    names = {"acc": ["g", "m/s2"], "gyr": ["dps", "rad/s"], "mag": ["uT", "nT", "mG", "G"]}[sensor]
    return names + ["lsb"]


def unit_factor(
    sensor: str, unit: str, lsb_per_unit: float | None = None, *, where: str | None = None
) -> float:
    """Factor that converts a value of ``sensor`` in ``unit`` to omotion's SI (m/s², rad/s, µT).

    ``lsb`` needs ``lsb_per_unit`` (counts per g, per °/s or per µT). Unit names are
    case-insensitive, except that the magnetometer's ``G`` (gauss) and ``mG`` are matched
    case-insensitively as gauss/milligauss too (there is no other magnetometer unit they could mean).

    Raises
    ------
    ConfigError
        The unit is unknown, or ``lsb`` without a positive scale.
    """
    key = unit.strip().lower()
    if key == "lsb":
        if lsb_per_unit is None or not lsb_per_unit > 0:
            raise ConfigError(
                f"{sensor}_unit is lsb but {LSB_KEYS[sensor]} is not given",
                where=where,
                expected=f"a positive {LSB_KEYS[sensor]} (header, profile or option)",
                found=repr(lsb_per_unit),
            )
        return _LSB_BASE[sensor] / float(lsb_per_unit)
    table = _UNIT_TABLES[sensor]
    if key not in table:
        raise ConfigError(
            f"unknown {sensor}_unit",
            where=where,
            expected="one of " + ", ".join(known_units(sensor)),
            found=repr(unit),
        )
    return float(table[key])


@dataclass(frozen=True)
class DeviceProfile:
    """What to assume about a raw export when its header does not say (one device or export kind).

    Attributes
    ----------
    name, description
        Profile name (the TOML file stem) and a one-line description.
    acc_unit, gyr_unit, mag_unit
        Default units (see :func:`known_units`); ``None`` means the header must say.
    acc_lsb_per_g, gyr_lsb_per_dps, mag_lsb_per_ut
        Scales for ``lsb`` units (counts per g, per °/s, per µT).
    acc_range_g, gyr_range_dps, mag_range_ut
        Full-scale ranges (±); samples at or beyond them are reported as saturation. ``None``: no
        check.
    nominal_rate_hz
        Nominal sample rate when the header has no ``sample_rate_hz`` (only used to check the rate
        measured from the timestamps; never used as the rate itself).
    acc_columns, gyr_columns, mag_columns
        Column names of x, y, z (matched case-insensitively).
    time_columns
        Candidate time columns ``(name, kind)`` in order of preference, kind in :data:`TIME_KINDS`.
    extra_columns
        Per-sample columns that are kept in ``Recording.extra`` without a finding (others that are
        numeric are kept too, with an ``extra_column`` info finding).
    mag_required
        Whether a file without magnetometer columns is an error (else a warning finding).
    max_bad_row_fraction
        Ingest fails when more rows than ``max(10, fraction · rows)`` had to be skipped.
    rate_warn_fraction, rate_error_fraction
        Relative disagreement between measured and nominal rate that gives a warning / an error.
    sample_delay_devices, sample_delay_s
        ``[sample_delay]``: the delay of the IMU's samples behind their timestamps (its internal
        low-pass filters), s, measured against a reference, for the recordings whose device name
        (``SessionInfo.device``) contains one of ``sample_delay_devices`` (case-insensitive). The
        smoother advances its estimate by it (:mod:`omotion.fusion.smoother.latency`, which owns the
        look-up). ``None``: not measured (0 applied).
    """

    name: str
    description: str = ""
    acc_unit: str | None = "g"
    gyr_unit: str | None = "dps"
    mag_unit: str | None = "uT"
    acc_lsb_per_g: float | None = None
    gyr_lsb_per_dps: float | None = None
    mag_lsb_per_ut: float | None = None
    acc_range_g: float | None = None
    gyr_range_dps: float | None = None
    mag_range_ut: float | None = None
    nominal_rate_hz: float | None = None
    acc_columns: tuple[str, str, str] = ("acc_x", "acc_y", "acc_z")
    gyr_columns: tuple[str, str, str] = ("gyr_x", "gyr_y", "gyr_z")
    mag_columns: tuple[str, str, str] = ("mag_x", "mag_y", "mag_z")
    time_columns: tuple[tuple[str, str], ...] = (("time_ms", "ms"), ("timestamp_us", "counter_us32"))
    extra_columns: tuple[str, ...] = ("temp_c", "status")
    mag_required: bool = False
    max_bad_row_fraction: float = 0.01
    rate_warn_fraction: float = 0.005
    rate_error_fraction: float = 0.10
    sample_delay_devices: tuple[str, ...] = ()
    sample_delay_s: float | None = None

    def __post_init__(self) -> None:
        where = f"device profile {self.name!r}"
        if not all(isinstance(d, str) and d.strip() for d in self.sample_delay_devices):
            raise ConfigError(
                "sample_delay.devices must be non-empty device names",
                where=where,
                found=repr(self.sample_delay_devices),
            )
        if self.sample_delay_s is not None:
            if not 0.0 <= self.sample_delay_s < 1.0:
                raise ConfigError(
                    "sample_delay.delay_s out of range",
                    where=where,
                    expected="a delay in seconds, 0 <= delay_s < 1",
                    found=repr(self.sample_delay_s),
                )
            if not self.sample_delay_devices:
                raise ConfigError(
                    "sample_delay.delay_s without devices",
                    where=where,
                    expected='devices = ["<part of the device name>", ...] beside delay_s',
                    found="no devices",
                )
        for s in SENSORS:
            unit = getattr(self, f"{s}_unit")
            if unit is not None and unit.strip().lower() != "lsb":
                unit_factor(s, unit, where=where)
            lsb = getattr(self, LSB_KEYS[s])
            if lsb is not None and not lsb > 0:
                raise ConfigError(f"{LSB_KEYS[s]} must be positive", where=where, found=repr(lsb))
        for f in ("acc_range_g", "gyr_range_dps", "mag_range_ut", "nominal_rate_hz"):
            v = getattr(self, f)
            if v is not None and not v > 0:
                raise ConfigError(f"{f} must be positive", where=where, found=repr(v))
        for f in ("acc_columns", "gyr_columns", "mag_columns"):
            cols = getattr(self, f)
            if len(cols) != 3 or not all(isinstance(c, str) and c.strip() for c in cols):
                raise ConfigError(f"{f} must name three columns", where=where, found=repr(cols))
        if not self.time_columns:
            raise ConfigError("time_columns is empty", where=where, expected="at least one time column")
        for name, kind in self.time_columns:
            if kind not in TIME_KINDS:
                raise ConfigError(
                    f"time column {name!r} has unknown kind",
                    where=where,
                    expected="one of " + ", ".join(TIME_KINDS),
                    found=repr(kind),
                )
        if not 0.0 <= self.max_bad_row_fraction <= 1.0:
            raise ConfigError(
                "max_bad_row_fraction must be in [0, 1]", where=where, found=repr(self.max_bad_row_fraction)
            )
        if not 0.0 < self.rate_warn_fraction <= self.rate_error_fraction:
            raise ConfigError(
                "need 0 < rate_warn_fraction <= rate_error_fraction",
                where=where,
                found=f"{self.rate_warn_fraction}, {self.rate_error_fraction}",
            )


#: The default profile: the O-Motion 9DOF AHRS export (DESIGN §4). The ranges are the O-Motion
#: defaults (±16 g, ±2000 °/s, ±4900 µT); a file recorded with other ranges needs its own profile.
O_MOTION = DeviceProfile(
    name="o-motion",
    description="O-Motion 9DOF AHRS text export (DESIGN §4)",
    acc_range_g=16.0,
    gyr_range_dps=2000.0,
    mag_range_ut=4900.0,
    nominal_rate_hz=100.0,
)

#: Other CSV exports: seconds and SI units, columns named ax..mz.
GENERIC_CSV = DeviceProfile(
    name="generic-csv",
    description="Generic CSV IMU export: t_s, ax..az (m/s2), gx..gz (rad/s), mx..mz (uT)",
    acc_unit="m/s2",
    gyr_unit="rad/s",
    mag_unit="uT",
    acc_columns=("ax", "ay", "az"),
    gyr_columns=("gx", "gy", "gz"),
    mag_columns=("mx", "my", "mz"),
    time_columns=(("t_s", "s"), ("time_s", "s"), ("time_ms", "ms"), ("timestamp_us", "us")),
    extra_columns=("temp_c", "status"),
)

BUILTIN_PROFILES: dict[str, DeviceProfile] = {p.name: p for p in (O_MOTION, GENERIC_CSV)}
DEFAULT_PROFILE = "o-motion"

_TOP_KEYS = {
    "name",
    "description",
    "nominal_rate_hz",
    "mag_required",
    "max_bad_row_fraction",
    "units",
    "ranges",
    "columns",
    "time",
    "rate",
    "sample_delay",
}
_SECTION_KEYS = {
    "units": {"acc", "gyr", "mag", "acc_lsb_per_g", "gyr_lsb_per_dps", "mag_lsb_per_ut"},
    "ranges": {"acc_range_g", "gyr_range_dps", "mag_range_ut"},
    "columns": {"acc", "gyr", "mag", "extra"},
    "rate": {"warn_fraction", "error_fraction"},
    "sample_delay": {"devices", "delay_s"},
}


def profile_from_dict(d: dict[str, Any], *, where: str = "device profile") -> DeviceProfile:
    """Build a :class:`DeviceProfile` from the TOML layout in the module docstring.

    Raises
    ------
    ConfigError
        Unknown keys (a typo must not silently become the default), wrong types, invalid values.
    """
    reject_unknown_keys(d, _TOP_KEYS, where=where, error=ConfigError, section="device profile")
    for sec, keys in _SECTION_KEYS.items():
        sub = d.get(sec, {})
        if not isinstance(sub, dict):
            raise ConfigError(f"[{sec}] must be a table", where=where, found=type(sub).__name__)
        reject_unknown_keys(sub, keys, where=where, error=ConfigError, section=f"[{sec}]")
    if "name" not in d or not isinstance(d["name"], str):
        raise ConfigError("device profile has no name", where=where, expected='name = "<profile>"')
    kw: dict[str, Any] = {"name": d["name"]}

    def num(v: Any, key: str) -> float | None:
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ConfigError(f"{key} must be a number", where=where, found=repr(v))
        return float(v)

    def s(v: Any, key: str) -> str:
        if not isinstance(v, str):
            raise ConfigError(f"{key} must be a string", where=where, found=repr(v))
        return v

    if "description" in d:
        kw["description"] = s(d["description"], "description")
    if "nominal_rate_hz" in d:
        kw["nominal_rate_hz"] = num(d["nominal_rate_hz"], "nominal_rate_hz")
    if "mag_required" in d:
        if not isinstance(d["mag_required"], bool):
            raise ConfigError(
                "mag_required must be true or false", where=where, found=repr(d["mag_required"])
            )
        kw["mag_required"] = d["mag_required"]
    if "max_bad_row_fraction" in d:
        kw["max_bad_row_fraction"] = num(d["max_bad_row_fraction"], "max_bad_row_fraction")
    units = d.get("units", {})
    for sensor in SENSORS:
        if sensor in units:
            kw[f"{sensor}_unit"] = s(units[sensor], f"units.{sensor}")
        if LSB_KEYS[sensor] in units:
            kw[LSB_KEYS[sensor]] = num(units[LSB_KEYS[sensor]], f"units.{LSB_KEYS[sensor]}")
    for key, v in d.get("ranges", {}).items():
        kw[key] = num(v, f"ranges.{key}")
    cols = d.get("columns", {})
    for sensor in SENSORS:
        if sensor in cols:
            v = cols[sensor]
            if not isinstance(v, list) or len(v) != 3 or not all(isinstance(c, str) for c in v):
                raise ConfigError(
                    f"columns.{sensor} must list three column names", where=where, found=repr(v)
                )
            kw[f"{sensor}_columns"] = tuple(v)
    if "extra" in cols:
        v = cols["extra"]
        if not isinstance(v, list) or not all(isinstance(c, str) for c in v):
            raise ConfigError("columns.extra must be a list of names", where=where, found=repr(v))
        kw["extra_columns"] = tuple(v)
    if "time" in d:
        t = d["time"]
        if not isinstance(t, dict) or not all(
            isinstance(k, str) and isinstance(v, str) for k, v in t.items()
        ):
            raise ConfigError(
                "[time] must map column names to kinds",
                where=where,
                expected='e.g. time_ms = "ms"',
                found=repr(t),
            )
        kw["time_columns"] = tuple(t.items())
    rate = d.get("rate", {})
    if "warn_fraction" in rate:
        kw["rate_warn_fraction"] = num(rate["warn_fraction"], "rate.warn_fraction")
    if "error_fraction" in rate:
        kw["rate_error_fraction"] = num(rate["error_fraction"], "rate.error_fraction")
    delay = d.get("sample_delay", {})
    if "devices" in delay:
        v = delay["devices"]
        if not isinstance(v, list) or not all(isinstance(c, str) for c in v):
            raise ConfigError("sample_delay.devices must be a list of names", where=where, found=repr(v))
        kw["sample_delay_devices"] = tuple(v)
    if "delay_s" in delay:
        kw["sample_delay_s"] = num(delay["delay_s"], "sample_delay.delay_s")
    try:
        return DeviceProfile(**kw)
    except ConfigError as exc:
        raise ConfigError(str(exc), where=where) from exc


def available_profiles() -> list[str]:
    """Names of the profiles found in ``configs/devices/`` plus the built-in ones."""
    names = set(BUILTIN_PROFILES)
    d = config_dir() / "devices"
    if d.is_dir():
        names.update(p.stem for p in d.glob("*.toml"))
    return sorted(names)


def load_profile(name_or_path: str | os.PathLike[str] | DeviceProfile | None = None) -> DeviceProfile:
    """Load a device profile by name (``configs/devices/<name>.toml``) or TOML path.

    ``None`` gives the default profile (``o-motion``). A name whose TOML file is absent falls back to
    the built-in profile of that name. A :class:`DeviceProfile` is returned unchanged.

    Raises
    ------
    ConfigError
        The name is neither a file, a configured profile nor a built-in one; the TOML is invalid.
    """
    if isinstance(name_or_path, DeviceProfile):
        return name_or_path
    if name_or_path is None:
        name_or_path = DEFAULT_PROFILE
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.is_file():
        if not p.is_file():
            raise ConfigError(
                "device profile file not found",
                where=str(p.name),
                expected="an existing TOML file",
                found="no such file",
            )
        return profile_from_dict(load_toml(p, required=True), where=p.name)
    name = str(name_or_path)
    d = load_toml(f"devices/{name}.toml")
    if d:
        return profile_from_dict(d, where=f"devices/{name}.toml")
    if name in BUILTIN_PROFILES:
        return BUILTIN_PROFILES[name]
    raise ConfigError(
        "unknown device profile",
        where=name,
        expected="one of " + ", ".join(available_profiles()) + " or a .toml path",
        found=repr(name),
    )


def with_overrides(profile: DeviceProfile, **changes: Any) -> DeviceProfile:
    """A copy of ``profile`` with some fields changed (validated again)."""
    reject_unknown_keys(
        changes,
        (f.name for f in dataclasses.fields(DeviceProfile)),
        where=profile.name,
        error=ConfigError,
        section="device profile",
        noun="field",
    )
    return dataclasses.replace(profile, **changes)
