"""The record-level MCAP writer: schemas, channels, metadata, attachments, whole chunks of Message
records, message indexes and the summary, with the layout of :mod:`omotion.mcap`.

It knows no topic or schema (:mod:`omotion.mcap.session` maps records to topics); it is also what
``recover`` writes its output with. Chunks are compressed and checksummed on worker threads and
written in the order given, so the bytes do not depend on the thread count.

With a ``spool`` (a temporary file), the records before the data (header, schemas, channels,
metadata, attachments) are kept until :meth:`McapWriter.finish`, and the chunks go to the spool: a
metadata record added again under the same name replaces the first one in its place, and a channel's
metadata may change until then. ``finish`` writes those records, then the spool (``copy_file_range``,
no pass through Python), then the summary: the file has the layout of one written with everything
known from the start, byte for byte, although its metadata was known only at the end (the streamed
ingest, whose session info and QC come from the whole file).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from typing import Any, BinaryIO

import numpy as np

from ..errors import McapFormatError
from ._format import MAGIC, Opcode, chunk_crc, crc32, worker_threads
from .schemas import LIBRARY, PROFILE

__all__ = ["McapWriter", "ZSTD_LEVEL", "chunk_index_bytes", "crc32_combine"]


#: zstd level of the chunks. A fast (negative) level: on these records (mostly constant covariance
#: and header bytes) -3 compresses ~1.7x and decompresses ~1.3x faster than the default 3 for files
#: within 1 % of the size (benchmarks/bench_ingest.py). Any zstd decoder reads every level.
ZSTD_LEVEL = -3


class McapWriter:
    """Writes an MCAP file with the layout described in :mod:`omotion.mcap`.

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
        spool: BinaryIO | None = None,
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
        self._threads = worker_threads() if threads is None else max(1, threads)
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
        # the data section's spool (see the module docstring): the front records kept as objects
        self._spool = spool
        self._front: list[tuple[str, Any]] = []
        self._spool_pos = 0
        self._spool_crc = 0

    @property
    def bytes_written(self) -> int:
        """Bytes handed to the stream so far."""
        return self._pos

    # raw output -----------------------------------------------------------------------------------
    def _write(self, data: bytes | memoryview) -> None:
        self._f.write(data)
        self._crc = crc32(data, self._crc)
        self._pos += len(data)

    def _write_record(self, record: Any) -> int:
        rb = self._rb()
        record.write(rb)
        data = rb.end()
        start = self._pos
        self._write(data)
        return start

    def _write_data(self, data: bytes | memoryview) -> None:
        """Chunk and message index bytes: the file, or the spool."""
        if self._spool is None:
            self._write(data)
            return
        self._spool.write(data)
        self._spool_crc = crc32(data, self._spool_crc)
        self._spool_pos += len(data)

    @property
    def _data_pos(self) -> int:
        return self._pos if self._spool is None else self._spool_pos

    def _front_record(self, kind: str, record: Any) -> None:
        """A record before the data: written now, or kept until :meth:`finish` (with a spool)."""
        if self._spool is None:
            self._put_front(kind, record)
            return
        if kind == "metadata":
            for i, (k, r) in enumerate(self._front):
                if k == "metadata" and r.name == record.name:
                    self._front[i] = (kind, record)  # a later record of a name replaces it in place
                    return
        self._front.append((kind, record))

    def _put_front(self, kind: str, record: Any) -> None:
        from mcap.records import AttachmentIndex, MetadataIndex

        if kind == "magic":
            self._write(MAGIC)
            return
        rb = self._rb()
        record.write(rb)
        raw = rb.end()
        if kind == "metadata":
            self.metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(raw), name=record.name))
        elif kind == "attachment":
            self.attachment_indexes.append(
                AttachmentIndex(
                    offset=self._pos,
                    length=len(raw),
                    log_time=record.log_time,
                    create_time=record.create_time,
                    data_size=len(record.data),
                    name=record.name,
                    media_type=record.media_type,
                )
            )
        self._write(raw)

    def set_channel_metadata(self, channel_id: int, metadata: dict[str, str]) -> None:
        """Replace a channel's metadata (only with a spool, before :meth:`finish`)."""
        if self._spool is None:
            raise McapFormatError(
                "channel metadata can change only while the records before the data are kept",
                expected="a McapWriter with a spool",
            )
        self.channels[channel_id].metadata = dict(metadata)

    # records --------------------------------------------------------------------------------------
    def start(self, profile: str = PROFILE, library: str = LIBRARY) -> None:
        from mcap.records import Header

        self._front_record("magic", None)
        self._front_record("header", Header(profile=profile, library=library))

    def add_schema(self, name: str, encoding: str, data: bytes, schema_id: int | None = None) -> int:
        from mcap.records import Schema

        sid = schema_id if schema_id is not None else len(self.schemas) + 1
        s = Schema(id=sid, name=name, encoding=encoding, data=data)
        self.schemas[sid] = s
        self._front_record("schema", s)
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
        self._front_record("channel", c)
        return cid

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        from mcap.records import Metadata

        self._front_record("metadata", Metadata(name=name, metadata=data))

    def add_attachment(
        self, name: str, media_type: str, data: bytes, log_time: int, create_time: int = 0
    ) -> None:
        from mcap.records import Attachment

        record = Attachment(
            create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data
        )
        self._front_record("attachment", record)

    def add_chunk(
        self,
        records: bytes | memoryview,
        index: dict[int, tuple[np.ndarray, np.ndarray]],
        on_done: Any = None,
        prepare: Any = None,
    ) -> None:
        """Write one chunk of Message records and its message indexes.

        ``index``: channel id → (log_time (n,) uint64, offset (n,) uint64 of each message in ``records``).
        Compression and CRC run on worker threads (zstd and the CRC release the GIL); chunks are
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
            self._emit(self._pack(raw, prepare, index), index, len(raw))
            if on_done is not None:
                on_done()
            return
        fut = self._pool.submit(self._pack, raw, prepare, index)
        self._pending.append((fut, index, len(raw), records, on_done))
        while len(self._pending) > 2 * self._threads:
            self._drain_one()

    def drain(self) -> None:
        """Write every chunk given to :meth:`add_chunk` so far (waits for the worker threads)."""
        while self._pending:
            self._drain_one()

    def close(self) -> None:
        """Stop the worker threads (idempotent; ``finish`` calls it); before ``finish``, drop the
        spool.
        """
        self._stop_threads()
        if self._spool is not None:  # stopped before finish: the spool (a temporary file) goes
            self._spool.close()
            self._spool = None

    def _stop_threads(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None
        self._pending.clear()

    def _pack(self, raw: memoryview, prepare: Any = None, index: Any = None) -> tuple[Any, ...]:
        """(compressed records, crc32 of the uncompressed records, the first and last log time, the
        message index records by channel), after ``prepare()``: all of a chunk that does not depend on
        its place in the file, made on the worker thread (the writing thread only writes it).
        """
        if prepare is not None:
            prepare()
        t_min = t_max = 0
        mi: list[tuple[int, int, bytes]] = []
        if index is not None:
            t_min = min(int(t.min()) for t, _ in index.values())
            t_max = max(int(t.max()) for t, _ in index.values())
            for cid, (t, off) in index.items():
                pairs = np.empty((len(t), 2), dtype="<u8")
                pairs[:, 0] = t
                pairs[:, 1] = off
                body = pairs.tobytes()
                head = struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + len(body), cid, len(body))
                mi.append((cid, len(t), head + body))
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
        return data, chunk_crc(raw), t_min, t_max, mi

    def _drain_one(self) -> None:
        fut, index, usize, _keep, on_done = self._pending.popleft()
        self._emit(fut.result(), index, usize)
        if on_done is not None:
            on_done()

    def _emit(
        self, packed: tuple[Any, ...], index: dict[int, tuple[np.ndarray, np.ndarray]], usize: int
    ) -> None:
        from mcap.records import ChunkIndex

        data, crc, t_min, t_max, mi = packed
        comp = self._compression.encode()
        head = struct.pack(
            "<BQQQQI", Opcode.CHUNK, 8 + 8 + 8 + 4 + 4 + len(comp) + 8 + len(data), t_min, t_max, usize, crc
        )
        head += struct.pack("<I", len(comp)) + comp + struct.pack("<Q", len(data))
        chunk_start = self._data_pos
        self._write_data(head)
        self._write_data(data)
        chunk_length = self._data_pos - chunk_start
        mi_start = self._data_pos
        offsets: dict[int, int] = {}
        for cid, n, record in mi:
            offsets[cid] = self._data_pos
            self._write_data(record)
            self.channel_counts[cid] = self.channel_counts.get(cid, 0) + n
            self.message_count += n
        self.chunk_indexes.append(
            ChunkIndex(
                message_start_time=t_min,
                message_end_time=t_max,
                chunk_start_offset=chunk_start,
                chunk_length=chunk_length,
                message_index_offsets=offsets,
                message_index_length=self._data_pos - mi_start,
                compression=self._compression,
                compressed_size=len(data),
                uncompressed_size=usize,
            )
        )
        self.t_start = t_min if self.t_start is None else min(self.t_start, t_min)
        self.t_end = max(self.t_end, t_max)

    def _write_spooled(self) -> None:
        """The kept records, then the spooled data section (offsets shifted, CRC combined)."""
        import os
        import shutil

        for kind, record in self._front:
            self._put_front(kind, record)
        self._front = []
        shift = self._pos
        for ci in self.chunk_indexes:
            ci.chunk_start_offset += shift
            ci.message_index_offsets = {c: o + shift for c, o in ci.message_index_offsets.items()}
        spool, n = self._spool, self._spool_pos
        assert spool is not None
        spool.flush()
        self._f.flush()
        copied = 0
        try:
            src, dst = spool.fileno(), self._f.fileno()
            while copied < n:
                k = os.copy_file_range(src, dst, n - copied, copied, self._pos + copied)
                if k <= 0:
                    break
                copied += k
        except (AttributeError, OSError, ValueError):  # no copy_file_range here, or not real files
            copied = 0
        if copied == n:
            self._f.seek(self._pos + n)
        else:
            self._f.seek(self._pos)
            spool.seek(0)
            shutil.copyfileobj(spool, self._f, 1 << 22)  # type: ignore[misc]
        self._crc = crc32_combine(self._crc, self._spool_crc, n)
        self._pos += n
        self._spool = None
        spool.close()  # a temporary file: gone

    def finish(self) -> None:
        from mcap.records import DataEnd, Footer, Statistics, SummaryOffset

        self.drain()
        self._stop_threads()
        if self._spool is not None:
            self._write_spooled()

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

        group(Opcode.SCHEMA, self.schemas.values())
        group(Opcode.CHANNEL, self.channels.values())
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
        group(Opcode.STATISTICS, [stats])
        start = rb.count  # the chunk indexes, one per chunk: packed here (mcap's builder: ~90 µs each)
        rb.write(b"".join(map(chunk_index_bytes, self.chunk_indexes)))
        if rb.count > start:
            groups.append((Opcode.CHUNK_INDEX, summary_start + start, rb.count - start))
        group(Opcode.ATTACHMENT_INDEX, self.attachment_indexes)
        group(Opcode.METADATA_INDEX, self.metadata_indexes)
        summary_offset_start = summary_start + rb.count
        for op, start, length in groups:
            SummaryOffset(group_opcode=op, group_start=start, group_length=length).write(rb)
        summary = rb.end()
        crc = crc32(summary)
        crc = crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc)
        self._write(summary)
        self._write_record(
            Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc)
        )
        self._write(MAGIC)


def chunk_index_bytes(ci: Any) -> bytes:
    """The ChunkIndex record ``ci`` (an ``mcap.records.ChunkIndex``) as ``ci.write`` writes it: opcode,
    length, the times and offsets, the message index offsets by channel, the compression and sizes.
    """
    comp = ci.compression.encode()
    offsets = ci.message_index_offsets
    body = b"".join(
        (
            struct.pack(
                "<QQQQI", ci.message_start_time, ci.message_end_time, ci.chunk_start_offset,
                ci.chunk_length, 10 * len(offsets),
            ),
            b"".join(struct.pack("<HQ", c, o) for c, o in offsets.items()),
            struct.pack("<QI", ci.message_index_length, len(comp)),
            comp,
            struct.pack("<QQ", ci.compressed_size, ci.uncompressed_size),
        )
    )  # fmt: skip
    return struct.pack("<BQ", Opcode.CHUNK_INDEX, len(body)) + body


def _gf2_times(mat: list[int], vec: int) -> int:
    out, i = 0, 0
    while vec:
        if vec & 1:
            out ^= mat[i]
        vec >>= 1
        i += 1
    return out


def _gf2_square(mat: list[int]) -> list[int]:
    return [_gf2_times(mat, m) for m in mat]


def crc32_combine(crc1: int, crc2: int, len2: int) -> int:
    """crc32 of ``A + B`` from ``crc1`` = crc32(A), ``crc2`` = crc32(B) and ``len2`` = len(B) (zlib's
    ``crc32_combine``, which Python's zlib does not expose; ISA-L's ``isal_zlib`` does): the spooled
    data section is not read again to checksum it. The pure-Python one took ~4 ms for 49 MB, in the
    serial tail of the ingest.
    """
    if len2 <= 0:
        return crc1
    if _isal_combine is not None:
        return int(_isal_combine(crc1, crc2, len2))
    return _crc32_combine_py(crc1, crc2, len2)


try:  # ISA-L's (isal is a dependency; the pure-Python one gives the same values: tests/mcap)
    from isal.isal_zlib import crc32_combine as _isal_combine
except ImportError:  # pragma: no cover
    _isal_combine = None


def _crc32_combine_py(crc1: int, crc2: int, len2: int) -> int:
    """:func:`crc32_combine` in Python (GF(2) matrices: zlib's algorithm)."""
    if len2 <= 0:
        return crc1
    odd = [0xEDB88320] + [1 << k for k in range(31)]  # the operator of one zero bit
    even = _gf2_square(odd)  # two zero bits
    odd = _gf2_square(even)  # four zero bits
    while True:  # apply len2 zero bytes to crc1
        even = _gf2_square(odd)
        if len2 & 1:
            crc1 = _gf2_times(even, crc1)
        len2 >>= 1
        if not len2:
            break
        odd = _gf2_square(even)
        if len2 & 1:
            crc1 = _gf2_times(odd, crc1)
        len2 >>= 1
        if not len2:
            break
    return crc1 ^ crc2
