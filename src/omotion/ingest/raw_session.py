"""A raw text export streamed into its session MCAP: what ``omotion ingest`` does with a text file.

:func:`ingest_raw` reads the export once, in the blocks of :mod:`.raw_stream`, checks each block's rows
as it comes (:class:`~omotion.ingest.raw_assemble.RawAssembler`) and appends the samples to a
:class:`~omotion.mcap.SessionWriter` with ``defer_metadata``: the session info and the QC, known
only at the end of the file, are written in front of the data when the writer closes. The file is
the one ``write_session(read_raw(path))`` writes, byte for byte, and the errors are its errors, word
for word, raised in the same order (tests/ingest/test_raw_session.py); a failure anywhere leaves no
session file (the ``.partial`` and the spool are removed).

Memory: a few blocks of text, their parsed rows and samples, and the kept rows' time column and file
lines (16 bytes a sample), instead of the whole parsed table and the Recording (160 bytes a sample).

Read whole instead (``read_raw`` then ``write_session``, the same result): with a ``.truth.npz``
sidecar (matching it to the samples needs the whole time column first), and when a block-by-block
decision turns out to contradict the whole file (:class:`~omotion.ingest.raw_assemble.NeedsWholeFile`:
more than 10,000 rows out of time order, a text value in an extra column after its first samples,
an integer extra column holding ``-0``).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..conventions import NS_PER_S
from ..records import QCReport, Recording, SessionInfo
from .profiles import DeviceProfile
from .raw import _Body, _options, _parse_blocks, _truncated_after_header, read_raw
from .raw_assemble import AssembledBlock, NeedsWholeFile, RawAssembler
from .raw_findings import _Findings
from .raw_header import _merge, read_header
from .raw_stream import RawFile

__all__ = ["IngestedSession", "ingest_raw"]

#: Where a session goes: a ``*.mcap`` path or a folder, or a function of the session's name (called
#: once the header is read, before any sample is written).
Output = str | os.PathLike[str] | Callable[[str], Path]


@dataclasses.dataclass(frozen=True)
class IngestedSession:
    """What :func:`ingest_raw` wrote: the file, its session info and QC, the samples' times (N,) int64
    UTC epoch ns; ``streamed`` False when the file was read whole (see the module docstring).
    """

    path: Path
    info: SessionInfo
    qc: QCReport
    time_ns: np.ndarray
    has_truth: bool
    streamed: bool
    #: the extra columns kept and their dtypes (streamed: the blocks hold float64 until the end decides)
    extra_dtypes: dict[str, np.dtype] = dataclasses.field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.time_ns)

    @property
    def duration_s(self) -> float:
        return float((self.time_ns[-1] - self.time_ns[0]) / NS_PER_S) if len(self) > 1 else 0.0


def ingest_raw(
    path: str | os.PathLike[str],
    output: Output,
    profile: str | os.PathLike[str] | DeviceProfile | None = None,
    *,
    strict: bool = False,
    provenance: Mapping[str, Any] | None = None,
    overwrite: bool = False,
    truth: bool = True,
    edit_info: Callable[[SessionInfo], SessionInfo] | None = None,
    on_block: Callable[[Recording, int], None] | None = None,
    **overrides: Any,
) -> IngestedSession:
    """Read a raw export and write its session MCAP, block by block.

    Parameters
    ----------
    path, profile, strict, **overrides
        As for :func:`~omotion.ingest.read_raw`.
    output
        The session file (``*.mcap``), a folder (then ``session.mcap``), or a function of the
        session's name giving the file.
    provenance, overwrite
        As for :func:`~omotion.mcap.write_session`.
    truth
        Attach a ``<stem>.truth.npz`` sidecar beside ``path`` (as
        :func:`~omotion.ingest.open_recording` does).
    edit_info
        The session info as written, from the one read (``omotion ingest --location`` stores the
        sensor's segment in it).
    on_block
        Called with each block of samples as written (a Recording of its time, acc, gyr, mag and
        extra columns; its info a placeholder) and the index of its first sample; ``omotion run``
        keeps them instead of reading the file back. A whole-file read calls it once with index 0
        (also after blocks were given, when the stream falls back to it: start over at index 0).

    Raises
    ------
    IngestError, ConfigError, McapFormatError, OutputExistsError
        Those of ``write_session(read_raw(path))``, in its order; nothing is left at the output.
    """
    p, name, options, prof = _options(path, profile, overrides)
    if truth:
        from .truth import truth_path

        if truth_path(p).is_file():
            return _whole(p, output, prof, strict, provenance, overwrite, truth, options, edit_info, on_block)
    try:
        return _stream(p, name, output, prof, strict, provenance, overwrite, options, edit_info, on_block)
    except NeedsWholeFile:
        return _whole(p, output, prof, strict, provenance, overwrite, truth, options, edit_info, on_block)


def _resolve(output: Output, session: str) -> Path:
    from ..mcap.session import output_path

    out = output(session) if callable(output) else output
    return output_path(out, fused=False)


def _whole(
    p: Path,
    output: Output,
    prof: DeviceProfile,
    strict: bool,
    provenance: Mapping[str, Any] | None,
    overwrite: bool,
    truth: bool,
    options: dict[str, Any],
    edit_info: Callable[[SessionInfo], SessionInfo] | None = None,
    on_block: Callable[[Recording, int], None] | None = None,
) -> IngestedSession:
    """``write_session(read_raw(p))`` (with the truth sidecar), the reference the stream equals."""
    from ..mcap import write_session

    rec = read_raw(p, prof, strict=strict, **options)
    if truth:
        from .truth import load_truth, truth_path

        sidecar = truth_path(p)
        if sidecar.is_file():
            rec = dataclasses.replace(rec, truth=load_truth(sidecar, rec))
    if edit_info is not None:
        rec = dataclasses.replace(rec, info=edit_info(rec.info))
    out = write_session(rec, _resolve(output, rec.info.session), provenance=provenance, overwrite=overwrite)
    if on_block is not None:
        on_block(rec, 0)
    return IngestedSession(out, rec.info, rec.qc, rec.time_ns, rec.truth is not None, streamed=False)


def _stream(
    p: Path,
    name: str,
    output: Output,
    prof: DeviceProfile,
    strict: bool,
    provenance: Mapping[str, Any] | None,
    overwrite: bool,
    options: dict[str, Any],
    edit_info: Callable[[SessionInfo], SessionInfo] | None = None,
    on_block: Callable[[Recording, int], None] | None = None,
) -> IngestedSession:
    from ..mcap._topics import extra_columns
    from ..mcap.session import PARTIAL_SUFFIX, SessionWriter, check_times

    findings = _Findings(name)
    writer: SessionWriter | None = None
    with RawFile(p, name) as raw:
        head = raw.head()
        hdr, layout, factors, units = read_header(head, name, findings, prof, options)
        header_kinds = list(findings.kinds)
        session = _merge("session", hdr, options, name)[0]
        out = _resolve(output, str(session) if session is not None and str(session) else p.stem)
        where = str(out)
        partial = out.with_name(out.name + PARTIAL_SUFFIX)
        # an output that exists: the whole-file path reads first and then refuses it; so does this one
        blocked = not overwrite and (out.exists() or partial.exists())
        asm = RawAssembler(
            layout, hdr, prof, options, factors, units, findings,
            strict=strict, name=name, path=p, colnames=hdr.raw_columns, stream=True,
        )  # fmt: skip
        placeholder = SessionInfo(session=str(session or p.stem))
        given = 0  # samples handed to on_block so far

        def put(blk: AssembledBlock) -> None:
            nonlocal writer, blocked
            if blocked:
                return
            t = blk.time_ns
            if t[0] < 0 or t[-1] >= (2**31) * NS_PER_S:
                # write_session's check_times refuses these times, after the reader's checks: stop
                # writing here and let the check below raise its error when the reader has none
                blocked = True
                if writer is not None:
                    writer.abort()
                    writer = None
                return
            if writer is None:
                cols = extra_columns({c: np.zeros(0) for c in blk.extra}, 0, where) if blk.extra else []
                writer = SessionWriter(
                    out,
                    placeholder,
                    provenance=provenance,
                    overwrite=overwrite,
                    with_mag=blk.mag is not None,
                    extra_fields=cols,
                    defer_metadata=True,
                )
                writer.set_qc(QCReport())  # its place in front of the data; the real one at the end
            # the block's arrays are the assembler's new arrays, never changed after ``feed``: the writer's
            # threads compress its chunks while the next block is parsed (wait=False), and ``on_block``
            # only reads them
            block = Recording(
                time_ns=t, acc=blk.acc, gyr=blk.gyr, mag=blk.mag, info=placeholder, extra=blk.extra
            )
            writer.append(block, wait=False)
            if on_block is not None:
                nonlocal given
                on_block(block, given)
                given += len(t)

        try:
            body = _Body()
            for table, lines, size in _parse_blocks(raw, head, hdr, layout, prof, findings, name, body):
                if not asm.n and len(table):  # the rows to expect, from the bytes per row so far
                    asm.reserve(int((raw.size - hdr.body_offset) / max(size / len(table), 1.0) * 1.1) + 1024)
                blk = asm.feed(table, lines, body.bad_extra)
                del table, lines
                if blk is not None:
                    put(blk)
            blk = asm.end()
            if blk is not None:
                put(blk)
            sha = raw.hexdigest()
            _truncated_after_header(findings, header_kinds)
            res = asm.result(body.rows_read, body.bad_extra)
            info = dataclasses.replace(res.info, source_sha256=sha)
            if edit_info is not None:
                info = edit_info(info)
            check_times(res.time_ns, where)
            if writer is None:  # an output that exists (refused here, as write_session does)
                writer = SessionWriter(out, info, provenance=provenance, overwrite=overwrite)
            writer.set_info(info)
            writer.set_qc(res.qc)
            if res.extra_dtypes:
                zeros = {c: np.zeros(0, dtype=dt) for c, dt in res.extra_dtypes.items()}
                writer.set_extra_columns(extra_columns(zeros, 0, where))
            writer.close()
        except BaseException as exc:
            if isinstance(exc, OSError) and exc.filename is None:
                exc.filename = where  # a failed write (ENOSPC, EIO) names no file: name the output
            if writer is not None:
                writer.abort()
            raise
    return IngestedSession(
        writer.path, info, res.qc, res.time_ns, False, True, extra_dtypes=dict(res.extra_dtypes)
    )
