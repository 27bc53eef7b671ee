"""Inspect, check and salvage MCAP files: ``session_summary``, ``doctor``, ``recover``.

``doctor`` makes the structural checks of ``mcap doctor`` (header library and profile, schema and
channel references, chunk CRCs and contents, chunk indexes against the chunks, message indexes,
statistics against the data, log-time order within channels, the data-section and summary CRCs,
summary offsets, metadata and attachment indexes). ``recover`` copies every complete record and
chunk of a truncated, unfinished or damaged file into a new, valid file laid out as omotion writes
them, and reports what was recovered and what was lost.

Both walk the file record by record with their own parser (they must work on files the ``mcap``
reader refuses); message records inside chunks are decoded with numpy when a chunk holds one
channel's equal-sized messages, and one by one otherwise.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .._io import atomic_write
from ..errors import McapFormatError, OutputExistsError
from . import mcap_io as _io

__all__ = ["session_summary", "doctor", "recover", "DoctorReport", "DoctorFinding", "RecoverReport"]

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F
_OP_NAMES = {
    1: "Header",
    2: "Footer",
    3: "Schema",
    4: "Channel",
    5: "Message",
    6: "Chunk",
    7: "MessageIndex",
    8: "ChunkIndex",
    9: "Attachment",
    10: "AttachmentIndex",
    11: "Statistics",
    12: "Metadata",
    13: "MetadataIndex",
    14: "SummaryOffset",
    15: "DataEnd",
}
_PROFILES = ("", "ros1", "ros2", "protobuf", "jsonschema", "flatbuffer")

# ------------------------------------------------------------------------------------------------
# Record parsing
# ------------------------------------------------------------------------------------------------


def _parse(op: int, body: bytes | memoryview) -> Any:
    """The mcap.records object of one record body."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import (
        Attachment,
        AttachmentIndex,
        Channel,
        ChunkIndex,
        DataEnd,
        Footer,
        Header,
        Message,
        MessageIndex,
        Metadata,
        MetadataIndex,
        Schema,
        Statistics,
        SummaryOffset,
    )

    s = ReadDataStream(io.BytesIO(bytes(body)))
    cls = {
        OP_HEADER: Header,
        OP_FOOTER: Footer,
        OP_SCHEMA: Schema,
        OP_CHANNEL: Channel,
        OP_MESSAGE_INDEX: MessageIndex,
        OP_CHUNK_INDEX: ChunkIndex,
        OP_ATTACHMENT: Attachment,
        OP_ATTACHMENT_INDEX: AttachmentIndex,
        OP_STATISTICS: Statistics,
        OP_METADATA: Metadata,
        OP_METADATA_INDEX: MetadataIndex,
        OP_SUMMARY_OFFSET: SummaryOffset,
        OP_DATA_END: DataEnd,
    }.get(op)
    if op == OP_MESSAGE:
        return Message.read(s, len(body))
    if cls is None:
        return None
    return cls.read(s)


def _message_index(body: bytes | memoryview) -> tuple[int, np.ndarray]:
    """(channel id, (n, 2) uint64 [log_time, offset]) of a MessageIndex record body (numpy)."""
    channel, length = struct.unpack_from("<HI", body, 0)
    if 6 + length > len(body) or length % 16:
        raise ValueError(f"message index records length {length} does not fit the record")
    return channel, np.frombuffer(body, dtype="<u8", count=length // 8, offset=6).reshape(-1, 2)


@dataclass
class _ChunkInfo:
    offset: int
    length: int
    start: int
    end: int
    usize: int
    crc: int
    compression: str
    data: memoryview  # compressed records (may be short when the file is truncated)
    complete: bool


def _parse_chunk(buf: memoryview, pos: int, end: int) -> _ChunkInfo:
    """Chunk header fields at ``pos`` (record start); ``end`` = record end (may exceed the buffer)."""
    start, stop, usize, crc = struct.unpack_from("<QQQI", buf, pos + 9)
    clen = struct.unpack_from("<I", buf, pos + 37)[0]
    compression = bytes(buf[pos + 41 : pos + 41 + clen]).decode("utf-8", "replace")
    dlen = struct.unpack_from("<Q", buf, pos + 41 + clen)[0]
    d0 = pos + 49 + clen
    data = buf[d0 : min(d0 + dlen, len(buf))]
    return _ChunkInfo(
        pos,
        end - pos,
        start,
        stop,
        usize,
        crc,
        compression,
        data,
        complete=d0 + dlen <= len(buf) and d0 + dlen == end,
    )


def _decompress(ch: _ChunkInfo) -> bytes:
    """The chunk's records; a prefix when the chunk was cut short (zstd/lz4 streaming)."""
    if ch.compression == "":
        return bytes(ch.data)
    if ch.compression == "zstd":
        import zstandard

        if ch.complete:
            return zstandard.ZstdDecompressor().decompress(bytes(ch.data), max_output_size=ch.usize)
        out = io.BytesIO()
        dobj = zstandard.ZstdDecompressor().decompressobj()
        try:
            out.write(dobj.decompress(bytes(ch.data)))
        except zstandard.ZstdError:
            pass
        return out.getvalue()
    if ch.compression == "lz4":
        import lz4.frame

        if ch.complete:
            return lz4.frame.decompress(bytes(ch.data))
        d = lz4.frame.LZ4FrameDecompressor()
        try:
            return d.decompress(bytes(ch.data))
        except RuntimeError:
            return b""
    raise McapFormatError(
        "unsupported chunk compression", expected="zstd, lz4 or none", found=repr(ch.compression)
    )


@dataclass
class _ChunkContent:
    channel: np.ndarray  # (n,) uint16
    log_time: np.ndarray  # (n,) uint64
    offset: np.ndarray  # (n,) uint64, record offsets in the decompressed chunk
    size: np.ndarray  # (n,) record sizes
    others: list[tuple[int, int, Any]]  # (opcode, offset, parsed) schema/channel records
    tail: int  # bytes after the last complete record (0 for a sound chunk)
    uniform_size: int | None  # record size when every record is a message of one size


def _chunk_content(buf: bytes) -> _ChunkContent:
    """The records inside a decompressed chunk (numpy when uniform, one by one otherwise)."""
    if len(buf) >= 9 and buf[0] == OP_MESSAGE:
        size = 9 + struct.unpack_from("<Q", buf, 1)[0]
        if size >= 31:
            n = len(buf) // size
            dt = np.dtype(
                {
                    "names": ["op", "len", "ch", "log"],
                    "formats": ["u1", "<u8", "<u2", "<u8"],
                    "offsets": [0, 1, 9, 15],
                    "itemsize": size,
                }
            )
            rec = np.frombuffer(buf, dtype=dt, count=n)
            if (rec["op"] == OP_MESSAGE).all() and (rec["len"] == size - 9).all():
                tail = len(buf) - n * size
                return _ChunkContent(
                    rec["ch"].copy(),
                    rec["log"].copy(),
                    np.arange(n, dtype=np.uint64) * np.uint64(size),
                    np.full(n, size, dtype=np.uint64),
                    [],
                    tail,
                    size if not tail else None,
                )
    chans: list[int] = []
    times: list[int] = []
    offs: list[int] = []
    sizes: list[int] = []
    others: list[tuple[int, int, Any]] = []
    pos = 0
    mv = memoryview(buf)
    while pos + 9 <= len(buf):
        op = buf[pos]
        length = struct.unpack_from("<Q", buf, pos + 1)[0]
        end = pos + 9 + length
        if end > len(buf):
            break
        if op == OP_MESSAGE and length >= 22:
            ch, _seq, lt = struct.unpack_from("<HIQ", buf, pos + 9)
            chans.append(ch)
            times.append(lt)
            offs.append(pos)
            sizes.append(end - pos)
        else:
            try:
                others.append((op, pos, _parse(op, mv[pos + 9 : end])))
            except Exception:  # a damaged record inside a chunk: reported by the caller via tail
                break
        pos = end
    return _ChunkContent(
        np.array(chans, dtype=np.uint16),
        np.array(times, dtype=np.uint64),
        np.array(offs, dtype=np.uint64),
        np.array(sizes, dtype=np.uint64),
        others,
        len(buf) - pos,
        None,
    )


def _messages_only(raw: bytes, content: _ChunkContent) -> tuple[bytes, np.ndarray]:
    """The message records of a chunk, back to back (schema/channel records and any cut-off tail
    left out), and their new offsets."""
    if content.uniform_size is None and not content.others and len(content.offset):
        stop = int(content.offset[-1] + content.size[-1])
        if stop == int(content.size.sum()):  # already back to back from offset 0
            return raw[:stop], content.offset
    if not content.others and content.uniform_size is not None:
        return raw, content.offset
    recs = b"".join(raw[int(o) : int(o + z)] for o, z in zip(content.offset, content.size, strict=True))
    return recs, np.concatenate([[0], np.cumsum(content.size)[:-1]]).astype(np.uint64)


def _records(buf: memoryview, pos: int) -> Iterator[tuple[int, int, int]]:
    """(opcode, start, end) of each record from ``pos``; stops at the footer or at the first record
    that runs past the end of the buffer (yielded with end > len(buf))."""
    n = len(buf)
    while pos < n:
        if pos + 9 > n:
            yield -1, pos, n + 1
            return
        op = buf[pos]
        length = struct.unpack_from("<Q", buf, pos + 1)[0]
        end = pos + 9 + length
        yield op, pos, end
        if end > n or op == OP_FOOTER:
            return
        pos = end


# ------------------------------------------------------------------------------------------------
# doctor
# ------------------------------------------------------------------------------------------------

CHECKS = (
    "magic",
    "header",
    "records",
    "schemas_channels",
    "chunks",
    "message_indexes",
    "log_time_order",
    "data_crc",
    "summary",
    "chunk_indexes",
    "statistics",
    "metadata_attachments",
)


@dataclass(frozen=True)
class DoctorFinding:
    """One problem ``doctor`` found. ``offset``: byte offset in the file of the record concerned."""

    check: str
    severity: Literal["error", "warning"]
    message: str
    offset: int | None = None

    def __str__(self) -> str:
        at = f" (offset {self.offset})" if self.offset is not None else ""
        return f"{self.severity}: [{self.check}] {self.message}{at}"


@dataclass(frozen=True)
class DoctorReport:
    """The result of :func:`doctor`: every check with its verdict, every finding, some counts."""

    path: str
    findings: tuple[DoctorFinding, ...]
    counts: dict[str, int] = field(default_factory=dict)
    header: dict[str, str] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when no check failed (warnings allowed)."""
        return not any(f.severity == "error" for f in self.findings)

    def verdict(self, check: str) -> str:
        sev = {f.severity for f in self.findings if f.check == check}
        return "fail" if "error" in sev else ("warn" if "warning" in sev else "pass")

    @property
    def checks(self) -> dict[str, str]:
        return {c: self.verdict(c) for c in CHECKS}

    def errors(self, check: str | None = None) -> list[DoctorFinding]:
        return [f for f in self.findings if f.severity == "error" and (check is None or f.check == check)]

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": Path(self.path).name,
            "ok": self.ok,
            "checks": self.checks,
            "counts": dict(self.counts),
            "header": dict(self.header),
            "findings": [dataclasses.asdict(f) for f in self.findings],
        }


class _Doctor:
    MAX_PER_CHECK = 20

    def __init__(self, path: Path) -> None:
        self.path = path
        self.findings: list[DoctorFinding] = []
        self._per_check: dict[tuple[str, str], int] = {}

    def add(self, check: str, severity: Literal["error", "warning"], message: str, offset: int | None = None):
        k = (check, severity)
        self._per_check[k] = self._per_check.get(k, 0) + 1
        if self._per_check[k] <= self.MAX_PER_CHECK:
            self.findings.append(DoctorFinding(check, severity, message, offset))
        elif self._per_check[k] == self.MAX_PER_CHECK + 1:
            self.findings.append(DoctorFinding(check, severity, "further findings of this check not listed"))

    def err(self, check: str, message: str, offset: int | None = None) -> None:
        self.add(check, "error", message, offset)

    def warn(self, check: str, message: str, offset: int | None = None) -> None:
        self.add(check, "warning", message, offset)


def doctor(path: str | os.PathLike[str]) -> DoctorReport:
    """Check the structure of an MCAP file as ``mcap doctor`` does.

    Returns
    -------
    DoctorReport
        ``ok`` is False when any check failed; ``findings`` say what, where (byte offset), and what
        was expected.
    """
    p = Path(path)
    if not p.is_file():
        raise McapFormatError("file not found", where=str(p), expected="an MCAP file")
    data = p.read_bytes()
    buf = memoryview(data)
    d = _Doctor(p)
    counts: dict[str, int] = {
        "bytes": len(data),
        "messages": 0,
        "chunks": 0,
        "schemas": 0,
        "channels": 0,
        "metadata": 0,
        "attachments": 0,
    }
    header: dict[str, str] = {}

    def report() -> DoctorReport:
        return DoctorReport(str(p), tuple(d.findings), counts, header)

    if data[:8] != _io.MAGIC:
        d.err("magic", f"file does not start with the MCAP magic (found {data[:8]!r})", 0)
        return report()
    if len(data) < 16 or data[-8:] != _io.MAGIC:
        d.err(
            "magic",
            "file does not end with the MCAP magic: truncated or unfinished (`omotion recover` salvages it)",
            len(data),
        )

    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    msg_counts: dict[int, int] = {}
    last_time: dict[int, int] = {}
    t_min: int | None = None
    t_max = 0
    chunks: dict[int, tuple[_ChunkInfo, dict[int, list[tuple[np.ndarray, np.ndarray]]]]] = {}
    mi_after: dict[int, dict[int, tuple[int, int]]] = {}  # chunk offset -> channel -> (mi offset, length)
    last_chunk: int | None = None
    metadata_at: dict[int, tuple[str, int]] = {}
    attachments_at: dict[int, Any] = {}
    summary_recs: list[tuple[int, int, int, Any]] = []
    footer: tuple[int, Any] | None = None
    data_end_at: int | None = None
    in_summary = False
    first = True

    def check_messages(ch_ids: np.ndarray, times: np.ndarray, where: int) -> None:
        nonlocal t_min, t_max
        if not len(ch_ids):
            return
        for cid in np.unique(ch_ids):
            cid = int(cid)
            sel = ch_ids == cid
            tt = times[sel]
            if cid not in channels:
                d.err("schemas_channels", f"message on channel {cid}, which is not defined before it", where)
            msg_counts[cid] = msg_counts.get(cid, 0) + int(sel.sum())
            prev = last_time.get(cid)
            back = np.flatnonzero(np.diff(tt.astype(np.int64)) < 0) if len(tt) > 1 else []
            if (prev is not None and int(tt[0]) < prev) or len(back):
                topic = channels[cid].topic if cid in channels else str(cid)
                d.err("log_time_order", f"log_time goes backwards on channel {cid} ({topic})", where)
            last_time[cid] = int(tt[-1])
        t_min = int(times.min()) if t_min is None else min(t_min, int(times.min()))
        t_max = max(t_max, int(times.max()))
        counts["messages"] += len(ch_ids)

    def add_schema(s: Any, at: int) -> None:
        if s.id == 0:
            d.err("schemas_channels", "schema with the reserved id 0", at)
        old = schemas.get(s.id)
        if old is not None and (old.name, old.encoding, old.data) != (s.name, s.encoding, s.data):
            d.err("schemas_channels", f"schema {s.id} defined twice with different content", at)
        schemas[s.id] = s

    def add_channel(c: Any, at: int) -> None:
        if c.schema_id != 0 and c.schema_id not in schemas:
            d.err(
                "schemas_channels",
                f"channel {c.id} ({c.topic}) references schema {c.schema_id}, which is not defined before it",
                at,
            )
        old = channels.get(c.id)
        if old is not None and (old.topic, old.schema_id, old.message_encoding) != (
            c.topic,
            c.schema_id,
            c.message_encoding,
        ):
            d.err("schemas_channels", f"channel {c.id} defined twice with different content", at)
        channels[c.id] = c

    for op, start, end in _records(buf, 8):
        if end > len(data):
            what = _OP_NAMES.get(op, f"opcode {op:#x}") if op >= 0 else "record header"
            d.err("records", f"file ends inside a {what} record (needs {end - len(data)} more bytes)", start)
            break
        body = buf[start + 9 : end]
        if first:
            first = False
            if op != OP_HEADER:
                d.err("header", f"first record is {_OP_NAMES.get(op, hex(op))}, expected Header", start)
            else:
                try:
                    h = _parse(op, body)
                except (struct.error, UnicodeDecodeError, ValueError, EOFError) as exc:
                    d.err("header", f"malformed Header record: {exc}", start)
                    continue
                header = {"profile": h.profile, "library": h.library}
                if h.profile not in _PROFILES:
                    d.warn("header", f"profile {h.profile!r} is not a well-known profile", start)
                elif h.profile != _io.PROFILE:
                    d.warn("header", f"profile {h.profile!r}, omotion writes 'ros2'", start)
                if not h.library:
                    d.warn("header", "header library is empty", start)
                elif not h.library.startswith("omotion/"):
                    d.warn("header", f"library {h.library!r}: not written by omotion", start)
                continue
        try:
            if op in (OP_MESSAGE_INDEX,) and last_chunk is not None and not in_summary:
                mi_channel, recs = _message_index(body)
                run = mi_after.setdefault(last_chunk, {})
                run[mi_channel] = (start, end - start)
                chunk, found = chunks[last_chunk]
                actual = found.get(mi_channel)
                if actual is None or not (
                    np.array_equal(recs[:, 0], actual[0]) and np.array_equal(recs[:, 1], actual[1])
                ):
                    d.err(
                        "message_indexes",
                        f"message index of channel {mi_channel} does not match the "
                        f"messages of the chunk at {last_chunk}",
                        start,
                    )
                continue
            if in_summary:
                if op == OP_FOOTER:
                    footer = (start, _parse(op, body))
                else:
                    summary_recs.append((op, start, end, _parse(op, body)))
                continue
            if op == OP_SCHEMA:
                add_schema(_parse(op, body), start)
            elif op == OP_CHANNEL:
                add_channel(_parse(op, body), start)
            elif op == OP_MESSAGE:
                m = _parse(op, body)
                check_messages(np.array([m.channel_id]), np.array([m.log_time], dtype=np.uint64), start)
            elif op == OP_CHUNK:
                counts["chunks"] += 1
                last_chunk = start
                ch = _parse_chunk(buf, start, end)
                found: dict[int, tuple[np.ndarray, np.ndarray]] = {}
                chunks[start] = (ch, found)
                try:
                    raw = _decompress(ch)
                except Exception as exc:
                    d.err("chunks", f"chunk does not decompress ({ch.compression}): {exc}", start)
                    continue
                if len(raw) != ch.usize:
                    d.err("chunks", f"chunk decompresses to {len(raw)} bytes, header says {ch.usize}", start)
                if ch.crc != 0 and zlib.crc32(raw) != ch.crc:
                    d.err(
                        "chunks",
                        f"chunk CRC mismatch: stored {ch.crc:#010x}, computed {zlib.crc32(raw):#010x}",
                        start,
                    )
                    continue
                content = _chunk_content(raw)
                if content.tail:
                    d.err(
                        "chunks", f"chunk records end {content.tail} bytes before the chunk data does", start
                    )
                for rop, _off, rec in content.others:
                    if rop == OP_SCHEMA:
                        add_schema(rec, start)
                    elif rop == OP_CHANNEL:
                        add_channel(rec, start)
                    else:
                        d.err("chunks", f"{_OP_NAMES.get(rop, hex(rop))} record inside a chunk", start)
                if len(content.log_time):
                    lo, hi = int(content.log_time.min()), int(content.log_time.max())
                    if (lo, hi) != (ch.start, ch.end):
                        d.err(
                            "chunks",
                            f"chunk header times [{ch.start}, {ch.end}] differ from its messages' "
                            f"[{lo}, {hi}]",
                            start,
                        )
                    if lo < t_max:  # valid MCAP (indexed readers merge), but `mcap doctor` warns
                        counts["chunks_overlapping_earlier"] = counts.get("chunks_overlapping_earlier", 0) + 1
                check_messages(content.channel, content.log_time, start)
                for cid in np.unique(content.channel):
                    sel = content.channel == cid
                    found[int(cid)] = (content.log_time[sel], content.offset[sel])
            elif op == OP_ATTACHMENT:
                counts["attachments"] += 1
                a = _parse(op, body)
                attachments_at[start] = (a, end - start)
                stored = struct.unpack_from("<I", body, len(body) - 4)[0]
                if stored != 0 and zlib.crc32(body[:-4]) != stored:
                    d.err("metadata_attachments", f"attachment {a.name!r} CRC mismatch", start)
            elif op == OP_METADATA:
                counts["metadata"] += 1
                m = _parse(op, body)
                metadata_at[start] = (m.name, end - start)
            elif op == OP_DATA_END:
                data_end_at = start
                de = _parse(op, body)
                if de.data_section_crc != 0 and zlib.crc32(buf[:start]) != de.data_section_crc:
                    d.err(
                        "data_crc",
                        f"data section CRC mismatch: stored {de.data_section_crc:#010x}, "
                        f"computed {zlib.crc32(buf[:start]):#010x}",
                        start,
                    )
                in_summary = True
            elif op == OP_FOOTER:
                footer = (start, _parse(op, body))
                d.err("summary", "footer without a DataEnd record before it", start)
            elif op in (OP_HEADER,):
                d.err("records", "second Header record", start)
            elif op in (
                OP_CHUNK_INDEX,
                OP_STATISTICS,
                OP_SUMMARY_OFFSET,
                OP_ATTACHMENT_INDEX,
                OP_METADATA_INDEX,
                OP_MESSAGE_INDEX,
            ):
                d.err("records", f"{_OP_NAMES[op]} record in the data section", start)
            else:
                d.warn("records", f"unknown opcode {op:#x} skipped", start)
        except (struct.error, UnicodeDecodeError, ValueError, EOFError, IndexError) as exc:
            d.err("records", f"malformed {_OP_NAMES.get(op, hex(op))} record: {exc}", start)
    counts["schemas"] = len(schemas)
    counts["channels"] = len(channels)

    if data_end_at is None:
        d.err("summary", "no DataEnd record: the file is unfinished or truncated")
    if footer is None:
        d.err("summary", "no Footer record: the file is unfinished or truncated")
    else:
        _check_summary(
            d,
            buf,
            footer,
            summary_recs,
            data_end_at,
            schemas,
            channels,
            chunks,
            mi_after,
            metadata_at,
            attachments_at,
            counts,
            msg_counts,
            (t_min, t_max),
        )
    return report()


def _check_summary(
    d: _Doctor,
    buf: memoryview,
    footer: tuple[int, Any],
    summary_recs: list,
    data_end_at: int | None,
    schemas: dict,
    channels: dict,
    chunks: dict,
    mi_after: dict,
    metadata_at: dict,
    attachments_at: dict,
    counts: dict,
    msg_counts: dict,
    trange: tuple[int | None, int],
) -> None:
    fpos, f = footer
    first_summary = summary_recs[0][1] if summary_recs else 0
    if summary_recs and f.summary_start != first_summary:
        d.err("summary", f"footer summary_start {f.summary_start}, summary begins at {first_summary}", fpos)
    if not summary_recs and f.summary_start not in (0, fpos):
        d.err("summary", f"footer summary_start {f.summary_start} but there is no summary", fpos)
    offsets = [r for r in summary_recs if r[0] == OP_SUMMARY_OFFSET]
    if offsets and f.summary_offset_start != offsets[0][1]:
        d.err(
            "summary",
            f"footer summary_offset_start {f.summary_offset_start}, summary offsets begin at {offsets[0][1]}",
            fpos,
        )
    if f.summary_crc != 0 and f.summary_start:
        crc = zlib.crc32(buf[f.summary_start : fpos + 9 + 16])
        if crc != f.summary_crc:
            d.err(
                "summary", f"summary CRC mismatch: stored {f.summary_crc:#010x}, computed {crc:#010x}", fpos
            )
    by_start = {r[1]: r for r in summary_recs}
    for _, at, _, so in offsets:
        s, e = so.group_start, so.group_start + so.group_length
        pos = s
        ok = s in by_start
        while ok and pos < e:
            r = by_start.get(pos)
            if r is None or r[0] != so.group_opcode:
                ok = False
                break
            pos = r[2]
        if not ok or pos != e:
            d.err(
                "summary",
                f"summary offset for {_OP_NAMES.get(so.group_opcode, so.group_opcode)} records "
                f"[{s}, {e}) does not cover a group of them",
                at,
            )
    summary_channels = {r.id for op, _, _, r in summary_recs if op == OP_CHANNEL}
    summary_schemas = {r.id for op, _, _, r in summary_recs if op == OP_SCHEMA}
    if summary_channels or summary_schemas:
        used = {c for _, found in chunks.values() for c in found}
        for cid in sorted(used - summary_channels):
            d.err(
                "schemas_channels", f"channel {cid} has messages in indexed chunks but is not in the summary"
            )
        for sid in sorted({channels[c].schema_id for c in used if c in channels} - summary_schemas - {0}):
            d.err("schemas_channels", f"schema {sid} is used by messages but is not in the summary")
    for op, at, _, r in summary_recs:
        if op == OP_SCHEMA and (r.id not in schemas or schemas[r.id].data != r.data):
            d.err("schemas_channels", f"summary schema {r.id} differs from the data section", at)
        if op == OP_CHANNEL and (r.id not in channels or channels[r.id].topic != r.topic):
            d.err("schemas_channels", f"summary channel {r.id} differs from the data section", at)
    # chunk indexes vs chunks
    cis = [(at, r) for op, at, _, r in summary_recs if op == OP_CHUNK_INDEX]
    indexed = set()
    for at, ci in cis:
        ch = chunks.get(ci.chunk_start_offset)
        indexed.add(ci.chunk_start_offset)
        if ch is None:
            d.err(
                "chunk_indexes",
                f"chunk index points at offset {ci.chunk_start_offset}, where there is no chunk",
                at,
            )
            continue
        c, found = ch
        problems = []
        if ci.chunk_length != c.length:
            problems.append(f"chunk_length {ci.chunk_length} != {c.length}")
        if (ci.message_start_time, ci.message_end_time) != (c.start, c.end):
            problems.append(f"times [{ci.message_start_time}, {ci.message_end_time}] != [{c.start}, {c.end}]")
        if ci.compression != c.compression:
            problems.append(f"compression {ci.compression!r} != {c.compression!r}")
        if ci.uncompressed_size != c.usize or ci.compressed_size != len(c.data):
            problems.append("sizes differ")
        run = mi_after.get(ci.chunk_start_offset, {})
        if {k: v[0] for k, v in run.items()} != dict(ci.message_index_offsets):
            problems.append("message_index_offsets do not point at the chunk's message indexes")
        if ci.message_index_length != sum(v[1] for v in run.values()):
            problems.append(
                f"message_index_length {ci.message_index_length} != {sum(v[1] for v in run.values())}"
            )
        if problems:
            d.err(
                "chunk_indexes",
                f"chunk index of the chunk at {ci.chunk_start_offset}: " + "; ".join(problems),
                at,
            )
    for off in chunks:
        if cis and off not in indexed:
            d.err("chunk_indexes", "chunk without a chunk index", off)
    if not cis and chunks:
        d.warn("chunk_indexes", "no chunk indexes in the summary (readers must scan the file)")
    # statistics
    stats = [(at, r) for op, at, _, r in summary_recs if op == OP_STATISTICS]
    if not stats:
        d.warn("statistics", "no Statistics record")
    for at, s in stats:
        t_min, t_max = trange
        expect = {
            "message_count": counts["messages"],
            "schema_count": len(schemas),
            "channel_count": len(channels),
            "chunk_count": counts["chunks"],
            "metadata_count": counts["metadata"],
            "attachment_count": counts["attachments"],
            "message_start_time": t_min or 0,
            "message_end_time": t_max if t_min is not None else 0,
        }
        for k, v in expect.items():
            if getattr(s, k) != v:
                d.err("statistics", f"statistics {k} = {getattr(s, k)}, the data has {v}", at)
        stated = {int(k): int(v) for k, v in s.channel_message_counts.items() if v}
        actual = {k: v for k, v in msg_counts.items() if v}
        if stated != actual:
            diff = sorted(set(stated) | set(actual))
            parts = [
                f"channel {c}: {stated.get(c, 0)} stated, {actual.get(c, 0)} found"
                for c in diff
                if stated.get(c, 0) != actual.get(c, 0)
            ]
            d.err("statistics", "channel message counts differ: " + "; ".join(parts[:5]), at)
    # metadata and attachment indexes
    for op, at, _, r in summary_recs:
        if op == OP_METADATA_INDEX:
            m = metadata_at.get(r.offset)
            if m is None or m != (r.name, r.length):
                d.err(
                    "metadata_attachments",
                    f"metadata index {r.name!r} does not point at that metadata record",
                    at,
                )
        elif op == OP_ATTACHMENT_INDEX:
            a = attachments_at.get(r.offset)
            if a is None or a[0].name != r.name or a[1] != r.length or len(a[0].data) != r.data_size:
                d.err(
                    "metadata_attachments",
                    f"attachment index {r.name!r} does not point at that attachment",
                    at,
                )
    if data_end_at is not None and summary_recs and summary_recs[0][1] < data_end_at:
        d.err("summary", "summary section before DataEnd", summary_recs[0][1])


# ------------------------------------------------------------------------------------------------
# recover
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RecoverReport:
    """What :func:`recover` salvaged.

    ``messages_lost`` counts the messages known to be lost (damaged chunks whose message indexes
    survived, the cut-off part of a chunk of equal-sized messages, the shortfall against a surviving
    Statistics record); ``lost_exact`` says whether that count is complete (False when data past the
    damage could have held messages nobody can count); ``data_intact``: no damaged chunk, the data
    section not cut inside a record, no message dropped. ``status``: ``complete`` (nothing lost),
    ``partial`` (something lost), ``nothing`` (no message recovered; no output written).
    """

    source: str
    output: str | None
    messages_recovered: int
    messages_lost: int
    lost_exact: bool
    chunks_recovered: int
    chunks_damaged: int
    bytes_unreadable: int
    data_intact: bool
    ended_cleanly: bool
    per_topic: dict[str, int] = field(default_factory=dict)
    notes: tuple[str, ...] = ()

    @property
    def status(self) -> str:
        if self.messages_recovered == 0:
            return "nothing"
        if self.messages_lost or not self.data_intact:
            return "partial"
        return "complete"

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["source"] = Path(self.source).name
        d["output"] = Path(self.output).name if self.output else None
        d["status"] = self.status
        d["notes"] = list(self.notes)
        return d


def recover(
    broken: str | os.PathLike[str], fixed: str | os.PathLike[str], *, overwrite: bool = False
) -> RecoverReport:
    """Salvage every complete record and chunk of a damaged MCAP file into a new valid file.

    Schemas, channels, metadata and attachments are kept; each sound chunk becomes a chunk of the
    output (its messages unchanged); messages of a chunk cut short are kept up to the last complete
    one; chunks that fail their CRC or do not decompress are dropped and counted. The output has
    fresh message indexes, statistics and summary. No output is written when nothing is recovered
    (:class:`~omotion.errors.McapFormatError`).
    """
    src = Path(broken)
    out = Path(fixed)
    if not src.is_file():
        raise McapFormatError("file not found", where=str(src), expected="an MCAP file")
    if out.exists() and not overwrite:
        raise OutputExistsError("output exists (use overwrite to replace it)", where=str(out))
    if out.resolve() == src.resolve():
        raise McapFormatError(
            "recover writes a new file", where=str(out), expected="an output path other than the input"
        )
    data = src.read_bytes()
    buf = memoryview(data)
    if data[:8] != _io.MAGIC:
        raise McapFormatError(
            "nothing recoverable: not an MCAP file",
            where=str(src),
            expected="the MCAP magic",
            found=repr(data[:8]),
        )
    notes: list[str] = []
    header = None
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    metadata: list[Any] = []
    attachments: list[Any] = []
    # (records or a callable returning them, channel ids, log times, record offsets) per output chunk
    pieces: list[tuple[Any, np.ndarray, np.ndarray, np.ndarray]] = []
    loose: list[bytes] = []  # message records outside chunks, flushed into chunks in order
    lost = 0
    lost_exact = True
    damaged = 0
    recovered_chunks = 0
    unreadable = 0
    ended = False
    stats = None
    pending_lost_chunk = pending_counted = False  # a damaged chunk whose message indexes tell its count
    in_summary = False
    data_cut = False
    pos_end = 8

    def flush_loose() -> None:
        if not loose:
            return
        recs = b"".join(loose)
        content = _chunk_content(recs)
        pieces.append((recs, content.channel, content.log_time, content.offset))
        loose.clear()

    def take_definitions(content: _ChunkContent) -> None:
        """Keep the first definition of each schema and channel found inside a chunk."""
        for rop, _o, rec in content.others:
            if rop == OP_SCHEMA:
                schemas.setdefault(rec.id, rec)
            elif rop == OP_CHANNEL:
                channels.setdefault(rec.id, rec)

    for op, start, end in _records(buf, 8):
        if end > len(data) and in_summary:
            notes.append(f"the summary is cut short at offset {start}; the data section is intact (rebuilt)")
            break
        if end > len(data):
            unreadable = len(data) - start
            data_cut = True
            if op == OP_CHUNK and start + 49 <= len(data):
                try:
                    ch = _parse_chunk(buf, start, end)
                    raw = _decompress(ch)
                    content = _chunk_content(raw)
                    keep = len(content.log_time)
                    take_definitions(content)
                    if keep:
                        flush_loose()
                        recs, off = _messages_only(raw, content)
                        pieces.append((recs, content.channel, content.log_time, off))
                        notes.append(f"kept {keep} messages of the chunk cut short at offset {start}")
                    if content.uniform_size or (keep and len(np.unique(content.size)) == 1):
                        size = int(content.size[0]) if keep else 0
                        total = ch.usize // size if size else 0
                        lost += max(total - keep, 0)
                    else:
                        lost_exact = False
                except (struct.error, McapFormatError, ValueError):
                    lost_exact = False
            else:
                lost_exact = False
            notes.append(f"file ends inside a record at offset {start}: the rest is lost")
            break
        pos_end = end
        body = buf[start + 9 : end]
        try:
            if in_summary:
                if op == OP_STATISTICS:
                    stats = _parse(op, body)
                if op == OP_FOOTER:
                    ended = True
                continue
            if op == OP_MESSAGE_INDEX:
                if pending_lost_chunk:
                    lost += len(_message_index(body)[1])
                    pending_counted = True
                continue
            if pending_lost_chunk:
                pending_lost_chunk = False
                lost_exact = lost_exact and pending_counted
            if op == OP_HEADER:
                header = _parse(op, body)
            elif op == OP_SCHEMA:
                s = _parse(op, body)
                schemas.setdefault(s.id, s)
            elif op == OP_CHANNEL:
                c = _parse(op, body)
                channels.setdefault(c.id, c)
            elif op == OP_MESSAGE:
                loose.append(bytes(buf[start:end]))
            elif op == OP_CHUNK:
                ch = _parse_chunk(buf, start, end)
                try:
                    raw = _decompress(ch)
                    good = len(raw) == ch.usize and (ch.crc == 0 or zlib.crc32(raw) == ch.crc)
                except Exception:
                    good = False
                if not good:
                    damaged += 1
                    pending_lost_chunk, pending_counted = True, False  # its message indexes may follow
                    notes.append(f"chunk at offset {start} is damaged (CRC or decompression): dropped")
                    continue
                content = _chunk_content(raw)
                take_definitions(content)
                flush_loose()
                if len(content.log_time):
                    if content.others:
                        recs, off = _messages_only(raw, content)
                        pieces.append((recs, content.channel, content.log_time, off))
                    else:  # decompressed again when written: memory stays one chunk, not the file
                        pieces.append(
                            (
                                functools.partial(_decompress, ch),
                                content.channel,
                                content.log_time,
                                content.offset,
                            )
                        )
                del raw
                recovered_chunks += 1
            elif op == OP_METADATA:
                metadata.append(_parse(op, body))
            elif op == OP_ATTACHMENT:
                a = _parse(op, body)
                stored = struct.unpack_from("<I", body, len(body) - 4)[0]
                if stored == 0 or zlib.crc32(body[:-4]) == stored:
                    attachments.append(a)
                else:
                    notes.append(f"attachment {a.name!r} fails its CRC: dropped")
            elif op == OP_DATA_END:
                in_summary = True
            elif op == OP_FOOTER:
                ended = True
        except (struct.error, UnicodeDecodeError, ValueError, EOFError, IndexError) as exc:
            if in_summary:
                notes.append(f"malformed summary record at offset {start}; the data section is intact")
                break
            unreadable = len(data) - start
            data_cut = True
            lost_exact = False
            notes.append(
                f"malformed {_OP_NAMES.get(op, hex(op))} record at offset {start} ({exc}): stopped there"
            )
            break
    flush_loose()
    if pending_lost_chunk and not pending_counted:
        lost_exact = False
    if not in_summary and not unreadable and pos_end == len(data):
        notes.append(
            "the file ends on a record boundary without DataEnd (unfinished): everything written "
            "was recovered; anything never written is unknown"
        )
    n_rec = int(sum(len(p[1]) for p in pieces))
    # messages on channels that were never defined cannot be written
    known = np.array(sorted(channels), dtype=np.uint16)
    dropped = 0
    for i, (recs, chn, lt, off) in enumerate(pieces):
        ok = np.isin(chn, known)
        if not ok.all():
            recs = recs() if callable(recs) else recs
            dropped += int((~ok).sum())
            sizes = np.diff(np.append(off, len(recs))).astype(np.int64)
            keep = np.flatnonzero(ok)
            new = b"".join(recs[int(off[j]) : int(off[j]) + int(sizes[j])] for j in keep)
            pieces[i] = (
                new,
                chn[keep],
                lt[keep],
                np.concatenate([[0], np.cumsum(sizes[keep])[:-1]]).astype(np.uint64),
            )
    if dropped:
        notes.append(f"{dropped} messages on channels whose definition was lost: dropped")
        lost += dropped
        n_rec -= dropped
    if stats is not None:
        lost = max(lost, int(stats.message_count) - n_rec)
        lost_exact = True
    if header is None:
        raise McapFormatError("nothing recoverable: no readable Header record", where=str(src))
    if n_rec == 0:
        raise McapFormatError(
            "nothing recoverable: no complete message in the file",
            where=str(src),
            found=f"{len(data)} bytes, {damaged} damaged chunk(s)",
        )
    out.parent.mkdir(parents=True, exist_ok=True)
    per_topic: dict[str, int] = {}
    with atomic_write(out, "wb", buffering=1 << 20) as fh:
        w = _io._McapWriter(fh)
        try:
            w.start(profile=header.profile, library=header.library or _io.LIBRARY)
            for sid, s in sorted(schemas.items()):
                w.add_schema(s.name, s.encoding, s.data, schema_id=sid)
            for cid, c in sorted(channels.items()):
                w.add_channel(c.topic, c.schema_id, dict(c.metadata), c.message_encoding, channel_id=cid)
            for m in metadata:
                w.add_metadata(m.name, dict(m.metadata))
            for a in attachments:
                w.add_attachment(a.name, a.media_type, a.data, a.log_time, a.create_time)
            for recs, chn, lt, off in pieces:
                if not len(chn):
                    continue
                if callable(recs):
                    recs = recs()
                index = {int(c): (lt[chn == c], off[chn == c]) for c in np.unique(chn)}
                w.add_chunk(recs, index)
                for c in index:
                    topic = channels[c].topic
                    per_topic[topic] = per_topic.get(topic, 0) + len(index[c][0])
            w.finish()
        finally:
            w.close()
    if unreadable and not stats:
        lost_exact = False
    return RecoverReport(
        source=str(src),
        output=str(out),
        messages_recovered=n_rec,
        messages_lost=int(lost),
        lost_exact=bool(lost_exact),
        chunks_recovered=recovered_chunks,
        chunks_damaged=damaged,
        bytes_unreadable=int(unreadable),
        data_intact=not data_cut and not damaged and not dropped,
        ended_cleanly=ended,
        per_topic=per_topic,
        notes=tuple(notes),
    )


# ------------------------------------------------------------------------------------------------
# session_summary
# ------------------------------------------------------------------------------------------------


def session_summary(path: str | os.PathLike[str]) -> dict[str, Any]:
    """What ``omotion info`` shows: device, subject, session, duration, rates, channels, QC findings.

    Reads only the summary and the metadata (no message data), so it is instant on long sessions.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    p = Path(path)
    with _io._open(p) as f:
        try:
            reader = make_reader(f)
            header = reader.get_header()
            summary = reader.get_summary()
            meta = (
                {m.name: _io._decode_meta(dict(m.metadata)) for m in reader.iter_metadata()}
                if summary
                else {}
            )
        except (McapError, struct.error, ValueError, EOFError) as exc:
            raise McapFormatError(
                f"unreadable MCAP file ({exc}); try `omotion doctor` / `omotion recover`", where=str(p)
            ) from exc
    if summary is None:
        raise McapFormatError(
            "MCAP file has no summary (unfinished or cut short); run `omotion recover` on it", where=str(p)
        )
    stats = summary.statistics
    chans = []
    counts = dict(stats.channel_message_counts) if stats else {}
    for cid, ch in sorted(summary.channels.items()):
        schema = summary.schemas.get(ch.schema_id)
        chans.append(
            {
                "topic": ch.topic,
                "schema": schema.name if schema else "",
                "encoding": ch.message_encoding,
                "messages": int(counts.get(cid, 0)),
            }
        )
    session = meta.get(_io.META_SESSION, {})
    qc = meta.get(_io.META_QC, {})
    t0 = stats.message_start_time if stats else 0
    t1 = stats.message_end_time if stats else 0
    duration = (t1 - t0) / 1e9 if stats and stats.message_count else 0.0

    def rate(topic: str) -> float | None:
        n = next((c["messages"] for c in chans if c["topic"] == topic), 0)
        return round((n - 1) / duration, 3) if n > 1 and duration > 0 else None

    findings = qc.get("findings", []) or []
    return {
        "file": p.name,
        "profile": header.profile,
        "library": header.library,
        "session": session.get("session", ""),
        "subject": session.get("subject", ""),
        "activity": session.get("activity", ""),
        "device": session.get("device", ""),
        "serial": session.get("serial", ""),
        "firmware": session.get("firmware", ""),
        "start_time": session.get("start_time", ""),
        "start_time_ns": int(t0),
        "duration_s": round(duration, 6),
        "samples": next((c["messages"] for c in chans if c["topic"] == _io.TOPIC_IMU), 0),
        "rates_hz": {
            "nominal": session.get("nominal_rate_hz"),
            "measured": session.get("measured_rate_hz"),
            "imu": rate(_io.TOPIC_IMU),
            "mag": rate(_io.TOPIC_MAG),
        },
        "channels": chans,
        "messages": int(stats.message_count) if stats else 0,
        "chunks": int(stats.chunk_count) if stats else len(summary.chunk_indexes),
        "metadata": sorted(meta),
        "attachments": [a.name for a in summary.attachment_indexes],
        "qc": {
            "rows_read": qc.get("rows_read"),
            "rows_kept": qc.get("rows_kept"),
            "findings": [
                {
                    "kind": x.get("kind"),
                    "severity": x.get("severity"),
                    "count": x.get("count", 1),
                    "message": x.get("message"),
                    "lines": list(x.get("lines") or [])[:10],
                }
                for x in findings
            ],
        },
        "bytes": p.stat().st_size,
    }
