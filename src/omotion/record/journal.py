"""The journal ``<session>.raw.txt``: every line received, kept before it is interpreted.

The journal is itself a valid raw export (DESIGN §4): ``omotion ingest`` of it gives the same samples
as the recorded MCAP, bit for bit. It holds the complete lines as received, byte for byte, in the
order received. Lines starting ``#!`` are the recorder's own (the raw reader ignores them in the
header and skips them as ``comment_line`` among the data rows); they are written where the raw bytes
alone would be misread:

- a header synthesized from the profile and options when the device sent none (a recorder that
  connected mid-stream, a ``--split`` segment, a counter reset), announced by a ``#!`` line;
- bytes that cannot be a whole line: the first bytes of a connection before its first line end (it
  started mid-line), the unterminated tail of a lost connection, a line with a NUL byte (line noise;
  a NUL makes the raw reader refuse the file): kept escaped (Python bytes literal) in a ``#!`` line
  with their offset in the received stream.

Writes go straight to the file descriptor (unbuffered: a ``kill -9`` loses nothing written) and are
fsynced at least every :data:`SYNC_INTERVAL_S` (a power cut loses at most that).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

__all__ = ["Journal", "SYNC_INTERVAL_S", "escaped_line"]

#: Longest time between two fsyncs of the journal.
SYNC_INTERVAL_S = 0.5
#: Prefix of the lines the recorder writes itself.
MARK = b"#!"


def escaped_line(what: str, stream_offset: int, data: bytes) -> bytes:
    """A ``#!`` line keeping ``data`` escaped: ``#! <what> at stream byte <offset> (<n> bytes): b'...'``."""
    return MARK + f" {what} at stream byte {stream_offset} ({len(data)} bytes): {data!r}".encode("ascii")


class Journal:
    """Append-only journal file; counts lines and bytes to give journal line numbers and offsets."""

    def __init__(self, path: str | os.PathLike[str], *, overwrite: bool = False) -> None:
        self.path = Path(path)
        flags = os.O_WRONLY | os.O_CREAT | os.O_APPEND | (os.O_TRUNC if overwrite else os.O_EXCL)
        self._fd: int | None = os.open(self.path, flags, 0o644)
        self.lines = 0  # lines written so far (the next line is number lines + 1)
        self.bytes = 0
        self._dirty = False
        self._last_sync = time.monotonic()
        self.syncs = 0

    def write_lines(self, lines: list[bytes]) -> int:
        r"""Append ``lines`` (each without its ``\n``); returns the byte offset of the first one."""
        if not lines:
            return self.bytes
        data = b"\n".join(lines) + b"\n"
        off = self.bytes
        self._write(data)
        self.lines += len(lines)
        return off

    def _write(self, data: bytes) -> None:
        if self._fd is None:
            raise ValueError(f"{self.path}: journal closed")
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)  # OSError ENOSPC on a full disk: the caller stops
            view = view[n:]
        self.bytes += len(data)
        self._dirty = True

    def maybe_sync(self, now: float | None = None) -> bool:
        """fsync when the last one is :data:`SYNC_INTERVAL_S` old (or older) and data is pending."""
        now = time.monotonic() if now is None else now
        if self._dirty and now - self._last_sync >= SYNC_INTERVAL_S * 0.8:
            self.sync(now)
            return True
        return False

    def sync(self, now: float | None = None) -> None:
        if self._fd is not None and self._dirty:
            os.fsync(self._fd)
            self.syncs += 1
            self._dirty = False
        self._last_sync = time.monotonic() if now is None else now

    def close(self) -> None:
        if self._fd is not None:
            try:
                self.sync()
            finally:
                os.close(self._fd)
                self._fd = None
