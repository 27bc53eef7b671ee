"""MCAP → records: :func:`read_session`, :func:`read_fused` and :func:`read_metadata`, with a numpy
fast path and the plain ``mcap`` reader as reference.

The fast path decodes a decompressed chunk as a strided numpy view of one channel's records (see
:mod:`omotion.mcap.schemas`); files not laid out that way (a chunk with several channels or
unequal message sizes, no chunk index) are read through the plain ``mcap`` reader, message by
message. Both verify the CRC of every chunk they decode: a mismatch is a
:class:`~omotion.errors.McapFormatError` naming the chunk, its topics and time span, with
``omotion recover`` as the way out (chunks of channels not asked for are not read, so not checked).
"""

from __future__ import annotations

import dataclasses
import json
import os
import struct
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from ..conventions import UT_TO_T, xyzw_to_wxyz
from ..errors import McapFormatError
from ..records import (
    Calibration,
    FindingKind,
    Orientation,
    QCFinding,
    QCReport,
    Recording,
    SessionInfo,
    Truth,
)
from ..spans import intervals_to_mask
from ._format import (
    MAGIC,
    MESSAGE_HEADER_SIZE,
    ChunkHeader,
    Opcode,
    chunk_crc,
    decompress,
    decompress_reused,
    format_time_ns,
    iter_records,
    open_mcap,
    parse_chunk,
    read_summary,
    verify_file_crcs,
    worker_threads,
)
from ._topics import META_SENSORS
from .schemas import (
    FRAME_ID,
    META_CALIBRATION,
    META_PROVENANCE,
    META_QC,
    META_SESSION,
    META_SOURCE,
    META_TRUTH,
    ORIENTATION_PREFIX,
    PROFILE,
    STATE_SUFFIX,
    TOPIC_EXTRA,
    TOPIC_IMU,
    TOPIC_MAG,
    TOPIC_MAG_CAL,
    TOPIC_TRUTH,
    body_of,
    decode_meta,
    decoded_fields,
    kind_of_schema,
    record_dtype,
)

__all__ = ["FusedSession", "read_session", "read_fused", "read_metadata"]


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
class ChannelData:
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
            dt = cache[frame_len] = record_dtype(body_of(self.kind, self.metadata), frame_len)
        return dt

    def wanted(self) -> tuple[str, ...]:
        if self.topic == TOPIC_IMU:  # raw IMU: the orientation fields are unused zeros
            return ("angular_velocity", "linear_acceleration")
        return decoded_fields(self.kind)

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


class _FileLayoutError(Exception):
    """The file is not laid out for the fast path (internal: triggers the fallback)."""


def _chunk_error(
    what: str, ch: ChunkHeader, summary: Any, where: str, stored: int | None = None, found: int | None = None
) -> McapFormatError:
    """The error for a damaged chunk: which one (offset, topics, time span) and the way out."""
    topics = ""
    if summary is not None:
        ci = next((c for c in summary.chunk_indexes if c.chunk_start_offset == ch.offset), None)
        if ci is not None:
            names = sorted(
                summary.channels[k].topic if k in summary.channels else f"channel {k}"
                for k in ci.message_index_offsets
            )
            topics = ", ".join(names) + "; "
    at = f"at offset {ch.offset}" if ch.offset >= 0 else "(offset unknown)"
    span = f"{format_time_ns(ch.start)} to {format_time_ns(ch.end)}, {(ch.end - ch.start) / 1e9:.3f} s"
    return McapFormatError(
        f"{what}: the chunk {at} ({topics}log time {span}) is damaged; "
        "`omotion recover` copies every sound chunk into a new file",
        where=where,
        expected=None if stored is None else f"crc32 {stored:#010x}",
        found=None if found is None else f"{found:#010x}",
    )


def _decompressed(ch: ChunkHeader, summary: Any, where: str) -> bytes:
    """The chunk's records, or the damaged-chunk error when they do not decompress to their size."""
    try:
        buf = decompress(ch, where)
    except McapFormatError:
        raise
    except Exception as exc:  # the codec's own error (zstd, lz4): damaged data
        what = f"chunk does not decompress ({ch.compression}: {exc})"
        raise _chunk_error(what, ch, summary, where) from None
    if len(buf) != ch.usize:
        raise _chunk_error(
            f"chunk decompresses to {len(buf)} bytes, its header says {ch.usize}", ch, summary, where
        )
    return buf


def verify_chunk(ch: ChunkHeader, records: bytes | memoryview, summary: Any, where: str) -> None:
    """Raise the damaged-chunk error unless the chunk's stored CRC (when not 0) matches its records."""
    if ch.crc:
        got = chunk_crc(records)
        if got != ch.crc:
            raise _chunk_error("chunk CRC mismatch", ch, summary, where, ch.crc, got)


def _verify_unindexed_chunks(f: BinaryIO, where: str) -> None:
    """Check every chunk of a file without chunk indexes (the plain ``mcap`` reader then reads it
    linearly without checking CRCs).
    """
    f.seek(0)
    buf = memoryview(f.read())
    for op, start, end in iter_records(buf, len(MAGIC)):
        if end > len(buf):
            break
        if op == Opcode.CHUNK:
            try:
                ch = parse_chunk(buf, start, end)
            except (ValueError, struct.error):
                continue  # the plain reader reports the malformed record
            verify_chunk(ch, _decompressed(ch, None, where), None, where)
    f.seek(0)


def _read_fast(f: BinaryIO, summary: Any, channels: dict[int, ChannelData], where: str) -> None:
    """Decode every chunk as one uniform array of one channel's records; raise _FileLayoutError
    when a chunk is not laid out that way. Chunks are read, decompressed and decoded on worker
    threads (zstd and numpy copies release the GIL) and appended in file order.
    """
    if summary is None or not summary.chunk_indexes:
        if summary is not None and summary.statistics is not None and summary.statistics.message_count == 0:
            return
        raise _FileLayoutError("no chunk index")
    cis = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    # chunks whose message index names only channels not asked for are not even read
    cis = [
        c for c in cis if not c.message_index_offsets or any(k in channels for k in c.message_index_offsets)
    ]
    threads = worker_threads() if hasattr(os, "pread") else 1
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
        try:
            ch: ChunkHeader | None = parse_chunk(
                memoryview(raw), 0, ci.chunk_length, offset=ci.chunk_start_offset
            )
        except (ValueError, struct.error):
            ch = None
        if ch is None or not ch.complete:
            raise McapFormatError(
                "chunk index points at no chunk", where=f"{where} offset {ci.chunk_start_offset}"
            )
        buf = decompress_reused(ch, local)
        if buf is None:
            buf = _decompressed(ch, summary, where)
        verify_chunk(ch, buf, summary, where)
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
    buf: bytes, channels: dict[int, ChannelData], known: Any
) -> tuple[int, np.ndarray] | None:
    """(channel id, records view) of a chunk of equal-sized messages of one channel (None: a
    channel not asked for); _FileLayoutError when the chunk is not laid out that way.
    """
    if not buf:
        return None
    if buf[0] != 0x05 or len(buf) < MESSAGE_HEADER_SIZE + 16:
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
    frame_len = struct.unpack_from("<I", buf, MESSAGE_HEADER_SIZE + 12)[0]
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


def _read_plain(reader: Any, summary: Any, channels: dict[int, ChannelData], where: str) -> None:
    """Reference path: the plain mcap reader, one Python step per message."""
    from mcap.exceptions import McapError
    from mcap.stream_reader import CRCValidationError

    payloads: dict[int, list[tuple[int, bytes]]] = {cid: [] for cid in channels}
    try:
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.id in payloads:
                payloads[channel.id].append((message.log_time, message.data))
    except CRCValidationError as exc:
        c = exc.record
        ci = next(
            (
                i
                for i in (summary.chunk_indexes if summary is not None else [])
                if (i.message_start_time, i.message_end_time, i.uncompressed_size, i.compressed_size)
                == (c.message_start_time, c.message_end_time, c.uncompressed_size, len(c.data))
            ),
            None,
        )
        ch = ChunkHeader(
            -1 if ci is None else ci.chunk_start_offset,
            0,
            c.message_start_time,
            c.message_end_time,
            c.uncompressed_size,
            c.uncompressed_crc,
            c.compression,
            memoryview(c.data),
            True,
        )
        raise _chunk_error("chunk CRC mismatch", ch, summary, where, exc.expected, exc.actual) from None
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
            if len(data) != dt.itemsize - MESSAGE_HEADER_SIZE:
                raise McapFormatError(
                    "message payload size does not match its schema",
                    where=f"{where} {cd.topic} log_time {log_time}",
                    expected=str(dt.itemsize - MESSAGE_HEADER_SIZE),
                    found=str(len(data)),
                )
            r = np.frombuffer(bytes(MESSAGE_HEADER_SIZE) + data, dtype=dt).copy()
            r["log"] = log_time
            cd.add(r)


def _decode_equal_sized(cd: ChannelData, items: list[tuple[int, bytes]]) -> bool:
    """Decode a channel's messages in one numpy call when they share one size and frame_id length
    (the usual case); False when they do not (the caller decodes them one by one).
    """
    if not items:
        return True
    size = len(items[0][1])
    if size < 16 or any(len(d) != size for _, d in items):
        return False
    frame_len = struct.unpack_from("<I", items[0][1], 12)[0]
    dt = cd.dtype_for(frame_len)
    if dt.itemsize - MESSAGE_HEADER_SIZE != size:
        return False
    pad = bytes(MESSAGE_HEADER_SIZE)
    rec = np.frombuffer(b"".join(pad + d for _, d in items), dtype=dt)
    if not ((rec["frame_len"] == frame_len).all() and (rec["encap"][:, 1] == 1).all()):
        return False
    rec = rec.copy()
    rec["log"] = np.fromiter((t for t, _ in items), dtype=np.uint64, count=len(items))
    cd.add(rec)
    return True


_SESSION_TOPICS = frozenset({TOPIC_IMU, TOPIC_MAG, TOPIC_TRUTH, TOPIC_EXTRA})


class _TopicSet:
    """Topic names to read: exact names, and prefixes (the entries ending in ``/``)."""

    def __init__(self, names: Collection[str]) -> None:
        self.exact = frozenset(n for n in names if not n.endswith("/"))
        self.prefixes = tuple(n for n in names if n.endswith("/"))

    def __contains__(self, topic: object) -> bool:
        return isinstance(topic, str) and (topic in self.exact or topic.startswith(self.prefixes))


def load_channels(
    path: str | os.PathLike[str],
    reader_kind: str,
    topics: frozenset[str] | _TopicSet | None = None,
    *,
    data_section_crc: bool = True,
) -> tuple[dict[str, ChannelData], dict[str, dict], Any]:
    """Decode the ROS 2 channels (only ``topics`` when given) and the metadata of a file
    (``data_section_crc=False``: its summary CRC checked, not its data section's: see
    :func:`read_fused_header`).
    """
    if reader_kind not in ("auto", "fast", "plain"):
        raise McapFormatError("unknown reader", expected="'auto', 'fast' or 'plain'", found=repr(reader_kind))
    where = str(path)
    with open_mcap(path) as f:
        reader, header, summary = read_summary(f, where)
        if header.profile != PROFILE:
            raise McapFormatError(
                "not a ROS 2 MCAP file", where=where, expected="profile 'ros2'", found=repr(header.profile)
            )
        if summary is None:
            raise McapFormatError(
                "MCAP file has no summary (unfinished or cut short); run `omotion recover` on it", where=where
            )
        channels: dict[int, ChannelData] = {}
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            kind = kind_of_schema(schema.name) if schema is not None else None
            if kind is not None and ch.message_encoding == "cdr" and (topics is None or ch.topic in topics):
                channels[cid] = ChannelData(ch.topic, kind, dict(ch.metadata))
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
            reader, _, _ = read_summary(f, where, validate_crcs=True)
            if summary is not None and not summary.chunk_indexes:
                _verify_unindexed_chunks(f, where)
            _read_plain(reader, summary, channels, where)
        # the chunks are checked as they are decoded (naming the chunk); this covers the rest
        verify_file_crcs(f, where, data_section=data_section_crc)
        meta: dict[str, dict] = {}
        f.seek(0)
        for m in reader.iter_metadata():
            meta[m.name] = decode_meta(dict(m.metadata))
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
    with open_mcap(path) as f:
        reader, _, _ = read_summary(f, where)
        verify_file_crcs(f, where)
        f.seek(0)
        try:
            return {m.name: decode_meta(dict(m.metadata)) for m in reader.iter_metadata()}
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


def _build_recording(by_topic: dict[str, ChannelData], meta: dict[str, dict], where: str) -> Recording:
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
            intervals_to_mask(tm["movement_intervals"], n)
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
                kind=FindingKind.ORPHAN_MESSAGES,
                severity="warning",
                message=f"{k} {topic} message(s) at times with no {TOPIC_IMU} sample were dropped "
                "(an IMU chunk of a salvaged file is missing)",
                count=k,
            )
            for topic, k in orphans.items()
        )
        qc = dataclasses.replace(qc, findings=qc.findings + found)
    return Recording(time_ns=t, acc=acc, gyr=gyr, mag=mag, info=info, qc=qc, truth=truth, extra=extra)


def read_session(
    path: str | os.PathLike[str], *, reader: str = "auto", session: str | os.PathLike[str] | None = None
) -> Recording:
    """Read the recording of a ``session.mcap`` (or ``fused.mcap``).

    Parameters
    ----------
    path
        The MCAP file. A fused file by reference (:mod:`omotion.mcap.source`) gives the recording of
        the session it names, verified by its sha256.
    reader
        ``"auto"`` (numpy fast path, plain reader when the file is not laid out for it), ``"fast"``
        (fast path or :class:`~omotion.errors.McapFormatError`), ``"plain"`` (the mcap reader,
        message by message: the slow reference).
    session
        For a fused file by reference: its session file, when not at the recorded place beside it.

    Returns
    -------
    Recording
        ``time_ns`` (N,) int64 from the messages' log_time; ``acc`` (N, 3) m/s²; ``gyr`` (N, 3)
        rad/s; ``mag`` (N, 3) µT (NaN rows where no sample) or None when the file has no
        ``/imu/mag``; ``info`` / ``qc`` from the metadata; ``truth`` and ``extra`` when present.
    """
    by_topic, meta, _ = load_channels(path, reader, _SESSION_TOPICS)
    refuse_multi_sensor(meta, str(path))
    if META_SOURCE in meta and TOPIC_IMU not in by_topic:
        return _source_recording(path, meta, reader, None, session)
    return _build_recording(by_topic, meta, str(path))


def _source_recording(
    path: str | os.PathLike[str],
    meta: dict[str, dict],
    reader: str,
    wanted: _TopicSet | None,
    session: str | os.PathLike[str] | None,
) -> Recording:
    """The recording of the session a fused file by reference names (resolved and verified)."""
    from .source import SourceSession, resolve_source

    where = str(path)
    record = SourceSession.from_dict(meta[META_SOURCE], f"{where}: {META_SOURCE}")
    src = resolve_source(record, path, session)
    topics = frozenset(t for t in _SESSION_TOPICS if wanted is None or t in wanted)
    by_topic, smeta, _ = load_channels(src, reader, topics)
    refuse_multi_sensor(smeta, str(src))
    if TOPIC_IMU not in by_topic:
        raise McapFormatError(
            "the session a fused file references holds no raw samples",
            where=f"{where} -> {src}",
            expected=f"{TOPIC_IMU} in {src.name}",
        )
    return _build_recording(by_topic, smeta, str(src))


def refuse_multi_sensor(meta: dict[str, dict], where: str) -> None:
    """A :class:`McapFormatError` when the file is a multi-sensor session (never take one sensor)."""
    if META_SENSORS in meta:
        names = ", ".join(str(n) for n in meta[META_SENSORS].get("sensors", []))
        raise McapFormatError(
            f"this MCAP is a multi-sensor session (sensors {names}): read it with "
            "omotion.mcap.read_multi_session (omotion calibrate, fuse and run handle every sensor)",
            where=where,
            expected="a one-sensor session",
            found=f"{len(meta[META_SENSORS].get('sensors', []))} sensors",
        )


def read_fused(
    path: str | os.PathLike[str],
    *,
    reader: str = "auto",
    topics: Collection[str] | None = None,
    session: str | os.PathLike[str] | None = None,
) -> FusedSession:
    """Read a ``fused.mcap``: the recording, calibration, calibrated field and every orientation.

    Parameters
    ----------
    path
        The MCAP file (a ``session.mcap`` works too: no calibration, no orientations).
    reader
        As for :func:`read_session`.
    topics
        Read only these topics (default: all): exact names, or prefixes ending in ``/`` (e.g.
        ``"/orientation/"`` for every filter and its state). Chunks of the other topics are not even
        read (nor their CRCs checked). ``/imu/data_raw`` is always read (the recording's time base);
        a topic left out reads as absent (no ``mag_calibrated_ut``, no orientation, no truth ...).
    session
        A fused file by reference (``omotion fuse`` without ``--standalone``) holds no raw topics: they
        are read from the session it was fused from, found beside it by the recorded relative path, or
        here when given (either way refused unless its sha256 is the recorded one);
        ``mag_calibrated_ut`` is then computed from the session's field with the calibration.

    Returns
    -------
    FusedSession
        ``orientations`` maps each filter name to its :class:`~omotion.records.Orientation`
        (``quat`` (N, 4) wxyz sensor → ENU, ``euler_deg`` (N, 3), ``sigma_deg`` / ``cov_rad2`` /
        ``gyro_bias_rad_s`` or None as written, ``flags``, ``diagnostics`` with their dtypes and
        shapes, ``params``); ``mag_calibrated_ut`` (N, 3) µT or None.
    """
    where = str(path)
    if isinstance(topics, str):  # a single name would otherwise be read as its characters
        raise McapFormatError(
            "topics must be a collection of names", where=where, expected="a list", found=repr(topics)
        )
    wanted = None if topics is None else _TopicSet([TOPIC_IMU, *topics])
    by_topic, meta, _ = load_channels(path, reader, wanted)
    refuse_multi_sensor(meta, where)
    if META_SOURCE in meta and TOPIC_IMU not in by_topic:
        rec = _source_recording(path, meta, reader, wanted, session)
        derive = wanted is None or TOPIC_MAG_CAL in wanted
        return build_fused(by_topic, meta, where, recording=rec, derive_mag_calibrated=derive)
    return build_fused(by_topic, meta, where)


def build_fused(
    by_topic: dict[str, ChannelData],
    meta: dict[str, dict],
    where: str,
    *,
    recording: Recording | None = None,
    derive_mag_calibrated: bool = False,
) -> FusedSession:
    """The :class:`FusedSession` of decoded channels (one sensor's topics, without namespace);
    ``recording`` when the raw topics come from elsewhere (a fused file by reference), and then
    ``derive_mag_calibrated`` computes ``mag_calibrated_ut`` from its field with the calibration.
    """
    rec = _build_recording(by_topic, meta, where) if recording is None else recording
    cal = _calibration_of(meta, where)
    mag_cal = None
    if TOPIC_MAG_CAL in by_topic:
        cd = by_topic[TOPIC_MAG_CAL]
        mag_cal = np.full((len(rec), 3), np.nan)
        rows, sel = _align_rows(rec.time_ns, cd.times(), TOPIC_MAG_CAL, {})
        mag_cal[rows] = cd.get("magnetic_field", 3)[sel] / UT_TO_T
    elif derive_mag_calibrated and cal is not None and cal.mag is not None and rec.mag is not None:
        mag_cal = _mag_calibrated_ut(cal, rec.mag)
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


def _calibration_of(meta: dict[str, dict], where: str) -> Calibration | None:
    """The calibration record of a file's metadata, validated as a calibration.json is (the device was
    checked by fuse), or None.
    """
    if META_CALIBRATION not in meta:
        return None
    from ..calibration.io import calibration_from_dict

    return calibration_from_dict(meta[META_CALIBRATION], f"{where}: {META_CALIBRATION}", require_device=False)


@dataclass(frozen=True)
class FusedHeader:
    """What a fused file says about itself without its messages: ``meta`` (every metadata record,
    decoded), ``summary`` (the MCAP summary: channels, message counts, chunk indexes), the session's
    ``info`` and ``qc``, the ``calibration`` (or None) and ``provenance`` as copied into the file.
    """

    meta: dict[str, dict]
    summary: Any
    info: SessionInfo
    qc: QCReport
    calibration: Calibration | None
    provenance: dict[str, Any]


def read_fused_header(path: str | os.PathLike[str], *, data_section_crc: bool = True) -> FusedHeader:
    """The :class:`FusedHeader` of a fused file: its summary and metadata, no chunk read (its
    data-section and summary CRCs checked, as on every read: they cover the metadata). A multi-sensor
    file is read too (its ``omotion.sensors`` record says so; ``info`` etc. are then its defaults).

    ``data_section_crc=False``: the summary CRC only, not the pass over the whole data section (0.12 s
    CPU for a 1-hour file), for a caller that checks the metadata it uses otherwise: a report from
    fuse-time report data (:func:`omotion.mcap.report_cache.load` checks its own sha256 and the digests
    of every other record it uses; when it is not used, the samples are read with every CRC).
    """
    where = str(path)
    _, meta, summary = load_channels(path, "auto", _TopicSet(()), data_section_crc=data_section_crc)
    try:
        info = (
            SessionInfo.from_dict(meta[META_SESSION])
            if META_SESSION in meta
            else SessionInfo(session=Path(where).stem)
        )
        qc = QCReport.from_dict(meta[META_QC]) if META_QC in meta else QCReport()
        return FusedHeader(
            meta, summary, info, qc, _calibration_of(meta, where), dict(meta.get(META_PROVENANCE, {}))
        )
    except Exception:
        if not data_section_crc:  # an unreadable record: a damaged data section says so first
            with open_mcap(path) as f:
                verify_file_crcs(f, where)
        raise


def _derived_orientation(
    name: str, t: np.ndarray, quat: np.ndarray, cov: np.ndarray | None, metadata: dict[str, str]
) -> Orientation:
    """An orientation written without its ``/state`` topic (a filter beside the main one): Euler
    angles from the quaternion, their σ from the covariance (:func:`~omotion.conventions.euler_sigma_deg`),
    yaw and its σ NaN without a heading, ``heading_available`` and ``params`` from the channel
    metadata; no flags, diagnostics nor gyro bias.
    """
    from ..conventions import euler_sigma_deg, quat_to_euler

    md = decode_meta(metadata)
    heading = bool(md.get("heading_available", True))
    eul = quat_to_euler(quat)
    sigma = None
    if cov is not None:
        sigma = euler_sigma_deg(quat, cov, eul)
        if not heading:
            sigma[:, 2] = np.nan
    euler_deg = np.rad2deg(eul)
    if not heading:
        euler_deg[:, 2] = np.nan
    params = md.get("params", {})
    return Orientation(
        filter=name,
        time_ns=t,
        quat=quat,
        euler_deg=euler_deg,
        sigma_deg=sigma,
        cov_rad2=cov,
        heading_available=heading,
        params=params if isinstance(params, dict) else {},
    )


def _mag_calibrated_ut(cal: Calibration, mag_ut: np.ndarray) -> np.ndarray:
    """``/imu/mag_calibrated`` as a self-contained file holds it, from the raw field (N, 3) µT: the
    calibration's own rule (:meth:`~omotion.records.MagCalibration.apply`) on the rows with a sample,
    through tesla and back as the topic stores it (so both forms of a file give the same numbers).
    """
    out = np.full(mag_ut.shape, np.nan)
    rows = ~np.isnan(mag_ut).all(axis=1)
    if cal.mag is not None:
        out[rows] = (cal.mag.apply(mag_ut[rows]) * UT_TO_T) / UT_TO_T
    return out


def _build_orientation(name: str, imu: ChannelData, state: ChannelData | None, where: str) -> Orientation:
    t = imu.times()
    m = len(t)
    quat = xyzw_to_wxyz(imu.get("orientation", 4))
    cov_flat = imu.get("orientation_covariance", 9)
    cov = None if imu.metadata.get("covariance") == "none" else cov_flat.reshape(m, 3, 3)
    if state is None:
        return _derived_orientation(name, t, quat, cov, imu.metadata)
    st = state.times()
    if not np.array_equal(st, t):
        raise McapFormatError(
            "orientation state messages do not match the orientation messages",
            where=f"{where} {state.topic}",
            expected=f"{m} messages at the same times",
            found=f"{len(st)} messages",
        )
    md = decode_meta(state.metadata)
    # float64 whatever the message's encoding (float32 since issue 15, float64 before)
    eul = state.get("euler_deg", 3).astype(np.float64, copy=False)
    sigma = state.get("sigma_deg", 3).astype(np.float64, copy=False) if md.get("has_sigma") else None
    bias = state.get("gyro_bias", 3).astype(np.float64, copy=False) if md.get("has_gyro_bias") else None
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
