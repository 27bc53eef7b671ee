"""The raw reader's one pass over the file: blocks of whole lines, hashed as they are read, with the
NUL, line-length and header-size checks made on each block, so that no input makes ingest hold more
than a few blocks of text (a 200 MB line without a newline, a header of a million lines, a file of
garbage are refused after at most a block or two). The fault table is in :mod:`omotion.ingest.raw`.

The file is read front to back once (sha256 updated per block: no second pass); the only other
reads are a few ``pread`` calls at its end (the trailing whitespace and the last line, to know before
parsing whether that line was cut short) and, only when some block needs the line-by-line path, one
count of the newlines of the rest of the body (the bad-row limit depends on the number of lines).
"""

from __future__ import annotations

import errno
import hashlib
import os
import queue
import threading
from collections.abc import Iterator
from pathlib import Path

from ..errors import IngestError
from .raw_findings import MAX_LINE_BYTES, NEWLINE
from .raw_header import _count_byte, _long_line

#: Bytes read per block (1 MiB, ~10,000 rows of the export): a block's text, its parse and its table
#: stay a few MB whatever the file's length. Not larger: from ~2 MiB on, pandas' tokenizer grows its
#: buffers into fresh pages for every block (1 h export, ``omotion ingest``: 8,900 page faults at 1 MiB,
#: 26,600 at 2 MiB, 29,700 at 4 MiB; peak RSS 106 / 123 / 144 MB); not smaller: pandas' per-call
#: cost (~0.5 ms) then shows (512 kB blocks: +25 % calling-thread CPU). docs/decisions.md, "Ingest
#: overlap". With the reader's own parser (pandas only where it declines) 512 kB-2 MiB cost the same
#: CPU within this machine's noise, 256 kB more ("A parser of our own").
BLOCK_BYTES = 1 << 20
#: Most lines before the column header row (an export has ~20 ``#`` lines): a longer header is not an
#: export (a log, a file of comments) and is refused before anything else is read.
MAX_HEADER_LINES = 10_000
#: Most bytes before the end of the column header row (4 MiB).
MAX_HEADER_BYTES = 1 << 22
#: What the empty-file check takes for whitespace (``re``'s ``\s`` on bytes).
_SPACE = b" \t\n\r\f\v"
#: What the tail checks strip (tabs are kept: in a tab-delimited file they are empty fields).
_TRAILING = b" \r\n"


def open_raw(path: Path, name: str) -> tuple[int, int]:
    """Open ``path`` read-only: (file descriptor, size); the not-found / not-a-file errors."""
    try:
        path.stat()
    except FileNotFoundError:
        dangling = path.is_symlink()
        raise IngestError(
            "raw file not found" + (" (a symbolic link to a missing file)" if dangling else ""),
            where=str(path),
            expected="an existing O-Motion export",
        ) from None
    except OSError as exc:  # a symbolic link loop (ELOOP), a name too long, a permission on a folder
        raise IngestError(
            f"cannot open the raw file: {exc.strerror}",
            where=str(path),
            expected="a readable O-Motion export",
            found=errno.errorcode.get(exc.errno or 0, str(exc.errno)),
        ) from None
    if not path.is_file():
        raise IngestError(
            "not a regular file",
            where=str(path),
            expected="an O-Motion text export",
            found="a directory or special file",
        )
    fd = os.open(path, os.O_RDONLY)  # read-only: the raw file is never modified
    return fd, os.fstat(fd).st_size


class RawFile:
    """A raw export read once, front to back, in blocks (sha256 as it is read)."""

    def __init__(self, path: Path, name: str, block_bytes: int | None = None) -> None:
        self.name = name
        self.fd, self.size = open_raw(path, name)
        self.block = max(1, int(block_bytes or BLOCK_BYTES))
        self._sha = hashlib.sha256()
        # the hash runs on a thread beside the parse (hashlib releases the GIL on large buffers); the
        # queue holds at most a few blocks, so memory stays bounded when the parse is faster
        self._todo: queue.Queue[bytes | None] = queue.Queue(maxsize=4)
        self._hasher = threading.Thread(target=self._hash, daemon=True, name="omotion-sha256")
        self._hasher.start()
        self.pos = 0  # bytes read (and hashed) so far

    def _hash(self) -> None:
        while (b := self._todo.get()) is not None:
            self._sha.update(b)

    def _stop_hashing(self) -> None:
        if self._hasher.is_alive():
            self._todo.put(None)
            self._hasher.join()

    def close(self) -> None:
        self._stop_hashing()
        os.close(self.fd)

    def __enter__(self) -> RawFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # reading --------------------------------------------------------------------------------------
    def read(self, n: int | None = None) -> bytes:
        """The next ``n`` bytes (a block by default), hashed and checked for a NUL byte."""
        n = self.block if n is None else n
        b = os.read(self.fd, min(n, max(self.size - self.pos, 1)))  # no buffer larger than the file
        if b:
            nul = b.find(b"\x00")
            if nul >= 0:
                raise IngestError(
                    "binary file",
                    where=f"{self.name}:{self.count_lines(0, self.pos) + b.count(NEWLINE, 0, nul) + 1}",
                    expected="a text export (UTF-8)",
                    found=f"a NUL byte at byte offset {self.pos + nul}",
                )
            self._todo.put(b)
            self.pos += len(b)
        return b

    def hexdigest(self) -> str:
        """sha256 of the whole file (the rest is read, and checked, first)."""
        while self.pos < self.size:
            if not self.read():
                break
        self._stop_hashing()
        return self._sha.hexdigest()

    def pread(self, lo: int, hi: int) -> bytes:
        return os.pread(self.fd, max(0, hi - lo), lo)

    # the end of the file, read before the pass ------------------------------------------------------
    def rstrip(self, lo: int, hi: int, chars: bytes = _TRAILING) -> int:
        """End offset of the file's bytes ``[lo, hi)`` without trailing ``chars`` (read backwards)."""
        while hi > lo:
            a = max(lo, hi - (1 << 20))
            piece = self.pread(a, hi).rstrip(chars)
            if piece:
                return a + len(piece)
            hi = a
        return hi

    def line_start(self, lo: int, end: int) -> int | None:
        """Offset of the start of the line that ends at ``end`` (not before ``lo``); None when that line is
        longer than :data:`MAX_LINE_BYTES` (the pass then refuses it with its line number).
        """
        a = max(lo, end - MAX_LINE_BYTES - 1)
        nl = self.pread(a, end).rfind(NEWLINE)
        if nl >= 0:
            return a + nl + 1
        return lo if a == lo else None

    def count_lines(self, lo: int, hi: int) -> int:
        """Newlines in the file's bytes ``[lo, hi)`` (a counting read, not kept)."""
        n = 0
        while lo < hi:
            b = self.pread(lo, min(hi, lo + (1 << 22)))
            if not b:
                break
            n += _count_byte(b, NEWLINE, 0, len(b))
            lo += len(b)
        return n

    # the pass -----------------------------------------------------------------------------------------
    def too_long(self, buf: bytes, at: int, line: int) -> IngestError:
        """The "line too long" error for the line starting at ``buf[at:]`` (file line ``line``); the rest
        of that line is read to measure it (and dropped: memory stays bounded).
        """
        nxt = buf.find(NEWLINE, at)
        length = (len(buf) if nxt < 0 else nxt) - at
        while nxt < 0:
            more = self.read()
            if not more:
                break
            nxt = more.find(NEWLINE)
            length += len(more) if nxt < 0 else nxt
        return IngestError(
            "line too long",
            where=f"{self.name}:{line}",
            expected=f"lines of at most {MAX_LINE_BYTES:,} bytes (an export row is ~100 bytes)",
            found=f"{length:,} bytes" + (" without a newline" if nxt < 0 else ""),
        )

    def head(self) -> bytes:
        """The start of the file up to the end of its column header row (or the whole file if shorter),
        with the empty, UTF-16, NUL, line-length and header-size checks; at least one block.
        """
        if self.rstrip(0, self.size, _SPACE) == 0:
            raise IngestError(
                "empty file",
                where=self.name,
                expected="an O-Motion text export with a column header row",
                found=f"{self.size} bytes{' of whitespace' if self.size else ''}",
            )
        if self.pread(0, 2) in (b"\xff\xfe", b"\xfe\xff"):  # before the NUL check: UTF-16 has NULs
            raise IngestError(
                "UTF-16 text (as Excel's 'Unicode text' saves it)",
                where=self.name,
                expected="UTF-8 text: save the export again as UTF-8 or CSV",
                found="a UTF-16 byte order mark",
            )
        buf = self.read()
        while len(buf) < 3 and self.pos < self.size:  # enough to see a UTF-8 BOM (tiny test blocks)
            buf += self.read()
        pos = 3 if buf.startswith(b"\xef\xbb\xbf") else 0
        lines = 0
        while True:
            long_at = _long_line(buf, MAX_LINE_BYTES)
            if long_at >= 0:
                raise self.too_long(buf, long_at, buf.count(NEWLINE, 0, long_at) + 1)
            # walk the '#' and blank lines to the first other line: the column header row
            while True:
                end = buf.find(NEWLINE, pos)
                if end < 0:
                    break
                text = buf[pos:end].strip()
                lines += 1
                if text and not text.startswith(b"#"):
                    return buf
                if lines > MAX_HEADER_LINES:
                    raise IngestError(
                        "header too long",
                        where=f"{self.name}:{lines}",
                        expected=f"the column header row within the first {MAX_HEADER_LINES:,} lines "
                        "(an export has ~20 '#' lines)",
                        found=f"{lines:,} '#' or blank lines and no column header row yet",
                    )
                pos = end + 1
            if self.pos >= self.size:
                return buf  # no newline after the last line: the header parser says what is missing
            if len(buf) > MAX_HEADER_BYTES:
                raise IngestError(
                    "header too long",
                    where=f"{self.name}:{lines + 1}",
                    expected=f"the column header row within the first {MAX_HEADER_BYTES:,} bytes",
                    found=f"{len(buf):,} bytes of '#' or blank lines and no column header row yet",
                )
            buf += self.read()

    def blocks(
        self, carry: bytes, start: int, first_line: int, stop: int
    ) -> Iterator[tuple[bytes, int, int]]:
        """Blocks of whole lines of the file's bytes ``[start, stop)``: (block, its first line number, its
        file offset).

        ``carry`` holds the bytes from ``start`` already read (the rest of the head). Every line is
        checked against :data:`MAX_LINE_BYTES` as it arrives; a block ends after a newline, the last one
        at ``stop`` (no newline needed). After the last block the rest of the file (up to the end) is
        read and checked too, so the hash covers it.
        """
        buf, at, line = carry, start, first_line  # buf holds the file's bytes [at, at + len(buf))
        while at < stop:
            # read on until the buffer holds a newline, reaches ``stop`` or is longer than any line may be
            while at + len(buf) < stop and buf.rfind(NEWLINE) < 0 and len(buf) <= MAX_LINE_BYTES:
                more = self.read()
                if not more:
                    break
                buf += more
            long_at = _long_line(buf, MAX_LINE_BYTES)
            if long_at >= 0:
                raise self.too_long(buf, long_at, line + buf.count(NEWLINE, 0, long_at))
            if at + len(buf) >= stop:
                yield buf[: stop - at], line, at
                buf = buf[stop - at :]
                break
            cut = buf.rfind(NEWLINE) + 1
            if cut == 0:  # pragma: no cover - the loop above reads until a newline or the end
                break
            block, buf = buf[:cut], buf[cut:]
            yield block, line, at
            line += _count_byte(block, NEWLINE, 0, len(block))
            at += cut
            if len(buf) < self.block and self.pos < self.size:
                buf += self.read()
        # the tail after ``stop`` (a cut-short last line, trailing blank lines): read, hashed, checked
        while True:
            long_at = _long_line(buf, MAX_LINE_BYTES)
            if long_at >= 0:
                at_file = self.pos - len(buf) + long_at  # the line's offset in the file
                raise self.too_long(buf, long_at, self.count_lines(0, at_file) + 1)
            more = self.read()
            if not more:
                return
            nl = buf.rfind(NEWLINE)
            buf = buf[nl + 1 :] + more
