"""MCAP record level, shared by the reader, the writer, ``doctor`` and ``recover``: one copy each of
the opcodes (from the ``mcap`` dependency), the record walk, the chunk header parser, chunk
decompression and the chunk CRC check.

Nothing here knows topics or schemas (see :mod:`omotion.mcap.schemas`); everything works on bytes
(``bytes`` / ``memoryview``) so that ``doctor`` and ``recover`` can use it on files the ``mcap``
reader refuses.
"""

from __future__ import annotations

import io
import os
import stat
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.opcode import Opcode

from ..errors import McapFormatError

__all__ = [
    "MAGIC",
    "Opcode",
    "OPCODE_NAMES",
    "MESSAGE_HEADER_SIZE",
    "ChunkHeader",
    "ChunkContent",
    "parse_chunk",
    "parse_record",
    "message_index",
    "iter_records",
    "chunk_content",
    "messages_only",
    "decompress",
    "decompress_reused",
    "chunk_crc",
    "crc32",
    "open_mcap",
    "read_summary",
    "worker_threads",
    "format_time_ns",
]

MAGIC = b"\x89MCAP0\r\n"

#: opcode -> record name as the MCAP specification spells it (``MessageIndex``, ``DataEnd``, ...)
OPCODE_NAMES: dict[int, str] = {int(op): "".join(w.capitalize() for w in op.name.split("_")) for op in Opcode}

#: MCAP Message record header: opcode u8, length u64, channel u16, sequence u32, log u64, publish u64
MESSAGE_HEADER_SIZE = 31

#: Chunk record: opcode, length, start, end, uncompressed size, crc, compression length (then the
#: compression string, the records length and the records)
_CHUNK_FIXED = 1 + 8 + 8 + 8 + 8 + 4 + 4


try:  # ISA-L's CRC-32 (carry-less multiply): the same values as zlib's, ~6x faster here
    from isal.isal_zlib import crc32 as _fast_crc32
except ImportError:  # pragma: no cover - isal is a dependency; zlib gives the same values
    _fast_crc32 = zlib.crc32


def crc32(data: bytes | memoryview, value: int = 0) -> int:
    """CRC-32 (zlib's polynomial, what MCAP stores) of ``data``, continuing from ``value``.

    ISA-L's (``isal``) when installed, else zlib's: same values. The writer checksums ~230 MB an hour of
    a 100 Hz session (the uncompressed chunk records and the data section): zlib 1.2.13 runs at
    ~1.3 GB/s here, ISA-L at ~8 GB/s (docs/decisions.md, "Ingest at read_csv speed").
    """
    return _fast_crc32(data, value)


def worker_threads() -> int:
    """Worker threads for chunk (de)compression: ``$OMOTION_MCAP_THREADS`` or min(4, CPUs)."""
    env = os.environ.get("OMOTION_MCAP_THREADS")
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            raise McapFormatError("OMOTION_MCAP_THREADS must be an integer", found=repr(env)) from None
    return max(1, min(4, os.cpu_count() or 1))


# ------------------------------------------------------------------------------------------------
# Records
# ------------------------------------------------------------------------------------------------


def parse_record(op: int, body: bytes | memoryview) -> Any:
    """The ``mcap.records`` object of one record body (None for an opcode without a record class)."""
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
        Opcode.HEADER: Header,
        Opcode.FOOTER: Footer,
        Opcode.SCHEMA: Schema,
        Opcode.CHANNEL: Channel,
        Opcode.MESSAGE_INDEX: MessageIndex,
        Opcode.CHUNK_INDEX: ChunkIndex,
        Opcode.ATTACHMENT: Attachment,
        Opcode.ATTACHMENT_INDEX: AttachmentIndex,
        Opcode.STATISTICS: Statistics,
        Opcode.METADATA: Metadata,
        Opcode.METADATA_INDEX: MetadataIndex,
        Opcode.SUMMARY_OFFSET: SummaryOffset,
        Opcode.DATA_END: DataEnd,
    }.get(op)
    if op == Opcode.MESSAGE:
        return Message.read(s, len(body))
    if cls is None:
        return None
    return cls.read(s)


def message_index(body: bytes | memoryview) -> tuple[int, np.ndarray]:
    """(channel id, (n, 2) uint64 [log_time, offset]) of a MessageIndex record body (numpy)."""
    channel, length = struct.unpack_from("<HI", body, 0)
    if 6 + length > len(body) or length % 16:
        raise ValueError(f"message index records length {length} does not fit the record")
    return channel, np.frombuffer(body, dtype="<u8", count=length // 8, offset=6).reshape(-1, 2)


def iter_records(buf: memoryview, pos: int) -> Iterator[tuple[int, int, int]]:
    """(opcode, start, end) of each record from ``pos``; stops at the footer or at the first record
    that runs past the end of the buffer (yielded with end > len(buf); opcode -1 when not even its
    9-byte header fits).
    """
    n = len(buf)
    while pos < n:
        if pos + 9 > n:
            yield -1, pos, n + 1
            return
        op = buf[pos]
        length = struct.unpack_from("<Q", buf, pos + 1)[0]
        end = pos + 9 + length
        yield op, pos, end
        if end > n or op == Opcode.FOOTER:
            return
        pos = end


# ------------------------------------------------------------------------------------------------
# Chunks
# ------------------------------------------------------------------------------------------------


@dataclass
class ChunkHeader:
    """The fields of a Chunk record. ``offset``: record start in the file; ``length``: record length
    (opcode to end); ``start`` / ``end``: message log times (ns); ``usize``: uncompressed size;
    ``crc``: crc32 of the uncompressed records (0: not stored); ``data``: the compressed records (may
    be short when the file is cut); ``complete``: the record is whole.
    """

    offset: int
    length: int
    start: int
    end: int
    usize: int
    crc: int
    compression: str
    data: memoryview
    complete: bool


def parse_chunk(buf: memoryview, pos: int, end: int, *, offset: int | None = None) -> ChunkHeader:
    """The Chunk record at ``pos`` of ``buf``; ``end`` = record end (may exceed the buffer when the
    file is cut); ``offset``: the record's offset in the file when ``buf`` is not the whole file.

    Raises ``struct.error`` / ``ValueError`` when the header itself does not fit or is not a chunk.
    """
    if len(buf) < pos + _CHUNK_FIXED or buf[pos] != Opcode.CHUNK:
        raise ValueError("not a Chunk record")
    start, stop, usize, crc = struct.unpack_from("<QQQI", buf, pos + 9)
    clen = struct.unpack_from("<I", buf, pos + 37)[0]
    compression = bytes(buf[pos + 41 : pos + 41 + clen]).decode("utf-8", "replace")
    dlen = struct.unpack_from("<Q", buf, pos + 41 + clen)[0]
    d0 = pos + 49 + clen
    data = buf[d0 : min(d0 + dlen, len(buf))]
    return ChunkHeader(
        pos if offset is None else offset,
        end - pos,
        start,
        stop,
        usize,
        crc,
        compression,
        data,
        complete=d0 + dlen <= len(buf) and d0 + dlen == end,
    )


def decompress(ch: ChunkHeader, where: str | None = None) -> bytes:
    """The chunk's records; a prefix when the chunk was cut short (zstd/lz4 streaming).

    Raises :class:`~omotion.errors.McapFormatError` for an unknown compression and the codec's own
    error when a complete chunk does not decompress.
    """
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
        "unsupported chunk compression",
        where=where,
        expected="zstd, lz4 or none",
        found=repr(ch.compression),
    )


def decompress_reused(ch: ChunkHeader, local: Any) -> memoryview | None:
    """A complete zstd chunk decompressed into this thread's reused buffer (``local``: a
    ``threading.local``), so no fresh pages are touched per chunk; the view is valid until the
    thread's next call. None when the chunk is not zstd or the frame does not hold exactly
    ``usize`` bytes (the caller then uses :func:`decompress`, which reports the problem).
    """
    if ch.compression != "zstd" or not ch.complete:
        return None
    import zstandard

    dctx = getattr(local, "dctx", None)
    if dctx is None:
        dctx = local.dctx = zstandard.ZstdDecompressor()
    buf = getattr(local, "buf", None)
    if buf is None or len(buf) < ch.usize:
        buf = local.buf = bytearray(ch.usize)
    out = memoryview(buf)[: ch.usize]
    try:
        with dctx.stream_reader(ch.data, read_across_frames=True) as r:
            got = 0
            while got < ch.usize:
                k = r.readinto(out[got:])
                if not k:
                    break
                got += k
            if got != ch.usize or r.read(1):
                return None
    except zstandard.ZstdError:
        return None
    return out


def chunk_crc(records: bytes | memoryview) -> int:
    """crc32 of a chunk's uncompressed records (what the Chunk record stores)."""
    return _fast_crc32(records)


@dataclass
class ChunkContent:
    """The records inside a decompressed chunk."""

    channel: np.ndarray  # (n,) uint16
    log_time: np.ndarray  # (n,) uint64
    offset: np.ndarray  # (n,) uint64, record offsets in the decompressed chunk
    size: np.ndarray  # (n,) record sizes
    others: list[tuple[int, int, Any]]  # (opcode, offset, parsed) schema/channel records
    tail: int  # bytes after the last complete record (0 for a sound chunk)
    uniform_size: int | None  # record size when every record is a message of one size


def chunk_content(buf: bytes) -> ChunkContent:
    """The records inside a decompressed chunk (numpy when uniform, one by one otherwise)."""
    if len(buf) >= 9 and buf[0] == Opcode.MESSAGE:
        size = 9 + struct.unpack_from("<Q", buf, 1)[0]
        if size >= MESSAGE_HEADER_SIZE:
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
            if (rec["op"] == Opcode.MESSAGE).all() and (rec["len"] == size - 9).all():
                tail = len(buf) - n * size
                return ChunkContent(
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
        if op == Opcode.MESSAGE and length >= 22:
            ch, _seq, lt = struct.unpack_from("<HIQ", buf, pos + 9)
            chans.append(ch)
            times.append(lt)
            offs.append(pos)
            sizes.append(end - pos)
        else:
            try:
                others.append((op, pos, parse_record(op, mv[pos + 9 : end])))
            except Exception:  # a damaged record inside a chunk: reported by the caller via tail
                break
        pos = end
    return ChunkContent(
        np.array(chans, dtype=np.uint16),
        np.array(times, dtype=np.uint64),
        np.array(offs, dtype=np.uint64),
        np.array(sizes, dtype=np.uint64),
        others,
        len(buf) - pos,
        None,
    )


def messages_only(raw: bytes, content: ChunkContent) -> tuple[bytes, np.ndarray]:
    """The message records of a chunk, back to back (schema/channel records and any cut-off tail
    left out), and their new offsets.
    """
    if content.uniform_size is None and not content.others and len(content.offset):
        stop = int(content.offset[-1] + content.size[-1])
        if stop == int(content.size.sum()):  # already back to back from offset 0
            return raw[:stop], content.offset
    if not content.others and content.uniform_size is not None:
        return raw, content.offset
    recs = b"".join(raw[int(o) : int(o + z)] for o, z in zip(content.offset, content.size, strict=True))
    return recs, np.concatenate([[0], np.cumsum(content.size)[:-1]]).astype(np.uint64)


def format_time_ns(ns: int) -> str:
    """UTC epoch ns as ISO 8601 with milliseconds (``2026-03-14T07:22:05.120Z``), for messages."""
    import datetime as dt

    try:
        t = dt.datetime.fromtimestamp(ns // 10**9, dt.UTC)
        t += dt.timedelta(microseconds=ns % 10**9 // 1000)
    except (OverflowError, OSError, ValueError):
        return f"{ns} ns"
    return t.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


# ------------------------------------------------------------------------------------------------
# Files
# ------------------------------------------------------------------------------------------------


def require_mcap_file(path: str | os.PathLike[str]) -> Path:
    """``path`` as a Path when it names a regular file; else McapFormatError saying what it is instead
    (missing, a directory, a FIFO or device, a symlink loop): the one check of every MCAP reader.
    """
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        found = "a broken symlink" if p.is_symlink() else "no such file"
        raise McapFormatError("file not found", where=str(p), expected="an MCAP file", found=found) from None
    except OSError as exc:  # ELOOP, EACCES on a parent, ENAMETOOLONG
        raise McapFormatError(
            "cannot open file", where=str(p), expected="an MCAP file", found=exc.strerror or str(exc)
        ) from None
    if not stat.S_ISREG(st.st_mode):
        kind = (
            "a directory"
            if stat.S_ISDIR(st.st_mode)
            else "a FIFO"
            if stat.S_ISFIFO(st.st_mode)
            else "a device or socket"
        )
        raise McapFormatError("not a regular file", where=str(p), expected="an MCAP file", found=kind)
    return p


def open_mcap(path: str | os.PathLike[str]) -> BinaryIO:
    """The file opened for reading after checking the MCAP magic (McapFormatError otherwise)."""
    p = require_mcap_file(path)
    f = open(p, "rb")
    head = f.read(8)
    if head != MAGIC:
        f.close()
        raise McapFormatError(
            "not an MCAP file", where=str(p), expected="the MCAP magic bytes", found=repr(head[:8])
        )
    f.seek(0)
    return f


def read_summary(f: BinaryIO, where: str, *, validate_crcs: bool = False) -> tuple[Any, Any, Any]:
    """(mcap reader, Header, Summary or None) of an open file; McapFormatError when unreadable.
    ``validate_crcs``: the reader checks the CRC of every chunk it reads.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        reader = make_reader(f, validate_crcs=validate_crcs)
        header = reader.get_header()
        summary = reader.get_summary()
    except (McapError, struct.error, ValueError, EOFError) as exc:
        raise McapFormatError(f"unreadable MCAP summary ({exc}); try `omotion recover`", where=where) from exc
    return reader, header, summary


_FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, summary_crc
_DATA_END_LEN = 1 + 8 + 4  # opcode, length, data_section_crc


def _crc_of(f: BinaryIO, start: int, stop: int, block: int = 1 << 24) -> int:
    crc = 0
    f.seek(start)
    left = stop - start
    while left > 0:
        data = f.read(min(block, left))
        if not data:
            break
        crc = _fast_crc32(data, crc)
        left -= len(data)
    return crc


def verify_file_crcs(f: BinaryIO, where: str, *, data_section: bool = True) -> None:
    """Check the data-section CRC (stored in DataEnd) and the summary CRC (in the Footer);
    ``data_section=False``: the summary CRC only (a caller that checks what it uses of the data
    section otherwise: :mod:`omotion.mcap.report_cache`).

    Chunk CRCs cover the messages; these two cover everything else a reader trusts: the metadata
    (session, QC, calibration), the attachments, the message indexes and the summary's chunk index.
    A CRC of 0 means "not computed" (allowed by the specification) and is skipped. The cost is one
    CRC pass over the compressed file (about 50 ms for a 1-hour session here).

    Raises
    ------
    McapFormatError
        A CRC does not match: the file was damaged after it was written.
    """
    f.seek(0, os.SEEK_END)
    size = f.tell()
    if size < len(MAGIC) * 2 + _FOOTER_LEN + _DATA_END_LEN:
        return  # the summary reader has already refused what is too short to have a footer
    footer_at = size - len(MAGIC) - _FOOTER_LEN
    f.seek(footer_at)
    footer = f.read(_FOOTER_LEN)
    if footer[0] != Opcode.FOOTER:
        return
    summary_start, _, summary_crc = struct.unpack_from("<QQI", footer, 9)
    if summary_crc and summary_start:
        crc = _crc_of(f, summary_start, footer_at + _FOOTER_LEN - 4)
        if crc != summary_crc:
            raise McapFormatError(
                "summary CRC mismatch (the file's index was damaged after it was written); "
                "`omotion doctor` shows where, `omotion recover` salvages the samples",
                where=where,
                expected=f"CRC {summary_crc:#010x}",
                found=f"{crc:#010x}",
            )
    if not data_section:
        return
    data_end_at = (summary_start or footer_at) - _DATA_END_LEN
    f.seek(data_end_at)
    data_end = f.read(_DATA_END_LEN)
    if len(data_end) != _DATA_END_LEN or data_end[0] != Opcode.DATA_END:
        return  # not where the specification's layout puts it: the record readers judge the file
    (data_crc,) = struct.unpack_from("<I", data_end, 9)
    if data_crc:
        crc = _crc_of(f, 0, data_end_at)
        if crc != data_crc:
            raise McapFormatError(
                "data section CRC mismatch (metadata, attachment or index records were damaged after "
                "the file was written); `omotion doctor` shows where, `omotion recover` salvages the "
                "samples",
                where=where,
                expected=f"CRC {data_crc:#010x}",
                found=f"{crc:#010x}",
            )
