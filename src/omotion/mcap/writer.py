"""The record-level MCAP writer: schemas, channels, metadata, attachments, whole chunks of Message
records, message indexes and the summary, with the layout of :mod:`omotion.mcap`.

It knows no topic or schema (:mod:`omotion.mcap.session` maps records to topics); it is also what
``recover`` writes its output with. Chunks are compressed and checksummed on worker threads and
written in the order given, so the bytes do not depend on the thread count.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable
from typing import Any, BinaryIO

import numpy as np

from ..errors import McapFormatError
from ._format import MAGIC, Opcode, chunk_crc, worker_threads
from .schemas import LIBRARY, PROFILE

__all__ = ["McapWriter", "ZSTD_LEVEL"]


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

    @property
    def bytes_written(self) -> int:
        """Bytes handed to the stream so far."""
        return self._pos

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

    def drain(self) -> None:
        """Write every chunk given to :meth:`add_chunk` so far (waits for the worker threads)."""
        while self._pending:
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
        return data, chunk_crc(raw)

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
            "<BQQQQI", Opcode.CHUNK, 8 + 8 + 8 + 4 + 4 + len(comp) + 8 + len(data), t_min, t_max, usize, crc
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
            self._write(struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + len(body), cid, len(body)) + body)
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

        self.drain()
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
        group(Opcode.CHUNK_INDEX, self.chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self.attachment_indexes)
        group(Opcode.METADATA_INDEX, self.metadata_indexes)
        summary_offset_start = summary_start + rb.count
        for op, start, length in groups:
            SummaryOffset(group_opcode=op, group_start=start, group_length=length).write(rb)
        summary = rb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc)
        self._write(summary)
        self._write_record(
            Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc)
        )
        self._write(MAGIC)
