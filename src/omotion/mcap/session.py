"""Records → topics: :class:`SessionWriter` (streaming, block by block) and :func:`write_session`
(one whole recording, a thin call of the writer).

How the file becomes visible
----------------------------
The writer writes ``<name>.mcap.partial`` beside the output and renames it to ``<name>.mcap``
when :meth:`SessionWriter.close` has written the summary (fsync before and after the rename), so a
file under the final name is always complete. Until then the partial file is a valid MCAP prefix:
after :meth:`SessionWriter.flush` every sample appended so far is on disk in complete chunks, and
``omotion recover <name>.mcap.partial -o <name>.mcap`` salvages them if the writer dies (SIGKILL,
power loss). An exception inside the ``with`` block removes the partial file when nothing was
flushed (nothing was promised); after a flush it is kept for ``recover``. A partial file already
there (a writer that died) is never clobbered silently: the writer refuses to start unless
``overwrite`` is given, and the message says how to recover it.

Where metadata goes
-------------------
``omotion.session``, ``omotion.calibration`` (with the ``calibration.json`` attachment) and
``omotion.provenance`` are written before the first chunk, so a cut file keeps them.
``omotion.qc`` goes there too when :meth:`SessionWriter.set_qc` was called before the first chunk
was written, and ``omotion.truth`` (it holds the movement intervals of the whole recording) when
the first :meth:`~SessionWriter.append` was also the last (``last=True``): this is what
:func:`write_session` does, which therefore writes the same bytes as the whole-recording writer
before it. Otherwise they are written after the last chunk, at :meth:`SessionWriter.close`;
readers take the last record of a name.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..config import config_hashes
from ..conventions import NS_PER_S, UT_TO_T, wxyz_to_xyzw
from ..errors import McapFormatError, OutputExistsError
from ..records import Calibration, Orientation, QCReport, Recording, SessionInfo
from .schemas import (
    BODY,
    CALIBRATION_ATTACHMENT,
    FRAME_ID,
    IMU_SCHEMA,
    LIBRARY,
    MAG_SCHEMA,
    META_CALIBRATION,
    META_PROVENANCE,
    META_QC,
    META_SESSION,
    META_TRUTH,
    ORIENTATION_PREFIX,
    QUAT_STAMPED_SCHEMA,
    STATE_SCHEMA,
    STATE_SUFFIX,
    TOPIC_EXTRA,
    TOPIC_IMU,
    TOPIC_MAG,
    TOPIC_MAG_CAL,
    TOPIC_TRUTH,
    dumps,
    encode_meta,
    extra_body,
    extra_schema,
    mask_to_intervals,
    record_dtype,
    set_times,
    state_body,
    template_records,
)
from .writer import McapWriter

__all__ = [
    "SessionWriter",
    "ExtraColumn",
    "write_session",
    "provenance",
    "command_line",
    "output_path",
    "PARTIAL_SUFFIX",
    "CHUNK_TARGET_BYTES",
]

#: Uncompressed bytes aimed at per chunk (the largest channel of a block of samples).
CHUNK_TARGET_BYTES = 1 << 20

#: Suffix of the file a writer writes until it is closed.
PARTIAL_SUFFIX = ".partial"


# ------------------------------------------------------------------------------------------------
# Provenance (built by the callers: the writer never reads the command line)
# ------------------------------------------------------------------------------------------------


def command_line(argv: Sequence[str]) -> str:
    """The command as provenance records it: program name without its folder, then the arguments
    (``omotion ingest raw/s.txt -o sessions``); ``""`` for an empty ``argv``."""
    return " ".join([Path(argv[0]).name, *argv[1:]]) if argv else ""


def provenance(fields: Mapping[str, Any] | None = None, *, argv: Sequence[str] = ()) -> dict[str, Any]:
    """The provenance omotion's commands write: ``command`` (from ``argv``, e.g. ``sys.argv``, as
    the caller gives it), ``config_hashes`` (sha256 of every config file in use), then ``fields``
    (whose keys win). The writer puts ``omotion_version`` and ``library`` before it."""
    out: dict[str, Any] = {"command": command_line(argv), "config_hashes": config_hashes()}
    out.update(fields or {})
    return out


# ------------------------------------------------------------------------------------------------
# Checks and encodings
# ------------------------------------------------------------------------------------------------


def output_path(path: str | os.PathLike[str], *, fused: bool) -> Path:
    """``path`` itself for a ``*.mcap`` name, else ``path / "session.mcap"`` (``fused.mcap``)."""
    p = Path(path)
    if p.is_dir() or p.suffix.lower() != ".mcap":
        return p / ("fused.mcap" if fused else "session.mcap")
    return p


def _check_times(time_ns: Any, where: str) -> np.ndarray:
    t = np.asarray(time_ns)
    if t.ndim != 1 or not np.issubdtype(t.dtype, np.integer):
        raise McapFormatError(
            "time_ns must be a 1-D integer array",
            where=where,
            expected="(N,) int64 ns",
            found=f"{t.dtype} shape {t.shape}",
        )
    t = t.astype(np.int64, copy=False)
    if len(t):
        if t[0] < 0:
            raise McapFormatError(
                "sample times must be UTC epoch ns ≥ 0 (MCAP log_time is unsigned)",
                where=f"{where} sample 0",
                found=str(int(t[0])),
            )
        if t[-1] >= (2**31) * NS_PER_S:
            raise McapFormatError(
                "sample time beyond the int32 seconds of a ROS 2 header stamp",
                where=where,
                found=str(int(t[-1])),
            )
        bad = np.flatnonzero(np.diff(t) <= 0)
        if len(bad):
            i = int(bad[0]) + 1
            raise McapFormatError(
                "sample times must be strictly increasing",
                where=f"{where} sample {i}",
                expected=f"> {int(t[i - 1])}",
                found=str(int(t[i])),
            )
    return t


def _require_shape(a: np.ndarray, shape: tuple[int, ...], message: str, where: str) -> None:
    """Raise :class:`McapFormatError` (``message``, the expected and the found shape) unless
    ``a.shape == shape``."""
    if a.shape != shape:
        raise McapFormatError(message, where=where, expected=str(shape), found=str(a.shape))


@dataclass(frozen=True)
class ExtraColumn:
    """One extra per-sample column on ``/imu/extra``: ``name`` as in the recording, ``field`` the
    message field (a ROS identifier), ``dtype`` the numpy dtype string it is read back as (or
    ``"str"``, then ``categories`` holds the values, the topic their codes)."""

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
        _require_shape(a, (n,), f"extra column {self.name!r} has the wrong shape", where)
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
    distinct values)."""
    out: list[ExtraColumn] = []
    for (name, values), fname in zip(extra.items(), _field_names(list(extra)), strict=True):
        a = np.asarray(values)
        _require_shape(a, (n,), f"extra column {name!r} has the wrong shape", where)
        if a.dtype.kind in "fiub":
            out.append(ExtraColumn(name, fname, a.dtype.str))
        else:
            out.append(ExtraColumn(name, fname, "str", tuple(sorted({str(v) for v in a.tolist()}))))
    return out


def _declared_columns(spec: Sequence[str] | Mapping[str, Any] | Sequence[ExtraColumn]) -> list[ExtraColumn]:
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
class _Samples:
    """Samples of one or more appended blocks (float64 arrays; views of the block when possible)."""

    t: np.ndarray  # (n,) int64
    acc: np.ndarray  # (n, 3)
    gyr: np.ndarray  # (n, 3)
    mag: np.ndarray | None  # (n, 3) µT, NaN rows without a sample
    quat: np.ndarray | None  # (n, 4) wxyz truth
    extra: np.ndarray | None  # (n, K) float64

    def __len__(self) -> int:
        return len(self.t)

    def part(self, a: int, z: int) -> _Samples:
        return _Samples(*(None if x is None else x[a:z] for x in self._arrays()))

    def copy(self) -> _Samples:
        return _Samples(*(None if x is None else np.array(x) for x in self._arrays()))

    @staticmethod
    def concat(parts: list[_Samples]) -> _Samples:
        cols = list(zip(*(p._arrays() for p in parts), strict=True))
        return _Samples(*(None if c[0] is None else np.concatenate(c) for c in cols))

    def _arrays(self) -> tuple[np.ndarray | None, ...]:
        return (self.t, self.acc, self.gyr, self.mag, self.quat, self.extra)


class _Topic:
    """One channel: its record dtype and which messages of a block of samples it writes."""

    def __init__(self, channel_id: int, dtype: np.dtype) -> None:
        self.channel_id = channel_id
        self.dtype = dtype
        self.seq = 0  # messages written so far (the next message's sequence number)

    def messages(self, s: _Samples) -> tuple[np.ndarray, Any]:
        """(log times, fill(records)) of this channel's messages among the samples ``s``."""
        raise NotImplementedError

    def finish(self) -> None:
        """Called once after the last block (raises when messages were left unwritten)."""


class _ImuRaw(_Topic):
    def messages(self, s: _Samples) -> tuple[np.ndarray, Any]:
        def fill(r: np.ndarray) -> None:
            r["orientation_covariance"][:, 0] = -1.0
            r["angular_velocity"] = s.gyr
            r["linear_acceleration"] = s.acc

        return s.t, fill


class _Mag(_Topic):
    def __init__(self, channel_id: int, dtype: np.dtype, convert: Any) -> None:
        super().__init__(channel_id, dtype)
        self.convert = convert

    def messages(self, s: _Samples) -> tuple[np.ndarray, Any]:
        mag: np.ndarray = s.mag  # type: ignore[assignment]  (a _Mag topic exists only with_mag)
        rows = np.flatnonzero(~np.isnan(mag).all(axis=1))
        sel: Any = slice(None) if len(rows) == len(s) else rows

        def fill(r: np.ndarray) -> None:
            r["magnetic_field"] = self.convert(mag[sel])

        return s.t[sel], fill


class _Truth(_Topic):
    def messages(self, s: _Samples) -> tuple[np.ndarray, Any]:
        def fill(r: np.ndarray) -> None:
            r["quaternion"] = wxyz_to_xyzw(s.quat)

        return s.t, fill


class _Extra(_Topic):
    def messages(self, s: _Samples) -> tuple[np.ndarray, Any]:
        def fill(r: np.ndarray) -> None:
            if s.extra is not None and s.extra.shape[1]:
                r["values"] = s.extra

        return s.t, fill


class _OrientationTopic(_Topic):
    """``/orientation/<filter>`` (``state=False``) or its ``/state``: a whole-recording estimate whose
    messages are written with the blocks holding their times (which must be sample times)."""

    def __init__(self, channel_id: int, dtype: np.dtype, o: _OrientationArrays, state: bool) -> None:
        super().__init__(channel_id, dtype)
        self.o = o
        self.state = state
        self.next = 0  # index of the next estimate to write

    def messages(self, s: _Samples) -> tuple[np.ndarray, Any]:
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
        gyr = s.gyr[pos]
        if o.rate_bias is not None:
            gyr = gyr - (o.rate_bias if o.rate_bias.ndim == 1 else o.rate_bias[idx])
        acc = s.acc[pos]

        def fill_imu(r: np.ndarray) -> None:
            r["orientation"] = o.q_xyzw[idx]
            if o.cov is None:
                r["orientation_covariance"][:, 0] = -1.0
            else:
                r["orientation_covariance"] = o.cov[idx]
            r["angular_velocity"] = gyr
            r["linear_acceleration"] = acc

        return o.t[idx], fill_imu

    def finish(self) -> None:
        if self.next != len(self.o.t):
            raise McapFormatError(
                f"Orientation of filter {self.o.name!r} has times that are not sample times",
                where=self.o.where,
            )


@dataclass
class _OrientationArrays:
    """An Orientation checked and laid out for its two topics."""

    name: str
    where: str
    t: np.ndarray
    q_xyzw: np.ndarray
    eul: np.ndarray
    cov: np.ndarray | None
    sigma: np.ndarray | None
    bias: np.ndarray | None
    rate_bias: np.ndarray | None  # (3,) or (m, 3) subtracted from the rates on /orientation/<filter>
    flags: np.ndarray  # (m,) uint32
    diag: np.ndarray  # (m, K)
    imu_meta: dict[str, str]
    state_meta: dict[str, str]


def _orientation_arrays(o: Orientation, calibration: Calibration | None, where: str) -> _OrientationArrays:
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
        _require_shape(a, shape, f"Orientation.{label} of filter {name!r} has the wrong shape", where)
    if m and (ot[0] < 0 or np.any(np.diff(ot) <= 0)):
        raise McapFormatError(
            f"Orientation.time_ns of filter {name!r} must be ≥ 0 and strictly increasing", where=where
        )
    # rates at the estimate times: the recording's, bias-corrected
    if o.gyro_bias_rad_s is not None:
        rate_bias = np.asarray(o.gyro_bias_rad_s, dtype=np.float64)
    elif calibration is not None:
        rate_bias = np.asarray(calibration.gyro_bias_rad_s, dtype=np.float64)
    else:
        rate_bias = None
    cov = None if o.cov_rad2 is None else np.asarray(o.cov_rad2, dtype=np.float64).reshape(m, 9)
    flag_names = list(o.flags)
    if len(flag_names) > 32:
        raise McapFormatError(
            f"filter {name!r} has more than 32 flags", where=where, found=str(len(flag_names))
        )
    flags = np.zeros(m, dtype=np.uint32)
    for i, fname in enumerate(flag_names):
        f = np.asarray(o.flags[fname], dtype=bool)
        _require_shape(f, (m,), f"flag {fname!r} of filter {name!r} has the wrong shape", where)
        flags |= f.astype(np.uint32) << np.uint32(i)
    diag_spec: list[dict[str, Any]] = []
    diag_cols: list[np.ndarray] = []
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
        diag_cols.append(a.reshape(m, -1).astype(np.float64))
    diag = np.concatenate(diag_cols, axis=1) if diag_cols else np.zeros((m, 0))
    sigma = None if o.sigma_deg is None else np.asarray(o.sigma_deg, dtype=np.float64)
    bias = None if o.gyro_bias_rad_s is None else np.asarray(o.gyro_bias_rad_s, dtype=np.float64)
    return _OrientationArrays(
        name=name,
        where=where,
        t=ot,
        q_xyzw=wxyz_to_xyzw(q),
        eul=eul,
        cov=cov,
        sigma=sigma,
        bias=bias,
        rate_bias=rate_bias,
        flags=flags,
        diag=diag,
        imu_meta={
            "filter": name,
            "earth_frame": "ENU",
            "covariance": "rad^2" if cov is not None else "none",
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
        },
    )


# ------------------------------------------------------------------------------------------------
# SessionWriter
# ------------------------------------------------------------------------------------------------


class SessionWriter:
    """Write a session MCAP block by block (a live recording, or a whole one via :func:`write_session`).

    ::

        with SessionWriter("s.mcap", info, provenance=provenance(argv=sys.argv)) as w:
            for block in blocks:        # Recording of any number of samples
                w.append(block)
                w.flush()               # every sample so far durable (recoverable after a kill)
            w.set_qc(qc)
        # closed: s.mcap complete (summary written), s.mcap.partial gone

    Parameters
    ----------
    path
        Output file (``*.mcap``) or a folder (then ``session.mcap``, or ``fused.mcap`` when a
        calibration or orientations are given). Written as ``<path>.partial`` until closed (see the
        module docstring).
    info
        The ``omotion.session`` metadata (``append`` ignores each block's ``info`` and ``qc``).
    calibration
        ``omotion.calibration`` metadata, the ``calibration.json`` attachment and, when it has a
        magnetometer model, the ``/imu/mag_calibrated`` topic.
    orientations
        Whole-recording estimates, written to ``/orientation/<filter>`` and its ``/state`` with the
        blocks that hold their times; every estimate time must be a sample time.
    provenance
        ``omotion.provenance``, after ``omotion_version`` and ``library`` (see :func:`provenance`).
    overwrite
        Replace an existing output (and a leftover ``.partial``); otherwise
        :class:`~omotion.errors.OutputExistsError`.
    compression
        Chunk compression: ``"zstd"``, ``"lz4"`` or ``""``.
    with_mag
        Blocks carry ``mag`` (N, 3) µT (NaN rows without a sample) on ``/imu/mag``.
    extra_fields
        Extra per-sample columns on ``/imu/extra``: names (float64), a mapping name → numeric dtype,
        or :class:`ExtraColumn` objects; every block must have exactly these ``extra`` keys.
    with_truth
        Blocks carry ``truth`` (``/truth/orientation`` and the ``omotion.truth`` metadata).
    frame_id
        The ROS ``header.frame_id`` of every message.

    Blocks' ``time_ns`` must be strictly increasing within and across blocks
    (:class:`~omotion.errors.McapFormatError` otherwise, nothing of that block written).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        info: SessionInfo,
        *,
        calibration: Calibration | None = None,
        orientations: Sequence[Orientation] = (),
        provenance: Mapping[str, Any] | None = None,
        overwrite: bool = False,
        compression: str = "zstd",
        with_mag: bool = True,
        extra_fields: Sequence[str] | Mapping[str, Any] | Sequence[ExtraColumn] = (),
        with_truth: bool = False,
        frame_id: str = FRAME_ID,
    ) -> None:
        self.path = output_path(path, fused=calibration is not None or bool(orientations))
        self.partial_path = self.path.with_name(self.path.name + PARTIAL_SUFFIX)
        where = str(self.path)
        self._where = where
        self._info = info
        self._calibration = calibration
        self._orientations = [_orientation_arrays(o, calibration, where) for o in orientations]
        prov: dict[str, Any] = {"omotion_version": __version__, "library": LIBRARY}
        prov.update(provenance or {})
        self._provenance = prov
        self._with_mag = bool(with_mag)
        self._columns = _declared_columns(extra_fields)
        self._with_truth = bool(with_truth)
        self._frame_id = frame_id
        self._qc: QCReport | None = None
        self._qc_written = False
        self._truth_written = False
        self._truth_source = ""
        self._truth_params: dict[str, Any] = {}
        self._movement: list[np.ndarray] = []
        self._started = False
        self._closed = False
        self._last_given = False
        self._flushed = False
        self._n = 0
        self._blocks = 0
        self._last_t: int | None = None
        self._pending: list[_Samples] = []
        self._pending_n = 0
        self._topics: list[_Topic] = []
        self._block = 0
        self._free: dict[tuple[int, int], list[np.ndarray]] = {}
        self._offsets: dict[tuple[int, int], np.ndarray] = {}

        if self.path.exists() and not overwrite:
            raise OutputExistsError("output exists (use overwrite to replace it)", where=where)
        if self.partial_path.exists() and not overwrite:
            raise OutputExistsError(
                "an unfinished recording of this output exists (a writer that died?): salvage it with "
                f"`omotion recover {self.partial_path.name} -o {self.path.name}`, or use overwrite",
                where=str(self.partial_path),
            )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        fd = os.open(self.partial_path, flags | getattr(os, "O_BINARY", 0), 0o666)
        self._fh = os.fdopen(fd, "wb", buffering=1 << 20)
        try:
            self._w = McapWriter(self._fh, compression=compression)
        except BaseException:
            self._fh.close()
            self.partial_path.unlink(missing_ok=True)
            raise

    # context manager ------------------------------------------------------------------------------
    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    # public API -----------------------------------------------------------------------------------
    @property
    def samples_written(self) -> int:
        """Samples appended so far."""
        return self._n

    def set_qc(self, qc: QCReport) -> None:
        """The ``omotion.qc`` record (known at the end of a recording; the last call wins)."""
        self._check_open()
        self._qc = qc
        self._qc_written = False

    def append(self, block: Recording, *, last: bool = False) -> None:
        """Append the samples of ``block`` (any number, after every sample appended before).

        Full chunks are written as they fill; the rest waits for the next block, :meth:`flush` or
        :meth:`close`. ``block``'s arrays may be reused by the caller once this returns.
        ``last=True`` says no block follows (the whole-recording metadata then goes before the data,
        see the module docstring); a later ``append`` is an error.
        """
        self._check_open()
        if self._last_given:
            raise McapFormatError("append after the last block", where=self._where)
        where = f"{self._where} block {self._blocks}"
        s = self._samples_of(block, where)
        if len(s) and self._last_t is not None and int(s.t[0]) <= self._last_t:
            raise McapFormatError(
                "sample times must continue strictly increasing across blocks",
                where=f"{where} sample 0",
                expected=f"> {self._last_t}",
                found=str(int(s.t[0])),
            )
        if block.truth is not None and self._with_truth:
            if not self._blocks:
                self._truth_source = block.truth.source
                self._truth_params = dict(block.truth.params)
            self._movement.append(np.array(block.truth.movement, dtype=bool))
        self._blocks += 1
        if last:
            self._last_given = True
        if not self._started:
            self._start(s, complete=last)
        n = len(s)
        if n:
            self._last_t = int(s.t[-1])
            self._n += n
            i = 0
            if self._pending_n:
                i = min(self._block - self._pending_n, n)
                self._pending.append(s.part(0, i).copy())
                self._pending_n += i
                if self._pending_n == self._block or (last and i == n):
                    self._emit_pending()
            while n - i >= self._block:
                self._emit(s.part(i, i + self._block))
                i += self._block
            if i < n:
                if last:
                    self._emit(s.part(i, n))
                else:
                    self._pending.append(s.part(i, n).copy())
                    self._pending_n += n - i
        self._w.drain()  # every chunk of this block written: its arrays are free again

    def flush(self) -> None:
        """Write every appended sample in complete chunks and make the file durable (fsync)."""
        self._check_open()
        if not self._started:
            self._start(None, complete=False)
        self._emit_pending()
        self._w.drain()
        self._sync(first=not self._flushed)
        self._flushed = True

    def close(self) -> None:
        """Write the rest, the late metadata and the summary; fsync; rename to the final name."""
        if self._closed:
            return
        try:
            if not self._started:
                self._start(None, complete=True)
            self._emit_pending()
            for topic in self._topics:
                topic.finish()
            if self._with_truth and not self._truth_written:
                self._write_truth_meta()
            if not self._qc_written:
                qc = self._qc or QCReport(rows_read=self._n, rows_kept=self._n)
                self._w.add_metadata(META_QC, encode_meta(qc.to_dict()))
            self._w.finish()
            self._sync(first=not self._flushed)
            self._fh.close()
            os.replace(self.partial_path, self.path)
            _fsync_dir(self.path.parent)
        except BaseException:
            self.abort()
            raise
        self._closed = True

    def abort(self) -> None:
        """Stop without finishing: the partial file is removed unless :meth:`flush` made some of it
        durable (then it is kept for ``omotion recover``)."""
        if self._closed:
            return
        self._closed = True
        self._w.close()
        try:
            self._fh.close()
        except OSError:
            pass
        if not self._flushed:
            self.partial_path.unlink(missing_ok=True)

    # internals ------------------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise McapFormatError("the session writer is closed", where=self._where)

    def _sync(self, *, first: bool) -> None:
        self._fh.flush()
        os.fsync(self._fh.fileno())
        if first:  # the partial file's name is durable too
            _fsync_dir(self.path.parent)

    def _samples_of(self, block: Recording, where: str) -> _Samples:
        t = _check_times(block.time_ns, where)
        n = len(t)
        acc = np.asarray(block.acc, dtype=np.float64)
        gyr = np.asarray(block.gyr, dtype=np.float64)
        mag = None
        if self._with_mag:
            if block.mag is None:
                raise McapFormatError(
                    "block has no magnetometer samples", where=where, expected="mag (N, 3) µT"
                )
            mag = np.asarray(block.mag, dtype=np.float64)
        elif block.mag is not None:
            raise McapFormatError(
                "block has magnetometer samples but the writer was opened without",
                where=where,
                expected="with_mag=True",
            )
        quat = None
        if self._with_truth:
            if block.truth is None:
                raise McapFormatError("block has no truth", where=where, expected="truth (with_truth=True)")
            quat = np.asarray(block.truth.quat, dtype=np.float64)
            _require_shape(quat, (n, 4), "truth quaternions must match the samples", where)
            mv = np.asarray(block.truth.movement, dtype=bool)
            _require_shape(mv, (n,), "truth movement mask must match the samples", where)
        extra = None
        if self._columns:
            names = [c.name for c in self._columns]
            if set(block.extra) != set(names):
                raise McapFormatError(
                    "block's extra columns differ from the writer's",
                    where=where,
                    expected=str(sorted(names)),
                    found=str(sorted(block.extra)),
                )
            extra = (
                np.stack([c.encode(block.extra[c.name], n, where) for c in self._columns], axis=1)
                if n
                else np.zeros((0, len(self._columns)))
            )
        return _Samples(t, acc, gyr, mag, quat, extra)

    def _start(self, first: _Samples | None, *, complete: bool) -> None:
        """Header, schemas, channels and the metadata known now (before any chunk)."""
        w = self._w
        cal = self._calibration
        frame_len = len(self._frame_id) + 1
        meta = {"frame_id": self._frame_id}
        w.start()
        sid_imu = w.add_schema(IMU_SCHEMA[0], "ros2msg", IMU_SCHEMA[1])
        sid_mag = sid_quat = sid_state = 0
        if self._with_mag or (cal is not None and cal.mag is not None):
            sid_mag = w.add_schema(MAG_SCHEMA[0], "ros2msg", MAG_SCHEMA[1])
        if self._with_truth:
            sid_quat = w.add_schema(QUAT_STAMPED_SCHEMA[0], "ros2msg", QUAT_STAMPED_SCHEMA[1])
        if self._orientations:
            sid_state = w.add_schema(STATE_SCHEMA[0], "ros2msg", STATE_SCHEMA[1])

        imu_dtype = record_dtype(BODY["imu"], frame_len)
        mag_dtype = record_dtype(BODY["mag"], frame_len)
        cid = w.add_channel(TOPIC_IMU, sid_imu, {**meta, "units": "m/s^2, rad/s"})
        topics: list[_Topic] = [_ImuRaw(cid, imu_dtype)]
        if self._with_mag:
            # the raw field and (with a magnetometer model) the calibrated one: same samples, µT → T
            cid = w.add_channel(TOPIC_MAG, sid_mag, {**meta, "units": "T"})
            topics.append(_Mag(cid, mag_dtype, lambda v: v * UT_TO_T))
            if cal is not None and cal.mag is not None:
                apply = cal.mag.apply
                cid = w.add_channel(
                    TOPIC_MAG_CAL, sid_mag, {**meta, "units": "T", "model": "M = fitting · (m − offset)"}
                )
                topics.append(_Mag(cid, mag_dtype, lambda v, apply=apply: apply(v) * UT_TO_T))
        if self._with_truth:
            cid = w.add_channel(
                TOPIC_TRUTH,
                sid_quat,
                {**meta, "source": self._truth_source, "order": "x, y, z, w; sensor -> ENU"},
            )
            topics.append(_Truth(cid, record_dtype(BODY["quat"], frame_len)))
        if self._columns:
            name, text = extra_schema([c.field for c in self._columns])
            sid_extra = w.add_schema(name, "ros2msg", text)
            columns = dumps([c.meta() for c in self._columns])
            cid = w.add_channel(TOPIC_EXTRA, sid_extra, {**meta, "columns": columns})
            topics.append(_Extra(cid, record_dtype(extra_body(len(self._columns)), frame_len)))
        for o in self._orientations:
            topic = ORIENTATION_PREFIX + o.name
            cid = w.add_channel(topic, sid_imu, {**meta, **o.imu_meta})
            topics.append(_OrientationTopic(cid, imu_dtype, o, state=False))
            cid = w.add_channel(topic + STATE_SUFFIX, sid_state, {**meta, **o.state_meta})
            topics.append(
                _OrientationTopic(cid, record_dtype(state_body(o.diag.shape[1]), frame_len), o, state=True)
            )
        self._topics = topics

        # metadata and attachment before the data, so a cut file keeps them
        w.add_metadata(META_SESSION, encode_meta(self._info.to_dict()))
        if self._qc is not None:
            w.add_metadata(META_QC, encode_meta(self._qc.to_dict()))
            self._qc_written = True
        if self._with_truth and complete:
            self._write_truth_meta()
        if cal is not None:
            w.add_metadata(META_CALIBRATION, encode_meta(cal.to_dict()))
            w.add_attachment(
                CALIBRATION_ATTACHMENT,
                "application/json",
                cal.to_json().encode(),
                log_time=int(first.t[0]) if first is not None and len(first) else 0,
            )
        w.add_metadata(META_PROVENANCE, encode_meta(self._provenance))
        biggest = max(t.dtype.itemsize for t in topics)
        self._block = int(np.clip(CHUNK_TARGET_BYTES // biggest, 64, 1 << 16))
        self._started = True

    def _write_truth_meta(self) -> None:
        movement = np.concatenate(self._movement) if self._movement else np.zeros(0, dtype=bool)
        self._w.add_metadata(
            META_TRUTH,
            encode_meta(
                {
                    "source": self._truth_source,
                    "params": self._truth_params,
                    "n_samples": len(movement),
                    "movement_intervals": mask_to_intervals(movement),
                }
            ),
        )
        self._truth_written = True

    def _emit_pending(self) -> None:
        if self._pending:
            s = self._pending[0] if len(self._pending) == 1 else _Samples.concat(self._pending)
            self._pending, self._pending_n = [], 0
            self._emit(s)

    def _emit(self, s: _Samples) -> None:
        """One chunk per channel for the samples ``s`` (at most one block), in channel order."""
        for topic in self._topics:
            times, fill = topic.messages(s)
            k = len(times)
            if not k:
                continue
            key = (topic.channel_id, k)
            spare = self._free.get(key)
            r = spare.pop() if spare else template_records(k, topic.dtype, topic.channel_id, self._frame_id)
            offsets = self._offsets.get((topic.dtype.itemsize, k))
            if offsets is None:
                offsets = np.arange(k, dtype=np.uint64) * np.uint64(topic.dtype.itemsize)
                self._offsets[(topic.dtype.itemsize, k)] = offsets
            seq0, topic.seq = topic.seq, topic.seq + k

            def prepare(r: np.ndarray = r, times: Any = times, seq0: int = seq0, fill: Any = fill) -> None:
                set_times(r, times, seq0)
                fill(r)

            self._w.add_chunk(
                r.data,
                {topic.channel_id: (times, offsets)},
                on_done=lambda r=r, key=key: self._free.setdefault(key, []).append(r),
                prepare=prepare,
            )


def _fsync_dir(folder: Path) -> None:
    """Make a rename or a new name in ``folder`` durable (no-op where folders cannot be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# ------------------------------------------------------------------------------------------------
# write_session
# ------------------------------------------------------------------------------------------------


def write_session(
    recording: Recording,
    path: str | os.PathLike[str],
    *,
    calibration: Calibration | None = None,
    orientations: Sequence[Orientation] = (),
    provenance: Mapping[str, Any] | None = None,
    overwrite: bool = False,
    compression: str = "zstd",
) -> Path:
    """Write a recording (and optionally its calibration and orientation estimates) as MCAP.

    One :class:`SessionWriter` with one ``append(recording, last=True)``.

    Parameters
    ----------
    recording
        The session. ``time_ns`` (N,) int64 UTC epoch ns, strictly increasing; ``acc`` (N, 3) m/s²;
        ``gyr`` (N, 3) rad/s; ``mag`` (N, 3) µT with NaN rows where the magnetometer had no sample.
    path
        Output file (``*.mcap``) or a folder, in which ``session.mcap`` is written (``fused.mcap``
        when a calibration or orientations are given).
    calibration
        Written as ``omotion.calibration`` metadata, the ``calibration.json`` attachment and, when it
        has a magnetometer model, the ``/imu/mag_calibrated`` topic.
    orientations
        Each written to ``/orientation/<filter>`` (sensor_msgs/Imu) and
        ``/orientation/<filter>/state`` (omotion_msgs/OrientationState); N estimates each.
    provenance
        ``omotion.provenance`` after ``omotion_version`` and ``library``; commands pass
        :func:`provenance` (command line, config hashes, their own fields).
    overwrite
        Replace an existing output; otherwise :class:`~omotion.errors.OutputExistsError`.

    Returns
    -------
    Path
        The file written. It is written as ``<name>.partial`` and renamed when complete, so a
        reader never sees a half-written file under the final name.
    """
    fused = calibration is not None or bool(orientations)
    where = str(output_path(path, fused=fused))
    t = _check_times(recording.time_ns, where)
    columns = extra_columns(recording.extra, len(t), where) if recording.extra else []
    with SessionWriter(
        path,
        recording.info,
        calibration=calibration,
        orientations=orientations,
        provenance=provenance,
        overwrite=overwrite,
        compression=compression,
        with_mag=recording.mag is not None,
        extra_fields=columns,
        with_truth=recording.truth is not None,
    ) as w:
        w.set_qc(recording.qc)
        w.append(recording, last=True)
    return w.path
