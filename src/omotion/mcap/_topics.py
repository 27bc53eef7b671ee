"""Which messages each topic writes from a block of samples, and the checks and encodings of what
goes on them (extra columns, orientations). Used by :class:`omotion.mcap.session.SessionWriter`.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..conventions import wxyz_to_xyzw
from ..errors import McapFormatError
from ..records import Calibration, Orientation
from .schemas import STATE_ENCODING_KEY, STATE_FLOAT32, dumps, set_times

__all__ = [
    "ExtraColumn",
    "extra_columns",
    "declared_columns",
    "require_shape",
    "Samples",
    "Topic",
    "ImuRawTopic",
    "MagTopic",
    "TruthTopic",
    "ExtraTopic",
    "OrientationTopic",
    "OrientationArrays",
    "orientation_arrays",
    "NO_STATE",
    "META_SENSORS",
    "SENSOR_NAME_PATTERN",
    "check_sensor_name",
    "sensor_topic",
    "sensor_meta_name",
    "sensor_attachment_name",
]


# ------------------------------------------------------------------------------------------------
# Sensor namespaces of a multi-sensor session (topic names only: the encodings are the same)
# ------------------------------------------------------------------------------------------------

#: The metadata record of a multi-sensor session: its name, its sensors in order, the clock
#: alignment. A file without it is a one-sensor session (today's topics, no namespace).
META_SENSORS = "omotion.sensors"
#: A sensor name: a plain identifier (it becomes a topic level and a file-name part).
SENSOR_NAME_PATTERN = r"[A-Za-z][A-Za-z0-9_]{0,31}"
#: Names that would make a sensor's topics collide with the one-sensor topics.
_RESERVED = frozenset({"imu", "truth", "orientation", "joint"})


def check_sensor_name(name: str, where: str | None = None) -> str:
    """``name`` when it is usable as a sensor namespace, else :class:`McapFormatError`."""
    if not isinstance(name, str) or not re.fullmatch(SENSOR_NAME_PATTERN, name) or name.lower() in _RESERVED:
        raise McapFormatError(
            "sensor name is not usable as a topic namespace",
            where=where,
            expected=f"a plain identifier ({SENSOR_NAME_PATTERN}), not one of {sorted(_RESERVED)}",
            found=repr(name),
        )
    return name


def sensor_topic(sensor: str, topic: str) -> str:
    """``/thigh/imu/data_raw`` for sensor ``thigh`` and ``/imu/data_raw``; ``topic`` itself for ``""``."""
    return f"/{sensor}{topic}" if sensor else topic


def sensor_meta_name(sensor: str, name: str) -> str:
    """``omotion.session/thigh`` for sensor ``thigh``; ``name`` itself for ``""``."""
    return f"{name}/{sensor}" if sensor else name


def sensor_attachment_name(sensor: str, name: str) -> str:
    """``calibration.thigh.json`` for sensor ``thigh`` and ``calibration.json``; ``name`` for ``""``."""
    if not sensor:
        return name
    stem, dot, ext = name.rpartition(".")
    return f"{stem}.{sensor}.{ext}" if dot else f"{name}.{sensor}"


def require_shape(a: np.ndarray, shape: tuple[int, ...], message: str, where: str) -> None:
    """Raise :class:`McapFormatError` (``message``, the expected and the found shape) unless
    ``a.shape == shape``.
    """
    if a.shape != shape:
        raise McapFormatError(message, where=where, expected=str(shape), found=str(a.shape))


def check_angle_track(
    kind: str, name: str, time_ns: Any, angles_rad: Any, sigma_rad: Any, width: int, where: str
) -> None:
    """An angle track (a joint's or a segment's) before it is written: a valid name, angles and 1σ of
    shape (N, ``width``) on N strictly increasing times (:class:`McapFormatError` otherwise).
    """
    from .session import check_times

    check_sensor_name(name, where)
    n = len(time_ns)
    for label, a in (("angles_rad", angles_rad), ("sigma_rad", sigma_rad)):
        require_shape(
            np.asarray(a), (n, width), f"{kind} {label} do not match its times", f"{where} {kind} {name}"
        )
    check_times(np.asarray(time_ns, dtype=np.int64), f"{where} {kind} {name}")


@dataclass(frozen=True)
class ExtraColumn:
    """One extra per-sample column on ``/imu/extra``: ``name`` as in the recording, ``field`` the
    message field (a ROS identifier), ``dtype`` the numpy dtype string it is read back as (or
    ``"str"``, then ``categories`` holds the values, the topic their codes).
    """

    name: str
    field: str
    dtype: str
    categories: tuple[str, ...] | None = None

    def meta(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name, "field": self.field, "dtype": self.dtype}
        if self.categories is not None:
            d["categories"] = list(self.categories)
        return d

    def encode(self, values: Any, n: int, where: str) -> np.ndarray:
        """(n,) float64 of this column's values (codes for a string column)."""
        a = np.asarray(values)
        require_shape(a, (n,), f"extra column {self.name!r} has the wrong shape", where)
        if self.categories is not None:
            codes = {v: i for i, v in enumerate(self.categories)}
            try:
                return np.array([codes[str(v)] for v in a.tolist()], dtype=np.float64)
            except KeyError as exc:
                raise McapFormatError(
                    f"extra column {self.name!r} has a value not among its categories",
                    where=where,
                    expected=f"one of {list(self.categories)[:10]}",
                    found=repr(exc.args[0]),
                ) from None
        if a.dtype.kind not in "fiub":
            raise McapFormatError(
                f"extra column {self.name!r} must be numeric", where=where, found=str(a.dtype)
            )
        if a.dtype.kind in "iu" and len(a) and np.abs(a.astype(np.float64)).max() > 2**53:
            raise McapFormatError(
                f"extra column {self.name!r} has integers too large for float64", where=where
            )
        return a.astype(np.float64)


def _field_names(names: Sequence[str]) -> list[str]:
    """ROS field names for column names: lower case, ``[a-z0-9_]``, starting with a letter, unique."""
    fields: list[str] = []
    used: set[str] = set()
    for name in names:
        base = re.sub(r"[^a-z0-9_]", "_", name.lower())
        if not base or not base[0].isalpha():
            base = "x_" + base
        base = base.rstrip("_") or "x"
        fname, k = base, 1
        while fname in used:
            k += 1
            fname = f"{base}_{k}"
        used.add(fname)
        fields.append(fname)
    return fields


def extra_columns(extra: Mapping[str, Any], n: int, where: str) -> list[ExtraColumn]:
    """The columns of a whole recording's ``extra`` (string columns get the table of their
    distinct values).
    """
    out: list[ExtraColumn] = []
    for (name, values), fname in zip(extra.items(), _field_names(list(extra)), strict=True):
        a = np.asarray(values)
        require_shape(a, (n,), f"extra column {name!r} has the wrong shape", where)
        if a.dtype.kind in "fiub":
            out.append(ExtraColumn(name, fname, a.dtype.str))
        else:
            out.append(ExtraColumn(name, fname, "str", tuple(sorted({str(v) for v in a.tolist()}))))
    return out


def declared_columns(spec: Sequence[str] | Mapping[str, Any] | Sequence[ExtraColumn]) -> list[ExtraColumn]:
    if isinstance(spec, Mapping):
        names = list(spec)
        dtypes = [np.dtype(spec[k]) for k in names]
    else:
        items = list(spec)
        if all(isinstance(c, ExtraColumn) for c in items):
            return list(items)  # type: ignore[arg-type]
        names = [str(c) for c in items]
        dtypes = [np.dtype(np.float64)] * len(names)
    for name, dt in zip(names, dtypes, strict=True):
        if dt.kind not in "fiub":
            raise McapFormatError(
                f"extra column {name!r}: a streamed column must be numeric or bool",
                expected="a float, integer or bool dtype",
                found=str(dt),
            )
    return [ExtraColumn(n, f, dt.str) for n, f, dt in zip(names, _field_names(names), dtypes, strict=True)]


# ------------------------------------------------------------------------------------------------
# One block of samples, as the topics need them
# ------------------------------------------------------------------------------------------------


@dataclass
class Samples:
    """Samples of one or more appended blocks (float64 arrays; views of the block when possible)."""

    t: np.ndarray  # (n,) int64
    acc: np.ndarray  # (n, 3)
    gyr: np.ndarray  # (n, 3)
    mag: np.ndarray | None  # (n, 3) µT, NaN rows without a sample
    quat: np.ndarray | None  # (n, 4) wxyz truth
    extra: np.ndarray | None  # (n, K) float64

    def __len__(self) -> int:
        return len(self.t)

    def part(self, a: int, z: int) -> Samples:
        return Samples(*(None if x is None else x[a:z] for x in self._arrays()))

    def copy(self) -> Samples:
        return Samples(*(None if x is None else np.array(x) for x in self._arrays()))

    @staticmethod
    def concat(parts: list[Samples]) -> Samples:
        cols = list(zip(*(p._arrays() for p in parts), strict=True))
        return Samples(*(None if c[0] is None else np.concatenate(c) for c in cols))

    def _arrays(self) -> tuple[np.ndarray | None, ...]:
        return (self.t, self.acc, self.gyr, self.mag, self.quat, self.extra)


class Topic:
    """One channel: its record dtype and which messages of a block of samples it writes."""

    #: ``fill(records, times, seq0)`` writes the per-message header too (in one pass with the payload,
    #: :func:`omotion.mcap._fill.fill_records`); else the writer calls ``set_times`` then ``fill(records)``
    fills_header = False

    def __init__(self, channel_id: int, dtype: np.dtype) -> None:
        self.channel_id = channel_id
        self.dtype = dtype
        self.seq = 0  # messages written so far (the next message's sequence number)

    def messages(self, s: Samples) -> tuple[np.ndarray, Any]:
        """(log times, fill(records)) of this channel's messages among the samples ``s`` (with
        :attr:`fills_header`, fill(records, times, seq0)).
        """
        raise NotImplementedError

    def finish(self) -> None:
        """Called once after the last block (raises when messages were left unwritten)."""


def _fill_records() -> Any:
    """:func:`omotion.mcap._fill.fill_records` in a process that has numba loaded already (the
    streamed ingest, a session, the recorder after its warm-up); else None: the numpy fill, the same
    bytes, so that writing a session never costs numba's start (~1-2 CPU-s, ~150 MB) by itself (a
    BROAD or TyREX ingest, a standalone write).
    """
    import sys

    if "numba" not in sys.modules:
        return None
    from ._fill import fill_records

    return fill_records


class ImuRawTopic(Topic):
    fills_header = True

    def messages(self, s: Samples) -> tuple[np.ndarray, Any]:
        def fill(r: np.ndarray, times: np.ndarray, seq0: int) -> None:
            fast = _fill_records()
            if fast is None:
                set_times(r, times, seq0)
                r["orientation_covariance"][:, 0] = -1.0  # ROS's "no orientation"
                r["angular_velocity"] = s.gyr
                r["linear_acceleration"] = s.acc
                return
            fast(
                r, times, seq0,
                const=("orientation_covariance", -1.0),
                a=("angular_velocity", s.gyr),
                b=("linear_acceleration", s.acc),
            )  # fmt: skip

        return s.t, fill


class MagTopic(Topic):
    fills_header = True

    def __init__(self, channel_id: int, dtype: np.dtype, convert: Any) -> None:
        super().__init__(channel_id, dtype)
        self.convert = convert

    def messages(self, s: Samples) -> tuple[np.ndarray, Any]:
        mag: np.ndarray = s.mag  # type: ignore[assignment]  (a MagTopic topic exists only with_mag)
        with np.errstate(invalid="ignore", over="ignore"):
            finite = bool(np.isfinite(np.add.reduce(mag, axis=None)))  # no NaN row (the usual case)
        rows = None if finite else np.flatnonzero(~np.isnan(mag).all(axis=1))
        sel: Any = slice(None) if rows is None or len(rows) == len(s) else rows

        def fill(r: np.ndarray, times: np.ndarray, seq0: int) -> None:
            fast = _fill_records()
            if fast is None:
                set_times(r, times, seq0)
                r["magnetic_field"] = self.convert(mag[sel])
                return
            fast(r, times, seq0, a=("magnetic_field", self.convert(mag[sel])))

        return s.t[sel], fill


class TruthTopic(Topic):
    def messages(self, s: Samples) -> tuple[np.ndarray, Any]:
        def fill(r: np.ndarray) -> None:
            r["quaternion"] = wxyz_to_xyzw(s.quat)

        return s.t, fill


class ExtraTopic(Topic):
    def messages(self, s: Samples) -> tuple[np.ndarray, Any]:
        def fill(r: np.ndarray) -> None:
            if s.extra is not None and s.extra.shape[1]:
                r["values"] = s.extra

        return s.t, fill


class OrientationTopic(Topic):
    """``/orientation/<filter>`` (``state=False``) or its ``/state``: a whole-recording estimate whose
    messages are written with the blocks holding their times (which must be sample times).
    """

    def __init__(self, channel_id: int, dtype: np.dtype, o: OrientationArrays, state: bool) -> None:
        super().__init__(channel_id, dtype)
        self.o = o
        self.state = state
        self.next = 0  # index of the next estimate to write

    def messages(self, s: Samples) -> tuple[np.ndarray, Any]:
        o = self.o
        if not len(s):
            return s.t[:0], None
        a = int(np.searchsorted(o.t, s.t[0], side="left"))
        z = int(np.searchsorted(o.t, s.t[-1], side="right"))
        pos = np.searchsorted(s.t, o.t[a:z])
        if a != self.next or np.any(s.t[np.minimum(pos, len(s) - 1)] != o.t[a:z]):
            raise McapFormatError(
                f"Orientation of filter {o.name!r} has times that are not sample times", where=o.where
            )
        self.next = z
        idx = slice(a, z)
        if self.state:

            def fill(r: np.ndarray) -> None:
                r["euler_deg"] = o.eul[idx]
                r["sigma_deg"] = np.nan if o.sigma is None else o.sigma[idx]
                r["gyro_bias"] = np.nan if o.bias is None else o.bias[idx]
                r["flags"] = o.flags[idx]
                r["diag_len"] = o.diag.shape[1]
                if o.diag.shape[1]:
                    r["diagnostics"] = o.diag[idx]

            return o.t[idx], fill

        # The rates and accelerations are not repeated here (they are /imu/data_raw's samples, and a
        # copy per filter was half of a fused file): zero, with covariance[0] = -1, ROS's "not
        # provided". The quaternion and the covariance go in at float32 precision (in their float64
        # fields, so every ROS reader reads them; the low mantissa bytes then compress away): float32
        # is 6e-8 relative, 1e-7 rad of attitude, against estimates good to 1e-3 rad at best.
        def fill_imu(r: np.ndarray) -> None:
            r["orientation"] = o.q_xyzw[idx].astype(np.float32)
            if o.cov is None:
                r["orientation_covariance"][:, 0] = -1.0
            else:
                r["orientation_covariance"] = o.cov[idx].astype(np.float32)
            r["angular_velocity_covariance"][:, 0] = -1.0
            r["linear_acceleration_covariance"][:, 0] = -1.0

        return o.t[idx], fill_imu

    def finish(self) -> None:
        if self.next != len(self.o.t):
            raise McapFormatError(
                f"Orientation of filter {self.o.name!r} has times that are not sample times",
                where=self.o.where,
            )


@dataclass
class OrientationArrays:
    """An Orientation checked and laid out for its two topics."""

    name: str
    where: str
    t: np.ndarray
    q_xyzw: np.ndarray
    eul: np.ndarray
    cov: np.ndarray | None
    sigma: np.ndarray | None
    bias: np.ndarray | None
    flags: np.ndarray  # (m,) uint32
    diag: np.ndarray  # (m, K) in the state message's precision; (0, K) without a state message
    state_float32: bool  # the state message in float32 (False: a diagnostic needs float64)
    with_state: bool  # the /state topic is written (the main filter, or every one on request)
    imu_meta: dict[str, str]
    state_meta: dict[str, str]


#: Integers up to this magnitude are exact in float32 (2**24).
_FLOAT32_EXACT_INT = 1 << 24


#: ``state`` channel metadata of an orientation topic written without its ``/state`` topic.
NO_STATE = "none: Euler angles from the quaternion, their sigma from the covariance (on reading)"


def orientation_arrays(
    o: Orientation, calibration: Calibration | None, where: str, *, with_state: bool = True
) -> OrientationArrays:
    """``o`` checked and laid out; ``with_state=False``: no ``/state`` topic, the orientation
    channel's metadata then keeps what a reader needs besides (``heading_available``, ``params``).
    """
    m = len(o.time_ns)
    name = o.filter
    if not re.fullmatch(r"[A-Za-z0-9_.\-]+", name or ""):
        raise McapFormatError(
            "filter name is not usable in a topic",
            where=where,
            expected="letters, digits, '_', '-', '.'",
            found=repr(name),
        )
    ot = np.asarray(o.time_ns, dtype=np.int64)
    q = np.asarray(o.quat, dtype=np.float64)
    eul = np.asarray(o.euler_deg, dtype=np.float64)
    for label, a, shape in (("quat", q, (m, 4)), ("euler_deg", eul, (m, 3))):
        require_shape(a, shape, f"Orientation.{label} of filter {name!r} has the wrong shape", where)
    if m and (ot[0] < 0 or np.any(np.diff(ot) <= 0)):
        raise McapFormatError(
            f"Orientation.time_ns of filter {name!r} must be ≥ 0 and strictly increasing", where=where
        )
    cov = None if o.cov_rad2 is None else np.asarray(o.cov_rad2, dtype=np.float64).reshape(m, 9)
    flag_names = list(o.flags)
    if len(flag_names) > 32:
        raise McapFormatError(
            f"filter {name!r} has more than 32 flags", where=where, found=str(len(flag_names))
        )
    flags = np.zeros(m, dtype=np.uint32)
    for i, fname in enumerate(flag_names):
        f = np.asarray(o.flags[fname], dtype=bool)
        require_shape(f, (m,), f"flag {fname!r} of filter {name!r} has the wrong shape", where)
        flags |= f.astype(np.uint32) << np.uint32(i)
    diag_spec: list[dict[str, Any]] = []
    diag_cols: list[np.ndarray] = []
    float32 = True
    for dname, a in o.diagnostics.items():
        a = np.asarray(a)
        if a.ndim < 1 or a.shape[0] != m or a.dtype.kind not in "fiub":
            raise McapFormatError(
                f"diagnostic {dname!r} of filter {name!r} must be numeric, one row per sample",
                where=where,
                expected=f"({m}, ...)",
                found=f"{a.dtype} {a.shape}",
            )
        diag_spec.append({"name": dname, "shape": list(a.shape[1:]), "dtype": a.dtype.str})
        diag_cols.append(a.reshape(m, -1))
        if a.dtype.kind in "iu" and a.size and np.abs(a.astype(np.float64)).max() > _FLOAT32_EXACT_INT:
            float32 = False  # an integer float32 would round: this filter's state stays float64
    # one array of the columns, in the message's precision (float64 → float32 rounds as the message
    # would); none when no state message is written (its largest array, 216 B a sample for paper)
    width = sum(c.shape[1] for c in diag_cols)
    diag = np.empty((m if with_state else 0, width), dtype=np.float32 if float32 else np.float64)
    if with_state:
        col = 0
        for c in diag_cols:
            diag[:, col : col + c.shape[1]] = c
            col += c.shape[1]
    sigma = None if o.sigma_deg is None else np.asarray(o.sigma_deg, dtype=np.float64)
    bias = None if o.gyro_bias_rad_s is None else np.asarray(o.gyro_bias_rad_s, dtype=np.float64)
    return OrientationArrays(
        name=name,
        where=where,
        t=ot,
        q_xyzw=wxyz_to_xyzw(q),
        eul=eul,
        cov=cov,
        sigma=sigma,
        bias=bias,
        flags=flags,
        diag=diag,
        state_float32=float32,
        with_state=with_state,
        imu_meta={
            "filter": name,
            "earth_frame": "ENU",
            "orientation": "x, y, z, w; sensor -> ENU; float32 precision",
            "covariance": "rad^2, float32 precision" if cov is not None else "none",
            "rates": "none: the samples are on /imu/data_raw",
            **(
                {}
                if with_state
                else {
                    "state": NO_STATE,
                    "heading_available": dumps(bool(o.heading_available)),
                    "params": dumps(o.params),
                }
            ),
        },
        state_meta={
            "filter": name,
            "flag_names": dumps(flag_names),
            "diagnostics": dumps(diag_spec),
            "diagnostics_width": str(diag.shape[1]),
            "has_sigma": dumps(sigma is not None),
            "has_gyro_bias": dumps(bias is not None),
            "heading_available": dumps(bool(o.heading_available)),
            "params": dumps(o.params),
            **({STATE_ENCODING_KEY: STATE_FLOAT32} if float32 else {}),
        },
    )
