"""``omotion doctor``: the structural checks of ``mcap doctor`` on an MCAP file.

Header library and profile, schema and channel references, chunk CRCs and contents, chunk indexes
against the chunks, message indexes, statistics against the data, log-time order within channels,
the data-section and summary CRCs, summary offsets, metadata and attachment indexes. The file is
walked record by record with :mod:`omotion.mcap._format` (it must work on files the ``mcap``
reader refuses); message records inside chunks are decoded with numpy when a chunk holds one
channel's equal-sized messages, and one by one otherwise.
"""

from __future__ import annotations

import dataclasses
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ._format import (
    MAGIC,
    OPCODE_NAMES,
    ChunkHeader,
    Opcode,
    chunk_content,
    chunk_crc,
    crc32,
    decompress,
    iter_records,
    message_index,
    parse_chunk,
    parse_record,
    require_mcap_file,
)
from .schemas import PROFILE

__all__ = ["doctor", "DoctorReport", "DoctorFinding", "CHECKS"]

_PROFILES = ("", "ros1", "ros2", "protobuf", "jsonschema", "flatbuffer")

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
    require_mcap_file(p)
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

    if data[:8] != MAGIC:
        d.err("magic", f"file does not start with the MCAP magic (found {data[:8]!r})", 0)
        return report()
    if len(data) < 16 or data[-8:] != MAGIC:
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
    chunks: dict[int, tuple[ChunkHeader, dict[int, list[tuple[np.ndarray, np.ndarray]]]]] = {}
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

    for op, start, end in iter_records(buf, 8):
        if end > len(data):
            what = OPCODE_NAMES.get(op, f"opcode {op:#x}") if op >= 0 else "record header"
            d.err("records", f"file ends inside a {what} record (needs {end - len(data)} more bytes)", start)
            break
        body = buf[start + 9 : end]
        if first:
            first = False
            if op != Opcode.HEADER:
                d.err("header", f"first record is {OPCODE_NAMES.get(op, hex(op))}, expected Header", start)
            else:
                try:
                    h = parse_record(op, body)
                except (struct.error, UnicodeDecodeError, ValueError, EOFError) as exc:
                    d.err("header", f"malformed Header record: {exc}", start)
                    continue
                header = {"profile": h.profile, "library": h.library}
                if h.profile not in _PROFILES:
                    d.warn("header", f"profile {h.profile!r} is not a well-known profile", start)
                elif h.profile != PROFILE:
                    d.warn("header", f"profile {h.profile!r}, omotion writes 'ros2'", start)
                if not h.library:
                    d.warn("header", "header library is empty", start)
                elif not h.library.startswith("omotion/"):
                    d.warn("header", f"library {h.library!r}: not written by omotion", start)
                continue
        try:
            if op in (Opcode.MESSAGE_INDEX,) and last_chunk is not None and not in_summary:
                mi_channel, recs = message_index(body)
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
                if op == Opcode.FOOTER:
                    footer = (start, parse_record(op, body))
                else:
                    summary_recs.append((op, start, end, parse_record(op, body)))
                continue
            if op == Opcode.SCHEMA:
                add_schema(parse_record(op, body), start)
            elif op == Opcode.CHANNEL:
                add_channel(parse_record(op, body), start)
            elif op == Opcode.MESSAGE:
                m = parse_record(op, body)
                check_messages(np.array([m.channel_id]), np.array([m.log_time], dtype=np.uint64), start)
            elif op == Opcode.CHUNK:
                counts["chunks"] += 1
                last_chunk = start
                ch = parse_chunk(buf, start, end)
                found: dict[int, tuple[np.ndarray, np.ndarray]] = {}
                chunks[start] = (ch, found)
                try:
                    raw = decompress(ch)
                except Exception as exc:
                    d.err("chunks", f"chunk does not decompress ({ch.compression}): {exc}", start)
                    continue
                if len(raw) != ch.usize:
                    d.err("chunks", f"chunk decompresses to {len(raw)} bytes, header says {ch.usize}", start)
                if ch.crc != 0 and chunk_crc(raw) != ch.crc:
                    d.err(
                        "chunks",
                        f"chunk CRC mismatch: stored {ch.crc:#010x}, computed {chunk_crc(raw):#010x}",
                        start,
                    )
                    continue
                content = chunk_content(raw)
                if content.tail:
                    d.err(
                        "chunks", f"chunk records end {content.tail} bytes before the chunk data does", start
                    )
                for rop, _off, rec in content.others:
                    if rop == Opcode.SCHEMA:
                        add_schema(rec, start)
                    elif rop == Opcode.CHANNEL:
                        add_channel(rec, start)
                    else:
                        d.err("chunks", f"{OPCODE_NAMES.get(rop, hex(rop))} record inside a chunk", start)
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
            elif op == Opcode.ATTACHMENT:
                counts["attachments"] += 1
                a = parse_record(op, body)
                attachments_at[start] = (a, end - start)
                stored = struct.unpack_from("<I", body, len(body) - 4)[0]
                if stored != 0 and crc32(body[:-4]) != stored:
                    d.err("metadata_attachments", f"attachment {a.name!r} CRC mismatch", start)
            elif op == Opcode.METADATA:
                counts["metadata"] += 1
                m = parse_record(op, body)
                metadata_at[start] = (m.name, end - start)
            elif op == Opcode.DATA_END:
                data_end_at = start
                de = parse_record(op, body)
                if de.data_section_crc != 0 and crc32(buf[:start]) != de.data_section_crc:
                    d.err(
                        "data_crc",
                        f"data section CRC mismatch: stored {de.data_section_crc:#010x}, "
                        f"computed {crc32(buf[:start]):#010x}",
                        start,
                    )
                in_summary = True
            elif op == Opcode.FOOTER:
                footer = (start, parse_record(op, body))
                d.err("summary", "footer without a DataEnd record before it", start)
            elif op in (Opcode.HEADER,):
                d.err("records", "second Header record", start)
            elif op in (
                Opcode.CHUNK_INDEX,
                Opcode.STATISTICS,
                Opcode.SUMMARY_OFFSET,
                Opcode.ATTACHMENT_INDEX,
                Opcode.METADATA_INDEX,
                Opcode.MESSAGE_INDEX,
            ):
                d.err("records", f"{OPCODE_NAMES[op]} record in the data section", start)
            else:
                d.warn("records", f"unknown opcode {op:#x} skipped", start)
        except (struct.error, UnicodeDecodeError, ValueError, EOFError, IndexError) as exc:
            d.err("records", f"malformed {OPCODE_NAMES.get(op, hex(op))} record: {exc}", start)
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
    offsets = [r for r in summary_recs if r[0] == Opcode.SUMMARY_OFFSET]
    if offsets and f.summary_offset_start != offsets[0][1]:
        d.err(
            "summary",
            f"footer summary_offset_start {f.summary_offset_start}, summary offsets begin at {offsets[0][1]}",
            fpos,
        )
    if f.summary_crc != 0 and f.summary_start:
        crc = crc32(buf[f.summary_start : fpos + 9 + 16])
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
                f"summary offset for {OPCODE_NAMES.get(so.group_opcode, so.group_opcode)} records "
                f"[{s}, {e}) does not cover a group of them",
                at,
            )
    summary_channels = {r.id for op, _, _, r in summary_recs if op == Opcode.CHANNEL}
    summary_schemas = {r.id for op, _, _, r in summary_recs if op == Opcode.SCHEMA}
    if summary_channels or summary_schemas:
        used = {c for _, found in chunks.values() for c in found}
        for cid in sorted(used - summary_channels):
            d.err(
                "schemas_channels", f"channel {cid} has messages in indexed chunks but is not in the summary"
            )
        for sid in sorted({channels[c].schema_id for c in used if c in channels} - summary_schemas - {0}):
            d.err("schemas_channels", f"schema {sid} is used by messages but is not in the summary")
    for op, at, _, r in summary_recs:
        if op == Opcode.SCHEMA and (r.id not in schemas or schemas[r.id].data != r.data):
            d.err("schemas_channels", f"summary schema {r.id} differs from the data section", at)
        if op == Opcode.CHANNEL and (r.id not in channels or channels[r.id].topic != r.topic):
            d.err("schemas_channels", f"summary channel {r.id} differs from the data section", at)
    # chunk indexes vs chunks
    cis = [(at, r) for op, at, _, r in summary_recs if op == Opcode.CHUNK_INDEX]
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
    stats = [(at, r) for op, at, _, r in summary_recs if op == Opcode.STATISTICS]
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
        if op == Opcode.METADATA_INDEX:
            m = metadata_at.get(r.offset)
            if m is None or m != (r.name, r.length):
                d.err(
                    "metadata_attachments",
                    f"metadata index {r.name!r} does not point at that metadata record",
                    at,
                )
        elif op == Opcode.ATTACHMENT_INDEX:
            a = attachments_at.get(r.offset)
            if a is None or a[0].name != r.name or a[1] != r.length or len(a[0].data) != r.data_size:
                d.err(
                    "metadata_attachments",
                    f"attachment index {r.name!r} does not point at that attachment",
                    at,
                )
    if data_end_at is not None and summary_recs and summary_recs[0][1] < data_end_at:
        d.err("summary", "summary section before DataEnd", summary_recs[0][1])
