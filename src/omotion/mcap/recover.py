"""``omotion recover``: salvage every complete record and chunk of a truncated, unfinished or
damaged MCAP file into a new, valid file laid out as omotion writes them, and say what was
recovered and what was lost — in the report and, for an omotion session, in the recovered file's
``omotion.qc`` (a ``recovered_partial`` finding with the samples lost and the time spans kept).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._io import atomic_write
from ..errors import McapFormatError, OutputExistsError
from ..records import FindingKind, QCFinding, QCReport
from ._format import (
    MAGIC,
    OPCODE_NAMES,
    ChunkContent,
    Opcode,
    chunk_content,
    chunk_crc,
    crc32,
    decompress,
    format_time_ns,
    iter_records,
    message_index,
    messages_only,
    parse_chunk,
    parse_record,
    require_mcap_file,
)
from .schemas import LIBRARY, META_QC, TOPIC_IMU, decode_meta, encode_meta
from .writer import McapWriter

__all__ = ["recover", "RecoverReport"]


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
    require_mcap_file(src)
    if out.exists() and not overwrite:
        raise OutputExistsError("output exists (use overwrite to replace it)", where=str(out))
    if out.resolve() == src.resolve():
        raise McapFormatError(
            "recover writes a new file", where=str(out), expected="an output path other than the input"
        )
    data = src.read_bytes()
    buf = memoryview(data)
    if data[:8] != MAGIC:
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
    lost_spans: list[tuple[int, int]] = []  # log-time spans of the chunks dropped (their headers)

    def flush_loose() -> None:
        if not loose:
            return
        recs = b"".join(loose)
        content = chunk_content(recs)
        pieces.append((recs, content.channel, content.log_time, content.offset))
        loose.clear()

    def take_definitions(content: ChunkContent) -> None:
        """Keep the first definition of each schema and channel found inside a chunk."""
        for rop, _o, rec in content.others:
            if rop == Opcode.SCHEMA:
                schemas.setdefault(rec.id, rec)
            elif rop == Opcode.CHANNEL:
                channels.setdefault(rec.id, rec)

    for op, start, end in iter_records(buf, 8):
        if end > len(data) and in_summary:
            notes.append(f"the summary is cut short at offset {start}; the data section is intact (rebuilt)")
            break
        if end > len(data):
            unreadable = len(data) - start
            data_cut = True
            if op == Opcode.CHUNK and start + 49 <= len(data):
                try:
                    ch = parse_chunk(buf, start, end)
                    raw = decompress(ch)
                    content = chunk_content(raw)
                    keep = len(content.log_time)
                    take_definitions(content)
                    if keep:
                        flush_loose()
                        recs, off = messages_only(raw, content)
                        pieces.append((recs, content.channel, content.log_time, off))
                        notes.append(f"kept {keep} messages of the chunk cut short at offset {start}")
                    lost_spans.append((int(content.log_time.max()) if keep else ch.start, ch.end))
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
                if op == Opcode.STATISTICS:
                    stats = parse_record(op, body)
                if op == Opcode.FOOTER:
                    ended = True
                continue
            if op == Opcode.MESSAGE_INDEX:
                if pending_lost_chunk:
                    lost += len(message_index(body)[1])
                    pending_counted = True
                continue
            if pending_lost_chunk:
                pending_lost_chunk = False
                lost_exact = lost_exact and pending_counted
            if op == Opcode.HEADER:
                header = parse_record(op, body)
            elif op == Opcode.SCHEMA:
                s = parse_record(op, body)
                schemas.setdefault(s.id, s)
            elif op == Opcode.CHANNEL:
                c = parse_record(op, body)
                channels.setdefault(c.id, c)
            elif op == Opcode.MESSAGE:
                loose.append(bytes(buf[start:end]))
            elif op == Opcode.CHUNK:
                ch = parse_chunk(buf, start, end)
                try:
                    raw = decompress(ch)
                    good = len(raw) == ch.usize and (ch.crc == 0 or chunk_crc(raw) == ch.crc)
                except Exception:
                    good = False
                if not good:
                    damaged += 1
                    lost_spans.append((ch.start, ch.end))
                    pending_lost_chunk, pending_counted = True, False  # its message indexes may follow
                    notes.append(f"chunk at offset {start} is damaged (CRC or decompression): dropped")
                    continue
                content = chunk_content(raw)
                take_definitions(content)
                flush_loose()
                if len(content.log_time):
                    if content.others:
                        recs, off = messages_only(raw, content)
                        pieces.append((recs, content.channel, content.log_time, off))
                    else:  # decompressed again when written: memory stays one chunk, not the file
                        pieces.append(
                            (
                                functools.partial(decompress, ch),
                                content.channel,
                                content.log_time,
                                content.offset,
                            )
                        )
                del raw
                recovered_chunks += 1
            elif op == Opcode.METADATA:
                metadata.append(parse_record(op, body))
            elif op == Opcode.ATTACHMENT:
                a = parse_record(op, body)
                stored = struct.unpack_from("<I", body, len(body) - 4)[0]
                if stored == 0 or crc32(body[:-4]) == stored:
                    attachments.append(a)
                else:
                    notes.append(f"attachment {a.name!r} fails its CRC: dropped")
            elif op == Opcode.DATA_END:
                in_summary = True
            elif op == Opcode.FOOTER:
                ended = True
        except (struct.error, UnicodeDecodeError, ValueError, EOFError, IndexError) as exc:
            if in_summary:
                notes.append(f"malformed summary record at offset {start}; the data section is intact")
                break
            unreadable = len(data) - start
            data_cut = True
            lost_exact = False
            notes.append(
                f"malformed {OPCODE_NAMES.get(op, hex(op))} record at offset {start} ({exc}): stopped there"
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
    if unreadable and not stats:
        lost_exact = False
    data_intact = not data_cut and not damaged and not dropped
    qc = _recovered_qc(channels, metadata, pieces, stats, lost_spans, intact=data_intact, ended=ended)
    out.parent.mkdir(parents=True, exist_ok=True)
    per_topic: dict[str, int] = {}
    with atomic_write(out, "wb", buffering=1 << 20) as fh:
        w = McapWriter(fh)
        try:
            w.start(profile=header.profile, library=header.library or LIBRARY)
            for sid, s in sorted(schemas.items()):
                w.add_schema(s.name, s.encoding, s.data, schema_id=sid)
            for cid, c in sorted(channels.items()):
                w.add_channel(c.topic, c.schema_id, dict(c.metadata), c.message_encoding, channel_id=cid)
            for m in metadata:
                if m.name == META_QC:  # the recovered file's QC says what was lost, in its place
                    if qc is not None:
                        w.add_metadata(META_QC, encode_meta(qc.to_dict()))
                        qc = None
                    continue
                w.add_metadata(m.name, dict(m.metadata))
            if qc is not None:
                w.add_metadata(META_QC, encode_meta(qc.to_dict()))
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
    return RecoverReport(
        source=str(src),
        output=str(out),
        messages_recovered=n_rec,
        messages_lost=int(lost),
        lost_exact=bool(lost_exact),
        chunks_recovered=recovered_chunks,
        chunks_damaged=damaged,
        bytes_unreadable=int(unreadable),
        data_intact=data_intact,
        ended_cleanly=ended,
        per_topic=per_topic,
        notes=tuple(notes),
    )


def _recovered_qc(
    channels: dict[int, Any],
    metadata: list[Any],
    pieces: list[tuple[Any, np.ndarray, np.ndarray, np.ndarray]],
    stats: Any,
    lost_spans: list[tuple[int, int]],
    *,
    intact: bool,
    ended: bool,
) -> QCReport | None:
    """The ``omotion.qc`` of a recovered omotion session (None for a file without ``/imu/data_raw``):
    the original findings and rows read, ``rows_kept`` = the IMU samples recovered, and one
    ``recovered_partial`` finding (``recovered_complete`` when nothing was lost) saying how many
    samples were lost, the time span recovered and the spans of the chunks dropped.
    """
    imu = [cid for cid, c in channels.items() if c.topic == TOPIC_IMU]
    if not imu:
        return None
    original = None
    for m in metadata:
        if m.name == META_QC:
            try:
                original = QCReport.from_dict(decode_meta(dict(m.metadata)))
            except (KeyError, TypeError, ValueError):
                original = None
    parts = [lt[np.isin(chn, imu)] for _recs, chn, lt, _off in pieces]
    times = np.unique(np.concatenate(parts)) if parts else np.zeros(0, dtype=np.uint64)
    kept = len(times)
    expected: int | None = None
    if stats is not None:
        expected = sum(int(stats.channel_message_counts.get(c, 0)) for c in imu)
    elif original is not None and original.rows_kept:  # ingest's count, written before the data
        expected = original.rows_kept
    lost = None if expected is None else max(expected - kept, 0)
    parts_msg = []
    if kept:
        t0, t1 = int(times[0]), int(times[-1])
        span = f"{format_time_ns(t0)} to {format_time_ns(t1)} ({(t1 - t0) / 1e9:.3f} s)"
        parts_msg.append(f"samples kept from {span}")
    if lost_spans:
        spans = ", ".join(f"{format_time_ns(a)} to {format_time_ns(b)}" for a, b in lost_spans[:5])
        more = f" and {len(lost_spans) - 5} more" if len(lost_spans) > 5 else ""
        parts_msg.append(f"data lost in {len(lost_spans)} damaged chunk(s): {spans}{more}")
    if not ended and expected is None:
        parts_msg.append(
            "the file was not finished: whatever came after its last complete chunk was never written"
        )
    if lost == 0 and intact and (ended or expected is not None):
        finding = QCFinding(
            FindingKind.RECOVERED_COMPLETE,
            "info",
            f"recovered by `omotion recover`, nothing lost; {parts_msg[0]}",
        )
    else:
        head = (
            f"recovered by `omotion recover`: {kept} of {expected} samples kept, {lost} lost"
            if lost is not None
            else f"recovered by `omotion recover`: {kept} samples kept, how many were lost is not known"
        )
        holes = bool(lost_spans) or not intact
        finding = QCFinding(
            FindingKind.RECOVERED_PARTIAL,
            "error" if (lost or holes) else "warning",
            "; ".join([head, *parts_msg]),
            count=lost if lost else 1,
        )
    rows_read = original.rows_read if original is not None else (expected if expected is not None else kept)
    findings = original.findings if original is not None else ()
    return QCReport(rows_read=max(rows_read, kept), rows_kept=kept, findings=(*findings, finding))
