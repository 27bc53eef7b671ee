"""The MCAP layer (DESIGN §5): the only code in omotion that knows topics, schemas and encodings.

``write_session`` writes a :class:`~omotion.records.Recording` (and, for ``fused.mcap``, a
:class:`~omotion.records.Calibration` and :class:`~omotion.records.Orientation` records) as an MCAP
file with the ``ros2`` profile and CDR-encoded messages; ``read_session`` / ``read_fused`` read it
back; ``read_metadata`` returns the ``omotion.*`` metadata records.

Layout written
--------------
* Header (profile ``ros2``, library ``omotion/<version>``), then every Schema and Channel record, the
  metadata records and the ``calibration.json`` attachment, all *before* the message data, so a file
  cut short keeps its session information (see :func:`omotion.ingest.mcap_tools.recover`).
* Messages in zstd chunks that each hold the messages of **one channel only**, interleaved in time
  blocks (chunk of ``/imu/data_raw`` for samples 0..B, chunk of ``/imu/mag`` for the same samples,
  ...). Message indexes after each chunk, then DataEnd with the data-section CRC, the summary
  (schemas, channels, statistics, chunk/attachment/metadata indexes, summary offsets) and the footer.
* ``log_time`` = ``publish_time`` = the sample time (UTC epoch ns of the recording's clock); the
  message ``header.stamp`` carries the same instant; ``sequence`` is the message's index in its
  channel (mod 2³²). Nothing in the file comes from the wall clock: the same recording gives the
  same bytes.
* Chunks of different channels overlap in time (valid MCAP: indexed readers merge them by their
  chunk index; ``mcap doctor`` notes it as a warning). Chunks are filled, compressed and
  checksummed on worker threads (``$OMOTION_MCAP_THREADS``, default min(4, CPUs)) and written in a
  fixed order; chunk buffers are reused (writing and reading), so no fresh memory is touched per
  chunk. The bytes written do not depend on the thread count.

CDR with numpy
--------------
Every message of a channel has the same payload size (fixed ``frame_id`` ``"imu"``, fixed-length
arrays, one fixed-length ``float64[]`` per channel), so a channel's messages are encoded as one
structured numpy array whose dtype spells out the MCAP Message record header followed by the CDR
payload (4-byte encapsulation header ``00 01 00 00``, little endian; alignment counted from the end
of the encapsulation header). Reading decodes a decompressed chunk as a strided numpy view of such
records (the fast path); files not laid out that way (a chunk with several channels or unequal
message sizes, no chunk index) are read through the plain ``mcap`` reader, message by message.

Units on the topics are those the ROS types mandate: m/s², rad/s, **tesla** for the magnetic field
(converted from/to µT here). Because 1e-6 is not a power of two, a magnetometer value read back can
differ from the written µT value by one unit in the last place; times, acceleration, angular rate,
quaternions and every other value round-trip bit for bit.
"""

from __future__ import annotations

import dataclasses
import json
import os
import struct
import sys
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from .. import __version__
from .._io import atomic_write
from ..config import config_hashes
from ..conventions import NS_PER_S, UT_TO_T, wxyz_to_xyzw, xyzw_to_wxyz
from ..errors import McapFormatError, OutputExistsError
from ..records import Calibration, Orientation, QCFinding, QCReport, Recording, SessionInfo, Truth

__all__ = [
    "FusedSession",
    "write_session",
    "read_session",
    "read_fused",
    "read_metadata",
    "TOPIC_IMU",
    "TOPIC_MAG",
    "TOPIC_MAG_CAL",
    "TOPIC_TRUTH",
    "TOPIC_EXTRA",
    "ORIENTATION_PREFIX",
]

# ------------------------------------------------------------------------------------------------
# Topics, schemas
# ------------------------------------------------------------------------------------------------

PROFILE = "ros2"
LIBRARY = f"omotion/{__version__}"
MAGIC = b"\x89MCAP0\r\n"
FRAME_ID = "imu"

TOPIC_IMU = "/imu/data_raw"
TOPIC_MAG = "/imu/mag"
TOPIC_MAG_CAL = "/imu/mag_calibrated"
TOPIC_TRUTH = "/truth/orientation"
TOPIC_EXTRA = "/imu/extra"
ORIENTATION_PREFIX = "/orientation/"
STATE_SUFFIX = "/state"

META_SESSION = "omotion.session"
META_QC = "omotion.qc"
META_CALIBRATION = "omotion.calibration"
META_PROVENANCE = "omotion.provenance"
META_TRUTH = "omotion.truth"
CALIBRATION_ATTACHMENT = "calibration.json"

_SEP = "=" * 80
_DEP_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_DEP_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
_DEP_QUAT = "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
_DEP_VEC3 = "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"


def _schema_text(main: str, deps: Sequence[str]) -> bytes:
    parts = [main]
    for d in deps:
        parts.append(f"{_SEP}\n{d}")
    return "\n".join(parts).encode()


IMU_SCHEMA = (
    "sensor_msgs/msg/Imu",
    _schema_text(
        "std_msgs/Header header\n"
        "geometry_msgs/Quaternion orientation\n"
        "float64[9] orientation_covariance\n"
        "geometry_msgs/Vector3 angular_velocity\n"
        "float64[9] angular_velocity_covariance\n"
        "geometry_msgs/Vector3 linear_acceleration\n"
        "float64[9] linear_acceleration_covariance\n",
        [_DEP_HEADER, _DEP_TIME, _DEP_QUAT, _DEP_VEC3],
    ),
)
MAG_SCHEMA = (
    "sensor_msgs/msg/MagneticField",
    _schema_text(
        "std_msgs/Header header\n"
        "geometry_msgs/Vector3 magnetic_field\n"
        "float64[9] magnetic_field_covariance\n",
        [_DEP_HEADER, _DEP_TIME, _DEP_VEC3],
    ),
)
QUAT_STAMPED_SCHEMA = (
    "geometry_msgs/msg/QuaternionStamped",
    _schema_text(
        "std_msgs/Header header\ngeometry_msgs/Quaternion quaternion\n", [_DEP_HEADER, _DEP_TIME, _DEP_QUAT]
    ),
)
STATE_SCHEMA = (
    "omotion_msgs/msg/OrientationState",
    _schema_text(
        "# The rest of an omotion Orientation record (DESIGN §7) beside /orientation/<filter>.\n"
        "# Angles intrinsic z-y'-x'' (yaw about up, pitch, roll), degrees; NaN where not available.\n"
        "std_msgs/Header header\n"
        "float64 roll_deg\n"
        "float64 pitch_deg\n"
        "float64 yaw_deg\n"
        "float64 roll_sigma_deg\n"
        "float64 pitch_sigma_deg\n"
        "float64 yaw_sigma_deg\n"
        "geometry_msgs/Vector3 gyro_bias  # rad/s, sensor frame\n"
        "uint32 flags  # bit i set: flag i of the channel metadata 'flag_names' is true\n"
        "float64[] diagnostics  # per-sample filter diagnostics, layout in channel metadata 'diagnostics'\n",
        [_DEP_HEADER, _DEP_TIME, _DEP_VEC3],
    ),
)
EXTRA_SCHEMA_NAME = "omotion_msgs/msg/ImuExtra"


def _extra_schema(fields: Sequence[str]) -> tuple[str, bytes]:
    body = "# Extra per-sample columns of the raw export; types and names in the channel metadata.\n"
    body += "std_msgs/Header header\n" + "".join(f"float64 {f}\n" for f in fields)
    return EXTRA_SCHEMA_NAME, _schema_text(body, [_DEP_HEADER, _DEP_TIME])


# ------------------------------------------------------------------------------------------------
# CDR payload layouts as numpy dtypes
# ------------------------------------------------------------------------------------------------

_REC_HEADER = 31  # MCAP Message record: opcode u8, length u64, channel u16, sequence u32, log u64, pub u64
_ENCAP_LE = np.array([0, 1, 0, 0], dtype=np.uint8)

# body layouts: name -> (offset in body, numpy format), body offset 0 is 8-aligned in the CDR stream
_BODY = {
    "imu": (
        {
            "orientation": (0, ("<f8", (4,))),
            "orientation_covariance": (32, ("<f8", (9,))),
            "angular_velocity": (104, ("<f8", (3,))),
            "angular_velocity_covariance": (128, ("<f8", (9,))),
            "linear_acceleration": (200, ("<f8", (3,))),
            "linear_acceleration_covariance": (224, ("<f8", (9,))),
        },
        296,
    ),
    "mag": ({"magnetic_field": (0, ("<f8", (3,))), "magnetic_field_covariance": (24, ("<f8", (9,)))}, 96),
    "quat": ({"quaternion": (0, ("<f8", (4,)))}, 32),
}


def _state_body(n_diag: int) -> tuple[dict[str, tuple[int, Any]], int]:
    f: dict[str, tuple[int, Any]] = {
        "euler_deg": (0, ("<f8", (3,))),
        "sigma_deg": (24, ("<f8", (3,))),
        "gyro_bias": (48, ("<f8", (3,))),
        "flags": (72, "<u4"),
        "diag_len": (76, "<u4"),
    }
    if n_diag:
        f["diagnostics"] = (80, ("<f8", (n_diag,)))
    return f, 80 + 8 * n_diag


def _extra_body(n_fields: int) -> tuple[dict[str, tuple[int, Any]], int]:
    return ({"values": (0, ("<f8", (n_fields,)))} if n_fields else {}), 8 * n_fields


def _align8(n: int) -> int:
    return (n + 7) & ~7


def _record_dtype(body: tuple[dict[str, tuple[int, Any]], int], frame_len: int) -> np.dtype:
    """dtype of one MCAP Message record with a CDR payload of ``body`` and a frame_id of ``frame_len``
    bytes (including its NUL)."""
    fields, body_size = body
    body_start = 4 + _align8(12 + frame_len)  # encapsulation + (stamp, frame_id length, frame_id, pad)
    names = ["op", "len", "ch", "seq", "log", "pub", "encap", "sec", "nsec", "frame_len"]
    formats: list[Any] = ["u1", "<u8", "<u2", "<u4", "<u8", "<u8", ("u1", (4,)), "<i4", "<u4", "<u4"]
    offsets = [0, 1, 9, 11, 15, 23, 31, 35, 39, 43]
    if frame_len:
        names.append("frame")
        formats.append(f"S{frame_len}")
        offsets.append(47)
    for name, (off, fmt) in fields.items():
        names.append(name)
        formats.append(fmt)
        offsets.append(_REC_HEADER + body_start + off)
    return np.dtype(
        {
            "names": names,
            "formats": formats,
            "offsets": offsets,
            "itemsize": _REC_HEADER + body_start + body_size,
        }
    )


def _body_of(kind: str, channel_meta: dict[str, str]) -> tuple[dict[str, tuple[int, Any]], int]:
    if kind == "state":
        return _state_body(int(channel_meta.get("diagnostics_width", "0")))
    if kind == "extra":
        return _extra_body(len(json.loads(channel_meta.get("columns", "[]"))))
    return _BODY[kind]


def _kind_of_schema(name: str) -> str | None:
    return {
        IMU_SCHEMA[0]: "imu",
        MAG_SCHEMA[0]: "mag",
        QUAT_STAMPED_SCHEMA[0]: "quat",
        STATE_SCHEMA[0]: "state",
        EXTRA_SCHEMA_NAME: "extra",
    }.get(name)


def _record_template(dtype: np.dtype, channel_id: int) -> bytes:
    """The bytes of one record of ``dtype`` with its constant parts set (MCAP opcode, length and
    channel; CDR encapsulation and frame_id ``imu``) and every other byte zero."""
    one = np.zeros(1, dtype=dtype)
    one["op"] = 0x05
    one["len"] = dtype.itemsize - 9
    one["ch"] = channel_id
    one["encap"] = _ENCAP_LE
    one["frame_len"] = len(FRAME_ID) + 1
    one["frame"] = FRAME_ID.encode()
    return one.tobytes()


def _set_times(rec: np.ndarray, time_ns: np.ndarray, seq0: int) -> None:
    """Fill the per-message header fields (sequence, log/publish time, header stamp) of ``rec``."""
    n = len(rec)
    rec["seq"] = (np.arange(seq0, seq0 + n, dtype=np.int64) & 0xFFFFFFFF).astype(np.uint32)
    t = np.asarray(time_ns, dtype=np.int64)
    rec["log"] = t
    rec["pub"] = t
    sec, nsec = np.divmod(t, NS_PER_S)
    rec["sec"] = sec
    rec["nsec"] = nsec


def _template_records(n: int, dtype: np.dtype, channel_id: int) -> np.ndarray:
    """``n`` writable records of ``dtype`` holding the template's constant bytes (times and payload
    zero), built by repeating one template record (a memcpy), not field by field."""
    return np.frombuffer(bytearray(_record_template(dtype, channel_id)) * n, dtype=dtype)


def _new_records(n: int, dtype: np.dtype, channel_id: int, time_ns: np.ndarray, seq0: int) -> np.ndarray:
    """Zeroed records with the MCAP message header and CDR header filled (frame_id ``imu``)."""
    rec = _template_records(n, dtype, channel_id)
    _set_times(rec, time_ns, seq0)
    return rec


# ------------------------------------------------------------------------------------------------
# Low-level MCAP writer (records built with numpy; small records via mcap.records)
# ------------------------------------------------------------------------------------------------


#: zstd level of the chunks. A fast (negative) level: on these records (mostly constant covariance
#: and header bytes) -3 compresses ~1.7x and decompresses ~1.3x faster than the default 3 for files
#: within 1 % of the size (benchmarks/bench_ingest.py). Any zstd decoder reads every level.
ZSTD_LEVEL = -3


def _threads() -> int:
    """Worker threads for chunk (de)compression: ``$OMOTION_MCAP_THREADS`` or min(4, CPUs)."""
    env = os.environ.get("OMOTION_MCAP_THREADS")
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            raise McapFormatError("OMOTION_MCAP_THREADS must be an integer", found=repr(env)) from None
    return max(1, min(4, os.cpu_count() or 1))


class _McapWriter:
    """Writes an MCAP file with the layout described in the module docstring.

    Messages are given as whole chunks (``add_chunk``): the uncompressed chunk records and, per
    channel, the (log_time, offset) of each message in it.
    """

    def __init__(
        self,
        stream: BinaryIO,
        *,
        compression: str = "zstd",
        zstd_level: int | None = None,
        threads: int | None = None,
    ) -> None:
        import threading
        from collections import deque

        from mcap.data_stream import RecordBuilder

        if compression not in ("zstd", "", "lz4"):
            raise McapFormatError(
                "unknown chunk compression", expected="'zstd', 'lz4' or ''", found=repr(compression)
            )
        self._f = stream
        self._rb = RecordBuilder
        self._pos = 0
        self._crc = 0
        self._compression = compression
        self._zstd_level = ZSTD_LEVEL if zstd_level is None else zstd_level
        self._local = threading.local()
        self._threads = _threads() if threads is None else max(1, threads)
        self._pool = None
        if self._threads > 1:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(self._threads, thread_name_prefix="omotion-mcap")
        self._pending: deque = deque()
        self.schemas: dict[int, Any] = {}
        self.channels: dict[int, Any] = {}
        self.chunk_indexes: list[Any] = []
        self.attachment_indexes: list[Any] = []
        self.metadata_indexes: list[Any] = []
        self.channel_counts: dict[int, int] = {}
        self.message_count = 0
        self.t_start: int | None = None
        self.t_end = 0

    # raw output -----------------------------------------------------------------------------------
    def _write(self, data: bytes | memoryview) -> None:
        self._f.write(data)
        self._crc = zlib.crc32(data, self._crc)
        self._pos += len(data)

    def _write_record(self, record: Any) -> int:
        rb = self._rb()
        record.write(rb)
        data = rb.end()
        start = self._pos
        self._write(data)
        return start

    # records --------------------------------------------------------------------------------------
    def start(self, profile: str = PROFILE, library: str = LIBRARY) -> None:
        from mcap.records import Header

        self._write(MAGIC)
        self._write_record(Header(profile=profile, library=library))

    def add_schema(self, name: str, encoding: str, data: bytes, schema_id: int | None = None) -> int:
        from mcap.records import Schema

        sid = schema_id if schema_id is not None else len(self.schemas) + 1
        s = Schema(id=sid, name=name, encoding=encoding, data=data)
        self.schemas[sid] = s
        self._write_record(s)
        return sid

    def add_channel(
        self,
        topic: str,
        schema_id: int,
        metadata: dict[str, str] | None = None,
        message_encoding: str = "cdr",
        channel_id: int | None = None,
    ) -> int:
        from mcap.records import Channel

        cid = channel_id if channel_id is not None else len(self.channels) + 1
        c = Channel(
            id=cid,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata or {}),
        )
        self.channels[cid] = c
        self.channel_counts.setdefault(cid, 0)
        self._write_record(c)
        return cid

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        from mcap.records import Metadata, MetadataIndex

        rb = self._rb()
        Metadata(name=name, metadata=data).write(rb)
        raw = rb.end()
        self.metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(raw), name=name))
        self._write(raw)

    def add_attachment(
        self, name: str, media_type: str, data: bytes, log_time: int, create_time: int = 0
    ) -> None:
        from mcap.records import Attachment, AttachmentIndex

        rb = self._rb()
        Attachment(
            create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data
        ).write(rb)
        raw = rb.end()
        self.attachment_indexes.append(
            AttachmentIndex(
                offset=self._pos,
                length=len(raw),
                log_time=log_time,
                create_time=create_time,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )
        self._write(raw)

    def add_chunk(
        self,
        records: bytes | memoryview,
        index: dict[int, tuple[np.ndarray, np.ndarray]],
        on_done: Any = None,
        prepare: Any = None,
    ) -> None:
        """Write one chunk of Message records and its message indexes.

        ``index``: channel id → (log_time (n,) uint64, offset (n,) uint64 of each message in ``records``).
        Compression and CRC run on worker threads (zstd and zlib release the GIL); chunks are
        written in the order given, so the output does not depend on the thread count.
        ``on_done``: called with no argument once ``records`` has been compressed and written
        (the caller may then reuse its buffer). ``prepare``: called with no argument on the worker
        thread just before compression (it may fill ``records`` in place; the index must not depend
        on it).
        """
        index = {cid: v for cid, v in index.items() if len(v[0])}
        if not index:
            if on_done is not None:
                on_done()
            return
        raw = memoryview(records).cast("B")
        if self._pool is None:
            self._emit(self._pack(raw, prepare), index, len(raw))
            if on_done is not None:
                on_done()
            return
        fut = self._pool.submit(self._pack, raw, prepare)
        self._pending.append((fut, index, len(raw), records, on_done))
        while len(self._pending) > 2 * self._threads:
            self._drain_one()

    def close(self) -> None:
        """Stop the worker threads (idempotent; ``finish`` calls it)."""
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None
        self._pending.clear()

    def _pack(self, raw: memoryview, prepare: Any = None) -> tuple[bytes, int]:
        """(compressed records, crc32 of the uncompressed records), after ``prepare()``."""
        if prepare is not None:
            prepare()
        if self._compression == "zstd":
            import zstandard

            comp = getattr(self._local, "zstd", None)
            if comp is None:
                comp = self._local.zstd = zstandard.ZstdCompressor(level=self._zstd_level)
            data = comp.compress(raw)
        elif self._compression == "lz4":
            import lz4.frame

            data = lz4.frame.compress(raw)
        else:
            data = bytes(raw)
        return data, zlib.crc32(raw)

    def _drain_one(self) -> None:
        fut, index, usize, _keep, on_done = self._pending.popleft()
        self._emit(fut.result(), index, usize)
        if on_done is not None:
            on_done()

    def _emit(
        self, packed: tuple[bytes, int], index: dict[int, tuple[np.ndarray, np.ndarray]], usize: int
    ) -> None:
        from mcap.records import ChunkIndex

        data, crc = packed
        t_min = min(int(t.min()) for t, _ in index.values())
        t_max = max(int(t.max()) for t, _ in index.values())
        comp = self._compression.encode()
        head = struct.pack(
            "<BQQQQI", 0x06, 8 + 8 + 8 + 4 + 4 + len(comp) + 8 + len(data), t_min, t_max, usize, crc
        )
        head += struct.pack("<I", len(comp)) + comp + struct.pack("<Q", len(data))
        chunk_start = self._pos
        self._write(head)
        self._write(data)
        chunk_length = self._pos - chunk_start
        mi_start = self._pos
        offsets: dict[int, int] = {}
        for cid, (t, off) in index.items():
            pairs = np.empty((len(t), 2), dtype="<u8")
            pairs[:, 0] = t
            pairs[:, 1] = off
            body = pairs.tobytes()
            offsets[cid] = self._pos
            self._write(struct.pack("<BQHI", 0x07, 2 + 4 + len(body), cid, len(body)) + body)
            n = len(t)
            self.channel_counts[cid] = self.channel_counts.get(cid, 0) + n
            self.message_count += n
        self.chunk_indexes.append(
            ChunkIndex(
                message_start_time=t_min,
                message_end_time=t_max,
                chunk_start_offset=chunk_start,
                chunk_length=chunk_length,
                message_index_offsets=offsets,
                message_index_length=self._pos - mi_start,
                compression=self._compression,
                compressed_size=len(data),
                uncompressed_size=usize,
            )
        )
        self.t_start = t_min if self.t_start is None else min(self.t_start, t_min)
        self.t_end = max(self.t_end, t_max)

    def finish(self) -> None:
        from mcap.records import DataEnd, Footer, Statistics, SummaryOffset

        while self._pending:
            self._drain_one()
        self.close()

        self._write_record(DataEnd(data_section_crc=self._crc))
        summary_start = self._pos
        rb = self._rb()
        groups: list[tuple[int, int, int]] = []

        def group(opcode: int, records: Iterable[Any]) -> None:
            start = rb.count
            for r in records:
                r.write(rb)
            if rb.count > start:
                groups.append((opcode, summary_start + start, rb.count - start))

        group(0x03, self.schemas.values())
        group(0x04, self.channels.values())
        stats = Statistics(
            message_count=self.message_count,
            schema_count=len(self.schemas),
            channel_count=len(self.channels),
            attachment_count=len(self.attachment_indexes),
            metadata_count=len(self.metadata_indexes),
            chunk_count=len(self.chunk_indexes),
            message_start_time=self.t_start or 0,
            message_end_time=self.t_end,
            channel_message_counts=dict(self.channel_counts),
        )
        group(0x0B, [stats])
        group(0x08, self.chunk_indexes)
        group(0x0A, self.attachment_indexes)
        group(0x0D, self.metadata_indexes)
        summary_offset_start = summary_start + rb.count
        for op, start, length in groups:
            SummaryOffset(group_opcode=op, group_start=start, group_length=length).write(rb)
        summary = rb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", 0x02, 20, summary_start, summary_offset_start), crc)
        self._write(summary)
        self._write_record(
            Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc)
        )
        self._write(MAGIC)


# ------------------------------------------------------------------------------------------------
# Metadata values: JSON strings
# ------------------------------------------------------------------------------------------------


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, tuple | set | frozenset):
        return list(o)
    return str(o)


def _dumps(v: Any) -> str:
    return json.dumps(v, ensure_ascii=False, default=_json_default, allow_nan=True)


def _encode_meta(d: dict[str, Any]) -> dict[str, str]:
    return {str(k): _dumps(v) for k, v in d.items()}


def _decode_meta(d: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out


def _mask_to_intervals(mask: np.ndarray) -> list[list[int]]:
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return [[int(a), int(b)] for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _intervals_to_mask(intervals: Iterable[Sequence[int]], n: int) -> np.ndarray:
    mask = np.zeros(n, dtype=bool)
    for a, b in intervals:
        mask[int(a) : int(b)] = True
    return mask


# ------------------------------------------------------------------------------------------------
# write_session
# ------------------------------------------------------------------------------------------------

#: Uncompressed bytes aimed at per chunk (the largest channel of a time block).
CHUNK_TARGET_BYTES = 1 << 20


@dataclass
class _Stream:
    """One channel to write: its records dtype and how to fill a block of rows."""

    channel_id: int
    dtype: np.dtype
    rows: np.ndarray  # (M,) sample indices of the messages of this channel, increasing
    time_ns: np.ndarray  # (M,)
    fill: Any  # callable(records, row_indices) filling the payload fields (thread-safe: reads only)

    def __post_init__(self) -> None:
        r = self.rows
        #: rows are consecutive sample indices (then a block's rows are passed as a slice)
        self.contiguous = bool(len(r) == 0 or (int(r[-1]) - int(r[0]) == len(r) - 1))


def _check_recording(rec: Recording, where: str) -> np.ndarray:
    t = np.asarray(rec.time_ns)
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


def _rows_with_sample(a: np.ndarray) -> np.ndarray:
    return np.flatnonzero(~np.isnan(a).all(axis=1))


def _require_shape(a: np.ndarray, shape: tuple[int, ...], message: str, where: str) -> None:
    """Raise :class:`McapFormatError` (``message``, the expected and the found shape) unless
    ``a.shape == shape``."""
    if a.shape != shape:
        raise McapFormatError(message, where=where, expected=str(shape), found=str(a.shape))


def _encode_extra(
    extra: dict[str, np.ndarray], n: int, where: str
) -> tuple[list[str], list[dict], np.ndarray]:
    """Extra columns as (field names, per-column metadata, (N, K) float64 values)."""
    import re

    fields: list[str] = []
    meta: list[dict] = []
    cols: list[np.ndarray] = []
    used: set[str] = set()
    for name, values in extra.items():
        a = np.asarray(values)
        _require_shape(a, (n,), f"extra column {name!r} has the wrong shape", where)
        base = re.sub(r"[^a-z0-9_]", "_", name.lower())
        if not base or not base[0].isalpha():
            base = "x_" + base
        base = base.rstrip("_") or "x"
        fname, k = base, 1
        while fname in used:
            k += 1
            fname = f"{base}_{k}"
        used.add(fname)
        entry: dict[str, Any] = {"name": name, "field": fname, "dtype": a.dtype.str}
        if a.dtype.kind in "fiub":
            if a.dtype.kind in "iu" and len(a) and np.abs(a.astype(np.float64)).max() > 2**53:
                raise McapFormatError(
                    f"extra column {name!r} has integers too large for float64", where=where
                )
            col = a.astype(np.float64)
        else:
            # strings and other objects: a table of the distinct values, codes on the topic
            values_list = [str(v) for v in a.tolist()]
            table = sorted(set(values_list))
            codes = {v: i for i, v in enumerate(table)}
            col = np.array([codes[v] for v in values_list], dtype=np.float64)
            entry["categories"] = table
            entry["dtype"] = "str"
        fields.append(fname)
        meta.append(entry)
        cols.append(col)
    values = np.stack(cols, axis=1) if cols else np.zeros((n, 0))
    return fields, meta, values


def _default_output_name(path: Path, fused: bool) -> Path:
    if path.is_dir() or path.suffix.lower() != ".mcap":
        return path / ("fused.mcap" if fused else "session.mcap")
    return path


def write_session(
    recording: Recording,
    path: str | os.PathLike[str],
    *,
    calibration: Calibration | None = None,
    orientations: Sequence[Orientation] = (),
    provenance: dict[str, Any] | None = None,
    overwrite: bool = False,
    compression: str = "zstd",
) -> Path:
    """Write a recording (and optionally its calibration and orientation estimates) as MCAP.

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
        Merged over the defaults (omotion version, command line, config hashes).
    overwrite
        Replace an existing output; otherwise :class:`~omotion.errors.OutputExistsError`.

    Returns
    -------
    Path
        The file written. It is written under a temporary name in the same folder and renamed when
        complete, so a reader never sees a half-written file.
    """
    path = _default_output_name(Path(path), fused=calibration is not None or bool(orientations))
    if path.exists() and not overwrite:
        raise OutputExistsError("output exists (use overwrite to replace it)", where=str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "wb", buffering=1 << 20) as fh:
        _write_to(
            fh,
            recording,
            calibration=calibration,
            orientations=tuple(orientations),
            provenance=provenance,
            where=str(path),
            compression=compression,
        )
    return path


def _write_to(
    fh: BinaryIO,
    rec: Recording,
    *,
    calibration: Calibration | None,
    orientations: tuple[Orientation, ...],
    provenance: dict[str, Any] | None,
    where: str,
    compression: str,
) -> None:
    t = _check_recording(rec, where)
    w = _McapWriter(fh, compression=compression)
    try:
        _write_body(w, t, rec, calibration, orientations, provenance, where)
    finally:
        w.close()


def _write_body(
    w: _McapWriter,
    t: np.ndarray,
    rec: Recording,
    calibration: Calibration | None,
    orientations: tuple[Orientation, ...],
    provenance: dict[str, Any] | None,
    where: str,
) -> None:
    n = len(t)
    w.start()
    frame_len = len(FRAME_ID) + 1
    streams: list[_Stream] = []
    all_rows = np.arange(n)

    sid_imu = w.add_schema(IMU_SCHEMA[0], "ros2msg", IMU_SCHEMA[1])
    sid_mag = sid_quat = sid_state = None
    if rec.mag is not None or (calibration is not None and calibration.mag is not None):
        sid_mag = w.add_schema(MAG_SCHEMA[0], "ros2msg", MAG_SCHEMA[1])
    if rec.truth is not None:
        sid_quat = w.add_schema(QUAT_STAMPED_SCHEMA[0], "ros2msg", QUAT_STAMPED_SCHEMA[1])
    if orientations:
        sid_state = w.add_schema(STATE_SCHEMA[0], "ros2msg", STATE_SCHEMA[1])

    acc = np.asarray(rec.acc, dtype=np.float64)
    gyr = np.asarray(rec.gyr, dtype=np.float64)

    def fill_imu(r: np.ndarray, idx: np.ndarray) -> None:
        r["orientation_covariance"][:, 0] = -1.0
        r["angular_velocity"] = gyr[idx]
        r["linear_acceleration"] = acc[idx]

    cid = w.add_channel(TOPIC_IMU, sid_imu, {"frame_id": FRAME_ID, "units": "m/s^2, rad/s"})
    streams.append(_Stream(cid, _record_dtype(_BODY["imu"], frame_len), all_rows, t, fill_imu))

    if rec.mag is not None:
        mag_ut = np.asarray(rec.mag, dtype=np.float64)
        rows = _rows_with_sample(mag_ut)
        # the raw field and (with a magnetometer model) the calibrated one: same samples, µT → T
        mag_topics = [(TOPIC_MAG, {"frame_id": FRAME_ID, "units": "T"}, lambda v: v * UT_TO_T)]
        if calibration is not None and calibration.mag is not None:
            apply = calibration.mag.apply
            mag_topics.append(
                (
                    TOPIC_MAG_CAL,
                    {"frame_id": FRAME_ID, "units": "T", "model": "M = fitting · (m − offset)"},
                    lambda v, apply=apply: apply(v) * UT_TO_T,
                )
            )
        for topic, channel_meta, convert in mag_topics:
            cid = w.add_channel(topic, sid_mag, channel_meta)
            streams.append(
                _Stream(
                    cid,
                    _record_dtype(_BODY["mag"], frame_len),
                    rows,
                    t[rows],
                    _filler("magnetic_field", mag_ut, convert),
                )
            )

    if rec.truth is not None:
        tq = np.asarray(rec.truth.quat, dtype=np.float64)
        _require_shape(tq, (n, 4), "truth quaternions must match the samples", where)
        cid = w.add_channel(
            TOPIC_TRUTH,
            sid_quat,
            {"frame_id": FRAME_ID, "source": rec.truth.source, "order": "x, y, z, w; sensor -> ENU"},
        )
        streams.append(
            _Stream(
                cid,
                _record_dtype(_BODY["quat"], frame_len),
                all_rows,
                t,
                _filler("quaternion", tq, wxyz_to_xyzw),
            )
        )

    if rec.extra:
        fields, meta, values = _encode_extra(rec.extra, n, where)
        name, text = _extra_schema(fields)
        sid_extra = w.add_schema(name, "ros2msg", text)
        cid = w.add_channel(TOPIC_EXTRA, sid_extra, {"frame_id": FRAME_ID, "columns": _dumps(meta)})
        streams.append(
            _Stream(
                cid,
                _record_dtype(_extra_body(len(fields)), frame_len),
                all_rows,
                t,
                _filler("values", values) if fields else (lambda r, i: None),
            )
        )

    for o in orientations:
        streams.extend(_orientation_streams(w, o, rec, calibration, sid_imu, sid_state, frame_len, where))

    # metadata and attachment before the data, so a truncated file keeps them
    w.add_metadata(META_SESSION, _encode_meta(rec.info.to_dict()))
    w.add_metadata(META_QC, _encode_meta(rec.qc.to_dict()))
    if rec.truth is not None:
        mv = np.asarray(rec.truth.movement, dtype=bool)
        _require_shape(mv, (n,), "truth movement mask must match the samples", where)
        w.add_metadata(
            META_TRUTH,
            _encode_meta(
                {
                    "source": rec.truth.source,
                    "params": rec.truth.params,
                    "n_samples": n,
                    "movement_intervals": _mask_to_intervals(mv),
                }
            ),
        )
    if calibration is not None:
        w.add_metadata(META_CALIBRATION, _encode_meta(calibration.to_dict()))
        w.add_attachment(
            CALIBRATION_ATTACHMENT,
            "application/json",
            calibration.to_json().encode(),
            log_time=int(t[0]) if n else 0,
        )
    prov: dict[str, Any] = {
        "omotion_version": __version__,
        "library": LIBRARY,
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]) if sys.argv else "",
        "config_hashes": config_hashes(),
    }
    prov.update(provenance or {})
    w.add_metadata(META_PROVENANCE, _encode_meta(prov))

    _write_blocks(w, streams, n)
    w.finish()


def _filler(field_name: str, values: np.ndarray, convert=None):
    """Fill ``field_name`` of a block of records from ``values[rows]`` (converted per block, so no
    whole-recording converted copy is ever held)."""

    def fill(r: np.ndarray, idx: np.ndarray) -> None:
        v = values[idx]
        r[field_name] = v if convert is None else convert(v)

    return fill


def _orientation_streams(
    w: _McapWriter,
    o: Orientation,
    rec: Recording,
    calibration: Calibration | None,
    sid_imu: int,
    sid_state: int | None,
    frame_len: int,
    where: str,
) -> list[_Stream]:
    import re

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
    pos = np.searchsorted(rec.time_ns, ot)
    if m and (
        np.any(pos >= len(rec.time_ns))
        or np.any(np.asarray(rec.time_ns)[np.minimum(pos, len(rec) - 1)] != ot)
    ):
        raise McapFormatError(
            f"Orientation of filter {name!r} has times that are not sample times", where=where
        )
    gyr = np.asarray(rec.gyr, dtype=np.float64)[pos]
    if o.gyro_bias_rad_s is not None:
        gyr = gyr - np.asarray(o.gyro_bias_rad_s, dtype=np.float64)
    elif calibration is not None:
        gyr = gyr - np.asarray(calibration.gyro_bias_rad_s, dtype=np.float64)
    acc = np.asarray(rec.acc, dtype=np.float64)[pos]
    cov = None if o.cov_rad2 is None else np.asarray(o.cov_rad2, dtype=np.float64).reshape(m, 9)
    q_xyzw = wxyz_to_xyzw(q)

    def fill_imu(r: np.ndarray, idx: np.ndarray) -> None:
        r["orientation"] = q_xyzw[idx]
        if cov is None:
            r["orientation_covariance"][:, 0] = -1.0
        else:
            r["orientation_covariance"] = cov[idx]
        r["angular_velocity"] = gyr[idx]
        r["linear_acceleration"] = acc[idx]

    topic = ORIENTATION_PREFIX + name
    imu_meta = {
        "frame_id": FRAME_ID,
        "filter": name,
        "earth_frame": "ENU",
        "covariance": "rad^2" if cov is not None else "none",
    }
    cid_imu = w.add_channel(topic, sid_imu, imu_meta)
    rows = np.arange(m)
    out = [_Stream(cid_imu, _record_dtype(_BODY["imu"], frame_len), rows, ot, fill_imu)]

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
    k = diag.shape[1]
    sigma = None if o.sigma_deg is None else np.asarray(o.sigma_deg, dtype=np.float64)
    bias = None if o.gyro_bias_rad_s is None else np.asarray(o.gyro_bias_rad_s, dtype=np.float64)

    def fill_state(r: np.ndarray, idx: np.ndarray) -> None:
        r["euler_deg"] = eul[idx]
        r["sigma_deg"] = np.nan if sigma is None else sigma[idx]
        r["gyro_bias"] = np.nan if bias is None else bias[idx]
        r["flags"] = flags[idx]
        r["diag_len"] = k
        if k:
            r["diagnostics"] = diag[idx]

    state_meta = {
        "frame_id": FRAME_ID,
        "filter": name,
        "flag_names": _dumps(flag_names),
        "diagnostics": _dumps(diag_spec),
        "diagnostics_width": str(k),
        "has_sigma": _dumps(sigma is not None),
        "has_gyro_bias": _dumps(bias is not None),
        "heading_available": _dumps(bool(o.heading_available)),
        "params": _dumps(o.params),
    }
    cid_state = w.add_channel(topic + STATE_SUFFIX, sid_state, state_meta)
    out.append(_Stream(cid_state, _record_dtype(_state_body(k), frame_len), rows, ot, fill_state))
    return out


def _write_blocks(w: _McapWriter, streams: list[_Stream], n: int) -> None:
    """Write every channel in time blocks, one chunk per channel and block (blocks interleaved)."""
    biggest = max(s.dtype.itemsize for s in streams)
    block = int(np.clip(CHUNK_TARGET_BYTES // biggest, 64, 1 << 16))
    # block edges in time, from the longest stream, so every channel is cut at the same instants
    ref = max(streams, key=lambda s: len(s.time_ns)).time_ns
    if not len(ref):
        return
    edges_t = np.append(ref[::block], np.iinfo(np.int64).max)
    cuts = [np.searchsorted(s.time_ns, edges_t) for s in streams]
    cuts = [np.concatenate([[0], c[1:]]) for c in cuts]  # messages before the first edge go in block 0
    # Record buffers are recycled once written (per channel and length): their constant bytes are
    # already in place and no fresh memory is touched, so only the times and payload are refilled.
    free: dict[tuple[int, int], list[np.ndarray]] = {}
    offsets_cache: dict[tuple[int, int], np.ndarray] = {}
    for b in range(len(edges_t) - 1):
        for s, c in zip(streams, cuts, strict=True):
            a, z = int(c[b]), int(c[b + 1])
            if z <= a:
                continue
            key = (s.channel_id, z - a)
            spare = free.get(key)
            if spare:
                r = spare.pop()
            else:  # constant bytes from the template, times and payload filled by ``prepare``
                r = _template_records(z - a, s.dtype, s.channel_id)
            rows = slice(int(s.rows[a]), int(s.rows[a]) + (z - a)) if s.contiguous else s.rows[a:z]
            offsets = offsets_cache.get((s.dtype.itemsize, z - a))
            if offsets is None:
                offsets = np.arange(z - a, dtype=np.uint64) * np.uint64(s.dtype.itemsize)
                offsets_cache[(s.dtype.itemsize, z - a)] = offsets
            w.add_chunk(
                r.data,
                {s.channel_id: (s.time_ns[a:z], offsets)},
                on_done=lambda r=r, key=key: free.setdefault(key, []).append(r),
                prepare=lambda r=r, s=s, a=a, z=z, rows=rows: _fill_block(r, s, a, z, rows),
            )


def _fill_block(r: np.ndarray, s: _Stream, a: int, z: int, rows: np.ndarray | slice) -> None:
    """Fill the times and payload of messages ``a:z`` of stream ``s`` into records ``r`` (runs on a
    compression worker thread; reads only)."""
    _set_times(r, s.time_ns[a:z], a)
    s.fill(r, rows)


# ------------------------------------------------------------------------------------------------
# Reading
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FusedSession:
    """What ``fused.mcap`` holds.

    ``recording``: the raw session; ``calibration``: the calibration record or None;
    ``orientations``: filter name → :class:`~omotion.records.Orientation`; ``mag_calibrated_ut``:
    (N, 3) µT calibrated field (NaN rows without a sample) or None; ``provenance``: the
    ``omotion.provenance`` metadata.
    """

    recording: Recording
    calibration: Calibration | None
    orientations: dict[str, Orientation] = field(default_factory=dict)
    mag_calibrated_ut: np.ndarray | None = None
    provenance: dict[str, Any] = field(default_factory=dict)


@dataclass
class _ChannelData:
    topic: str
    kind: str
    metadata: dict[str, str]
    log_time: list[np.ndarray] = field(default_factory=list)
    fields: dict[str, list[np.ndarray]] = field(default_factory=dict)

    def dtype_for(self, frame_len: int) -> np.dtype:
        """The record dtype of this channel's messages with a frame_id of ``frame_len`` bytes (cached)."""
        cache = self.__dict__.setdefault("_dtypes", {})
        dt = cache.get(frame_len)
        if dt is None:
            dt = cache[frame_len] = _record_dtype(_body_of(self.kind, self.metadata), frame_len)
        return dt

    def wanted(self) -> tuple[str, ...]:
        if self.topic == TOPIC_IMU:  # raw IMU: the orientation fields are unused zeros
            return ("angular_velocity", "linear_acceleration")
        return _decoded_fields(self.kind)

    def extract(self, rec: np.ndarray) -> dict[str, np.ndarray]:
        """Contiguous copies of the wanted fields of a records view (thread-safe: no mutation)."""
        names = rec.dtype.names or ()
        out = {"log": np.array(rec["log"], dtype=np.int64)}
        for name in self.wanted():
            if name in names:
                out[name] = np.array(rec[name])
        return out

    def prealloc(self, total: int) -> dict[str, np.ndarray]:
        """Output arrays for ``total`` messages, filled in place by the fast reader's threads."""
        dt = self.dtype_for(len(FRAME_ID) + 1)  # field shapes do not depend on the frame_id
        out = {"log": np.empty(total, dtype=np.int64)}
        for name in self.wanted():
            if name in (dt.names or ()):
                sub = dt.fields[name][0]
                out[name] = np.empty((total, *sub.shape), dtype=sub.base.newbyteorder("="))
        self.clear()
        self.log_time.append(out["log"])
        for name, a in out.items():
            if name != "log":
                self.fields[name] = [a]
        return out

    def add_parts(self, parts: dict[str, np.ndarray]) -> None:
        self._times = None
        self.log_time.append(parts["log"])
        for name, a in parts.items():
            if name != "log":
                self.fields.setdefault(name, []).append(a)

    def add(self, rec: np.ndarray) -> None:
        self.add_parts(self.extract(rec))

    def clear(self) -> None:
        self.log_time.clear()
        self.fields.clear()
        self._times = None

    def times(self) -> np.ndarray:
        t = getattr(self, "_times", None)
        if t is None:
            if len(self.log_time) == 1:
                t = self.log_time[0]
            else:
                t = np.concatenate(self.log_time) if self.log_time else np.zeros(0, dtype=np.int64)
            self._times = t
        return t

    def get(self, name: str, width: int) -> np.ndarray:
        parts = self.fields.get(name)
        if not parts:
            return np.zeros((len(self.times()), width))
        return parts[0] if len(parts) == 1 else np.concatenate(parts)


def _decoded_fields(kind: str) -> tuple[str, ...]:
    return {
        "imu": ("orientation", "orientation_covariance", "angular_velocity", "linear_acceleration"),
        "mag": ("magnetic_field",),
        "quat": ("quaternion",),
        "state": ("euler_deg", "sigma_deg", "gyro_bias", "flags", "diagnostics"),
        "extra": ("values",),
    }[kind]


class _FileLayoutError(Exception):
    """The file is not laid out for the fast path (internal: triggers the fallback)."""


def _open(path: str | os.PathLike[str]) -> BinaryIO:
    p = Path(path)
    if not p.is_file():
        raise McapFormatError("file not found", where=str(p), expected="an MCAP file")
    f = open(p, "rb")
    head = f.read(8)
    if head != MAGIC:
        f.close()
        raise McapFormatError(
            "not an MCAP file", where=str(p), expected="the MCAP magic bytes", found=repr(head[:8])
        )
    f.seek(0)
    return f


def _summary(f: BinaryIO, where: str):
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
    except (McapError, struct.error, ValueError, EOFError) as exc:
        raise McapFormatError(f"unreadable MCAP summary ({exc}); try `omotion recover`", where=where) from exc
    return reader, header, summary


def _decompress(compression: str, data: bytes, size: int, where: str) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise McapFormatError(
        "unsupported chunk compression", where=where, expected="zstd, lz4 or none", found=repr(compression)
    )


def _decompress_reused(compression: str, data: memoryview, size: int, local: Any) -> memoryview | None:
    """A zstd chunk decompressed into this thread's reused buffer (no fresh pages per chunk); the
    view is valid until the thread's next call. None when the frame does not hold exactly ``size``
    bytes (the caller then uses :func:`_decompress`, which reports the problem as before)."""
    import zstandard

    dctx = getattr(local, "dctx", None)
    if dctx is None:
        dctx = local.dctx = zstandard.ZstdDecompressor()
    buf = getattr(local, "buf", None)
    if buf is None or len(buf) < size:
        buf = local.buf = bytearray(size)
    out = memoryview(buf)[:size]
    try:
        with dctx.stream_reader(data, read_across_frames=True) as r:
            got = 0
            while got < size:
                k = r.readinto(out[got:])
                if not k:
                    break
                got += k
            if got != size or r.read(1):
                return None
    except zstandard.ZstdError:
        return None
    return out


def _read_fast(f: BinaryIO, summary: Any, channels: dict[int, _ChannelData], where: str) -> None:
    """Decode every chunk as one uniform array of one channel's records; raise _FileLayoutError
    when a chunk is not laid out that way. Chunks are read, decompressed and decoded on worker
    threads (zstd and numpy copies release the GIL) and appended in file order."""
    if summary is None or not summary.chunk_indexes:
        if summary is not None and summary.statistics is not None and summary.statistics.message_count == 0:
            return
        raise _FileLayoutError("no chunk index")
    cis = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    # chunks whose message index names only channels not asked for are not even read
    cis = [
        c for c in cis if not c.message_index_offsets or any(k in channels for k in c.message_index_offsets)
    ]
    threads = _threads() if hasattr(os, "pread") else 1
    fd = f.fileno()
    # With one channel per chunk, each chunk's message count is in its chunk index (the length of
    # its one message index record), so every chunk can be decoded straight into its slice of
    # preallocated outputs, in parallel and without a final concatenation.
    plan: dict[int, tuple[int, int, int]] | None = {}
    totals: dict[int, int] = {}
    for ci in cis:
        ids = list(ci.message_index_offsets)
        rest = ci.message_index_length - 15
        if len(ids) != 1 or rest < 0 or rest % 16:
            plan = None
            break
        cid, n = ids[0], rest // 16
        if cid in channels:
            plan[ci.chunk_start_offset] = (cid, totals.get(cid, 0), n)
            totals[cid] = totals.get(cid, 0) + n
    outputs = {cid: channels[cid].prealloc(k) for cid, k in totals.items()} if plan is not None else {}

    import threading

    local = threading.local()  # per worker thread: a zstd decompressor and reused buffers
    preadv = hasattr(os, "preadv")

    def job(ci: Any) -> tuple[int, dict[str, np.ndarray]] | None:
        raw: bytes | memoryview
        if preadv:  # into this thread's reused input buffer (valid until its next chunk)
            inbuf = getattr(local, "inbuf", None)
            if inbuf is None or len(inbuf) < ci.chunk_length:
                inbuf = local.inbuf = bytearray(ci.chunk_length)
            view = memoryview(inbuf)[: ci.chunk_length]
            raw = view[: os.preadv(fd, [view], ci.chunk_start_offset)]
        elif threads > 1:
            raw = os.pread(fd, ci.chunk_length, ci.chunk_start_offset)
        else:
            f.seek(ci.chunk_start_offset)
            raw = f.read(ci.chunk_length)
        if len(raw) < 45 or raw[0] != 0x06:
            raise McapFormatError(
                "chunk index points at no chunk", where=f"{where} offset {ci.chunk_start_offset}"
            )
        usize = struct.unpack_from("<Q", raw, 25)[0]
        clen = struct.unpack_from("<I", raw, 37)[0]
        compression = bytes(raw[41 : 41 + clen]).decode()
        dlen = struct.unpack_from("<Q", raw, 41 + clen)[0]
        data = memoryview(raw)[49 + clen : 49 + clen + dlen]
        buf = _decompress_reused(compression, data, usize, local) if compression == "zstd" else None
        if buf is None:
            buf = _decompress(compression, data, usize, where)
        got = _uniform_records(buf, channels, summary.channels)
        if got is None:
            return None
        ch, rec = got
        if plan is None:
            return ch, channels[ch].extract(rec)
        want = plan.get(ci.chunk_start_offset)
        if want is None or want[0] != ch or want[2] != len(rec):
            raise _FileLayoutError("chunk contents differ from its chunk index")
        _, start, n = want
        for name, out in outputs[ch].items():
            out[start : start + n] = rec[name]
        return None

    def take(r: tuple[int, dict[str, np.ndarray]] | None) -> None:
        if r is not None:
            channels[r[0]].add_parts(r[1])

    if threads > 1 and len(cis) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(threads, thread_name_prefix="omotion-mcap") as ex:
            for r in ex.map(job, cis):
                take(r)
    else:
        for ci in cis:
            take(job(ci))


def _uniform_records(
    buf: bytes, channels: dict[int, _ChannelData], known: Any
) -> tuple[int, np.ndarray] | None:
    """(channel id, records view) of a chunk of equal-sized messages of one channel (None: a
    channel not asked for); _FileLayoutError when the chunk is not laid out that way."""
    if not buf:
        return None
    if buf[0] != 0x05 or len(buf) < _REC_HEADER + 16:
        raise _FileLayoutError("chunk does not start with a message")
    length = struct.unpack_from("<Q", buf, 1)[0]
    ch = struct.unpack_from("<H", buf, 9)[0]
    size = 9 + length
    if len(buf) % size:
        raise _FileLayoutError("chunk records are not uniform")
    if ch not in channels:
        head = np.frombuffer(
            buf,
            dtype=np.dtype(
                {
                    "names": ["op", "len", "ch"],
                    "formats": ["u1", "<u8", "<u2"],
                    "offsets": [0, 1, 9],
                    "itemsize": size,
                }
            ),
        )
        uniform = (head["op"] == 0x05).all() and (head["len"] == length).all() and (head["ch"] == ch).all()
        if uniform and ch in known:  # one channel not asked for (or not one omotion decodes)
            return None
        raise _FileLayoutError("chunk records are not uniform")
    frame_len = struct.unpack_from("<I", buf, _REC_HEADER + 12)[0]
    cd = channels[ch]
    dt = cd.dtype_for(frame_len)
    if dt.itemsize != size:
        raise _FileLayoutError("message size does not match the schema")
    rec = np.frombuffer(buf, dtype=dt)
    # every record: the same opcode, length and channel (bytes 0..10, as two overlapping integers:
    # integer compares are much faster than void ones) and the same CDR encapsulation and frame_id
    # length (bytes 31..34, 43..46) as the first
    probe = np.frombuffer(
        buf,
        dtype=np.dtype(
            {
                "names": ["a", "b", "c", "d"],
                "formats": ["<u8", "<u4", "<u4", "<u4"],
                "offsets": [0, 7, 31, 43],
                "itemsize": size,
            }
        ),
    )
    if not (all((probe[k] == probe[k][0]).all() for k in ("a", "b", "c", "d")) and buf[31:33] == b"\x00\x01"):
        raise _FileLayoutError("chunk records are not uniform")
    if cd.kind == "state" and not (rec["diag_len"] == int(cd.metadata.get("diagnostics_width", "0"))).all():
        raise _FileLayoutError("diagnostics length differs")
    return ch, rec


def _read_plain(reader: Any, channels: dict[int, _ChannelData], where: str) -> None:
    """Reference path: the plain mcap reader, one Python step per message."""
    from mcap.exceptions import McapError

    payloads: dict[int, list[tuple[int, bytes]]] = {cid: [] for cid in channels}
    try:
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.id in payloads:
                payloads[channel.id].append((message.log_time, message.data))
    except (McapError, struct.error, ValueError, EOFError) as exc:
        raise McapFormatError(f"unreadable MCAP data ({exc}); try `omotion recover`", where=where) from exc
    for cid, items in payloads.items():
        cd = channels[cid]
        items.sort(key=lambda x: x[0])  # stable: messages of one time keep their order
        if _decode_equal_sized(cd, items):
            continue
        for log_time, data in items:
            if len(data) < 16 or data[1] != 1:
                raise McapFormatError(
                    "message is not little-endian CDR",
                    where=f"{where} {cd.topic}",
                    found=f"encapsulation {data[:4]!r}",
                )
            frame_len = struct.unpack_from("<I", data, 12)[0]
            dt = cd.dtype_for(frame_len)
            if len(data) != dt.itemsize - _REC_HEADER:
                raise McapFormatError(
                    "message payload size does not match its schema",
                    where=f"{where} {cd.topic} log_time {log_time}",
                    expected=str(dt.itemsize - _REC_HEADER),
                    found=str(len(data)),
                )
            r = np.frombuffer(bytes(_REC_HEADER) + data, dtype=dt).copy()
            r["log"] = log_time
            cd.add(r)


def _decode_equal_sized(cd: _ChannelData, items: list[tuple[int, bytes]]) -> bool:
    """Decode a channel's messages in one numpy call when they share one size and frame_id length
    (the usual case); False when they do not (the caller decodes them one by one)."""
    if not items:
        return True
    size = len(items[0][1])
    if size < 16 or any(len(d) != size for _, d in items):
        return False
    frame_len = struct.unpack_from("<I", items[0][1], 12)[0]
    dt = cd.dtype_for(frame_len)
    if dt.itemsize - _REC_HEADER != size:
        return False
    pad = bytes(_REC_HEADER)
    rec = np.frombuffer(b"".join(pad + d for _, d in items), dtype=dt)
    if not ((rec["frame_len"] == frame_len).all() and (rec["encap"][:, 1] == 1).all()):
        return False
    rec = rec.copy()
    rec["log"] = np.fromiter((t for t, _ in items), dtype=np.uint64, count=len(items))
    cd.add(rec)
    return True


_SESSION_TOPICS = frozenset({TOPIC_IMU, TOPIC_MAG, TOPIC_TRUTH, TOPIC_EXTRA})


def _load(
    path: str | os.PathLike[str], reader_kind: str, topics: frozenset[str] | None = None
) -> tuple[dict[str, _ChannelData], dict[str, dict], Any]:
    """Decode the ROS 2 channels (only ``topics`` when given) and the metadata of a file."""
    if reader_kind not in ("auto", "fast", "plain"):
        raise McapFormatError("unknown reader", expected="'auto', 'fast' or 'plain'", found=repr(reader_kind))
    where = str(path)
    with _open(path) as f:
        reader, header, summary = _summary(f, where)
        if header.profile != PROFILE:
            raise McapFormatError(
                "not a ROS 2 MCAP file", where=where, expected="profile 'ros2'", found=repr(header.profile)
            )
        if summary is None:
            raise McapFormatError(
                "MCAP file has no summary (unfinished or cut short); run `omotion recover` on it", where=where
            )
        channels: dict[int, _ChannelData] = {}
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            kind = _kind_of_schema(schema.name) if schema is not None else None
            if kind is not None and ch.message_encoding == "cdr" and (topics is None or ch.topic in topics):
                channels[cid] = _ChannelData(ch.topic, kind, dict(ch.metadata))
        done = False
        if reader_kind in ("auto", "fast"):
            try:
                _read_fast(f, summary, channels, where)
                done = True
            except _FileLayoutError as exc:
                if reader_kind == "fast":
                    raise McapFormatError(
                        f"file is not laid out for the fast reader ({exc})", where=where
                    ) from exc
                for cd in channels.values():
                    cd.clear()
        if not done:
            f.seek(0)
            reader, _, _ = _summary(f, where)
            _read_plain(reader, channels, where)
        meta: dict[str, dict] = {}
        f.seek(0)
        for m in reader.iter_metadata():
            meta[m.name] = _decode_meta(dict(m.metadata))
    by_topic = {cd.topic: cd for cd in channels.values()}
    return by_topic, meta, summary


def read_metadata(path: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    """Every metadata record of an MCAP file.

    Returns
    -------
    dict
        Record name (``omotion.session``, ``omotion.qc``, ``omotion.calibration``,
        ``omotion.provenance``, ``omotion.truth``, ...) → {key: JSON-decoded value, or the raw string
        where a value is not JSON}.
    """
    from mcap.exceptions import McapError

    where = str(path)
    with _open(path) as f:
        reader, _, _ = _summary(f, where)
        try:
            return {m.name: _decode_meta(dict(m.metadata)) for m in reader.iter_metadata()}
        except (McapError, struct.error, ValueError, EOFError) as exc:
            raise McapFormatError(f"unreadable metadata ({exc})", where=where) from exc


def _align_rows(
    t: np.ndarray, sub_t: np.ndarray, topic: str, orphans: dict[str, int]
) -> tuple[np.ndarray | slice, np.ndarray | slice]:
    """(rows of ``t``, selection of ``sub_t``) for the messages at sample times.

    Messages at a time with no ``/imu/data_raw`` sample (possible only in a salvaged file, where an
    IMU chunk was lost and the same instant's magnetometer chunk was not) are dropped and counted in
    ``orphans[topic]``; the caller reports them in the QC record.
    """
    if len(sub_t) == len(t) and np.array_equal(sub_t, t):
        return slice(None), slice(None)
    if not len(t):
        if len(sub_t):
            orphans[topic] = len(sub_t)
        return np.zeros(0, dtype=np.intp), np.zeros(len(sub_t), dtype=bool)
    pos = np.searchsorted(t, sub_t)
    ok = (pos < len(t)) & (t[np.minimum(pos, len(t) - 1)] == sub_t)
    if ok.all():
        return pos, slice(None)
    orphans[topic] = int((~ok).sum())
    return pos[ok], ok


def _build_recording(by_topic: dict[str, _ChannelData], meta: dict[str, dict], where: str) -> Recording:
    imu = by_topic.get(TOPIC_IMU)
    if imu is None:
        raise McapFormatError(
            "no IMU channel",
            where=where,
            expected=f"topic {TOPIC_IMU} (sensor_msgs/msg/Imu)",
            found=", ".join(sorted(by_topic)) or "no ROS 2 channels",
        )
    t = imu.times()
    n = len(t)
    orphans: dict[str, int] = {}
    acc = imu.get("linear_acceleration", 3)
    gyr = imu.get("angular_velocity", 3)
    mag = None
    if TOPIC_MAG in by_topic:
        cd = by_topic[TOPIC_MAG]
        rows, sel = _align_rows(t, cd.times(), TOPIC_MAG, orphans)
        if isinstance(rows, slice) and isinstance(sel, slice):  # a sample at every time: no NaN fill
            mag = cd.get("magnetic_field", 3) / UT_TO_T
        else:
            mag = np.full((n, 3), np.nan)
            mag[rows] = cd.get("magnetic_field", 3)[sel] / UT_TO_T
    info = (
        SessionInfo.from_dict(meta[META_SESSION])
        if META_SESSION in meta
        else SessionInfo(session=Path(where).stem)
    )
    qc = QCReport.from_dict(meta[META_QC]) if META_QC in meta else QCReport(rows_read=n, rows_kept=n)
    truth = None
    if TOPIC_TRUTH in by_topic:
        cd = by_topic[TOPIC_TRUTH]
        quat = np.full((n, 4), np.nan)
        rows, sel = _align_rows(t, cd.times(), TOPIC_TRUTH, orphans)
        quat[rows] = xyzw_to_wxyz(cd.get("quaternion", 4)[sel])
        tm = meta.get(META_TRUTH, {})
        movement = (
            _intervals_to_mask(tm["movement_intervals"], n)
            if "movement_intervals" in tm
            else np.ones(n, dtype=bool)
        )
        truth = Truth(
            quat=quat,
            movement=movement,
            source=tm.get("source", cd.metadata.get("source", "")),
            params=tm.get("params", {}),
        )
    extra: dict[str, np.ndarray] = {}
    if TOPIC_EXTRA in by_topic:
        cd = by_topic[TOPIC_EXTRA]
        cols = json.loads(cd.metadata.get("columns", "[]"))
        pos, sel = _align_rows(t, cd.times(), TOPIC_EXTRA, orphans)
        values = np.full((n, len(cols)), np.nan)
        if cols:
            values[pos] = cd.get("values", len(cols))[sel]
        complete = isinstance(pos, slice) or len(pos) == n
        for i, c in enumerate(cols):
            v = values[:, i]
            if c.get("dtype") == "str":
                table = np.asarray([*c.get("categories", []), ""], dtype=object)
                codes = np.where(np.isnan(v), len(table) - 1, v).astype(np.int64)
                extra[c["name"]] = np.array([str(x) for x in table[codes]]) if n else np.array([], dtype=str)
            elif complete or np.dtype(c["dtype"]).kind == "f":
                extra[c["name"]] = v.astype(np.dtype(c["dtype"]))
            else:  # rows missing (a recovered file): integers cannot hold NaN, keep float64
                extra[c["name"]] = v
    if orphans:
        found = tuple(
            QCFinding(
                kind="orphan_messages",
                severity="warning",
                message=f"{k} {topic} message(s) at times with no {TOPIC_IMU} sample were dropped "
                "(an IMU chunk of a salvaged file is missing)",
                count=k,
            )
            for topic, k in orphans.items()
        )
        qc = dataclasses.replace(qc, findings=qc.findings + found)
    return Recording(time_ns=t, acc=acc, gyr=gyr, mag=mag, info=info, qc=qc, truth=truth, extra=extra)


def read_session(path: str | os.PathLike[str], *, reader: str = "auto") -> Recording:
    """Read the recording of a ``session.mcap`` (or ``fused.mcap``).

    Parameters
    ----------
    path
        The MCAP file.
    reader
        ``"auto"`` (numpy fast path, plain reader when the file is not laid out for it), ``"fast"``
        (fast path or :class:`~omotion.errors.McapFormatError`), ``"plain"`` (the mcap reader,
        message by message: the slow reference).

    Returns
    -------
    Recording
        ``time_ns`` (N,) int64 from the messages' log_time; ``acc`` (N, 3) m/s²; ``gyr`` (N, 3)
        rad/s; ``mag`` (N, 3) µT (NaN rows where no sample) or None when the file has no
        ``/imu/mag``; ``info`` / ``qc`` from the metadata; ``truth`` and ``extra`` when present.
    """
    by_topic, meta, _ = _load(path, reader, _SESSION_TOPICS)
    return _build_recording(by_topic, meta, str(path))


def read_fused(path: str | os.PathLike[str], *, reader: str = "auto") -> FusedSession:
    """Read a ``fused.mcap``: the recording, calibration, calibrated field and every orientation.

    Parameters
    ----------
    path
        The MCAP file (a ``session.mcap`` works too: no calibration, no orientations).
    reader
        As for :func:`read_session`.

    Returns
    -------
    FusedSession
        ``orientations`` maps each filter name to its :class:`~omotion.records.Orientation`
        (``quat`` (N, 4) wxyz sensor → ENU, ``euler_deg`` (N, 3), ``sigma_deg`` / ``cov_rad2`` /
        ``gyro_bias_rad_s`` or None as written, ``flags``, ``diagnostics`` with their dtypes and
        shapes, ``params``); ``mag_calibrated_ut`` (N, 3) µT or None.
    """
    where = str(path)
    by_topic, meta, _ = _load(path, reader)
    rec = _build_recording(by_topic, meta, where)
    cal = None
    if META_CALIBRATION in meta:  # validated as a calibration.json is (the device was checked by fuse)
        from ..calibration.io import calibration_from_dict

        cal = calibration_from_dict(meta[META_CALIBRATION], f"{where}: {META_CALIBRATION}",
                                    require_device=False)
    mag_cal = None
    if TOPIC_MAG_CAL in by_topic:
        cd = by_topic[TOPIC_MAG_CAL]
        mag_cal = np.full((len(rec), 3), np.nan)
        rows, sel = _align_rows(rec.time_ns, cd.times(), TOPIC_MAG_CAL, {})
        mag_cal[rows] = cd.get("magnetic_field", 3)[sel] / UT_TO_T
    orientations: dict[str, Orientation] = {}
    for topic, cd in by_topic.items():
        if not topic.startswith(ORIENTATION_PREFIX) or cd.kind != "imu":
            continue
        name = topic[len(ORIENTATION_PREFIX) :]
        orientations[name] = _build_orientation(name, cd, by_topic.get(topic + STATE_SUFFIX), where)
    return FusedSession(
        recording=rec,
        calibration=cal,
        orientations=orientations,
        mag_calibrated_ut=mag_cal,
        provenance=meta.get(META_PROVENANCE, {}),
    )


def _build_orientation(name: str, imu: _ChannelData, state: _ChannelData | None, where: str) -> Orientation:
    t = imu.times()
    m = len(t)
    quat = xyzw_to_wxyz(imu.get("orientation", 4))
    cov_flat = imu.get("orientation_covariance", 9)
    cov = None if imu.metadata.get("covariance") == "none" else cov_flat.reshape(m, 3, 3)
    if state is None:
        from ..conventions import quat_to_euler

        return Orientation(
            filter=name, time_ns=t, quat=quat, euler_deg=np.rad2deg(quat_to_euler(quat)), cov_rad2=cov
        )
    st = state.times()
    if not np.array_equal(st, t):
        raise McapFormatError(
            "orientation state messages do not match the orientation messages",
            where=f"{where} {state.topic}",
            expected=f"{m} messages at the same times",
            found=f"{len(st)} messages",
        )
    md = _decode_meta(state.metadata)
    eul = state.get("euler_deg", 3)
    sigma = state.get("sigma_deg", 3) if md.get("has_sigma") else None
    bias = state.get("gyro_bias", 3) if md.get("has_gyro_bias") else None
    bits = state.get("flags", 1).astype(np.uint32).reshape(m)
    flags = {
        f: ((bits >> np.uint32(i)) & np.uint32(1)).astype(bool)
        for i, f in enumerate(md.get("flag_names", []))
    }
    diagnostics: dict[str, np.ndarray] = {}
    spec = md.get("diagnostics", [])
    if spec:
        diag = state.get("diagnostics", int(md.get("diagnostics_width", 0)))
        col = 0
        for d in spec:
            shape = tuple(d["shape"])
            width = int(np.prod(shape)) if shape else 1
            a = diag[:, col : col + width].reshape((m, *shape))
            col += width
            diagnostics[d["name"]] = a.astype(np.dtype(d["dtype"]))
    return Orientation(
        filter=name,
        time_ns=t,
        quat=quat,
        euler_deg=eul,
        sigma_deg=sigma,
        cov_rad2=cov,
        gyro_bias_rad_s=bias,
        flags=flags,
        diagnostics=diagnostics,
        heading_available=bool(md.get("heading_available", True)),
        params=md.get("params", {}) or {},
    )
