"""Raw data by reference: a fused file that names the session it was fused from instead of copying it.

A fused file written with ``source_session`` (what ``omotion fuse`` and ``omotion run`` write unless
``--standalone``) holds the orientation topics, the calibration and a metadata record
``omotion.source_session`` (:data:`~omotion.mcap.schemas.META_SOURCE`): the session's path relative
to the fused file's folder, its file name, sha256 and size, its IMU sample count and first/last sample
time. The raw topics (``/imu/data_raw``, ``/imu/mag``, ``/truth/orientation``, ``/imu/extra``) are read
from that session; ``/imu/mag_calibrated`` is recomputed from its ``/imu/mag`` with the calibration
(:meth:`omotion.records.MagCalibration.apply`, the rule the writer of self-contained files uses).

A reader resolves the session (:func:`resolve_source`): the path given by the caller, else the
recorded relative path beside the fused file; it refuses a missing session or one whose sha256 is not
the recorded one (never a silently different session). The hash of a verified file is kept in memory,
keyed by (real path, size, mtime_ns), so reading the same pair again does not hash it again.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import file_sha256
from ..errors import McapFormatError
from .schemas import META_SOURCE, TOPIC_IMU

__all__ = ["SourceSession", "source_session", "resolve_source", "verified_sha256"]

#: (real path, size, mtime_ns) → sha256 of files hashed in this process (memory only).
_HASHES: dict[tuple[str, int, int], str] = {}


def verified_sha256(path: str | os.PathLike[str]) -> str:
    """sha256 of ``path``, hashed once per (real path, size, mtime_ns) in this process."""
    p = os.path.realpath(path)
    st = os.stat(p)
    key = (p, st.st_size, st.st_mtime_ns)
    h = _HASHES.get(key)
    if h is None:
        h = file_sha256(p)
        if os.stat(p).st_mtime_ns == st.st_mtime_ns:  # not cached when the file changed while hashed
            _HASHES[key] = h
    return h


@dataclass(frozen=True)
class SourceSession:
    """The ``omotion.source_session`` record of a fused file by reference.

    ``relative_path``: POSIX path of the session from the fused file's folder (None when there is
    none, e.g. another drive); ``file_name``; ``sha256`` (64 hex digits) and ``bytes`` of the session
    file; ``samples``: its ``/imu/data_raw`` messages; ``first_time_ns`` / ``last_time_ns``: UTC epoch
    ns of its first and last sample; ``data_crc`` / ``summary_crc``: the session's own data-section and
    summary CRCs as its DataEnd and Footer records hold them (None in files written before they were
    recorded), for :func:`resolve_source` ``identity_only``.
    """

    relative_path: str | None
    file_name: str
    sha256: str
    bytes: int
    samples: int
    first_time_ns: int
    last_time_ns: int
    data_crc: int | None = None
    summary_crc: int | None = None

    def to_dict(self) -> dict[str, Any]:
        crcs = {} if self.data_crc is None else {"data_crc": self.data_crc, "summary_crc": self.summary_crc}
        return {
            "relative_path": self.relative_path,
            "file_name": self.file_name,
            "sha256": self.sha256,
            "bytes": self.bytes,
            "samples": self.samples,
            "first_time_ns": self.first_time_ns,
            "last_time_ns": self.last_time_ns,
            **crcs,
        }

    @classmethod
    def from_dict(cls, d: Any, where: str) -> SourceSession:
        try:
            return cls(
                relative_path=None if d.get("relative_path") is None else str(d["relative_path"]),
                file_name=str(d["file_name"]),
                sha256=str(d["sha256"]),
                bytes=int(d["bytes"]),
                samples=int(d["samples"]),
                first_time_ns=int(d["first_time_ns"]),
                last_time_ns=int(d["last_time_ns"]),
                data_crc=None if d.get("data_crc") is None else int(d["data_crc"]),
                summary_crc=None if d.get("summary_crc") is None else int(d["summary_crc"]),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise McapFormatError(
                f"unreadable {META_SOURCE} record ({exc!r})",
                where=where,
                expected="relative_path, file_name, sha256, bytes, samples, first_time_ns, last_time_ns",
                found=repr(d)[:200],
            ) from None


def source_session(session: str | os.PathLike[str], fused: str | os.PathLike[str]) -> SourceSession:
    """The record naming ``session`` from a fused file to be written at ``fused``.

    ``session`` must be a complete MCAP that holds the raw samples itself (a fused file by reference
    cannot be referenced: its raw data is in yet another file).
    """
    from ._format import open_mcap, read_summary

    s, f = Path(session), Path(fused)
    where = str(s)
    with open_mcap(s) as fh:
        _, _, summary = read_summary(fh, where)
    if summary is None or summary.statistics is None:
        raise McapFormatError(
            "the session to reference has no summary (unfinished?)",
            where=where,
            expected="a complete session.mcap",
        )
    ids = [cid for cid, ch in summary.channels.items() if ch.topic == TOPIC_IMU]
    if not ids:
        raise McapFormatError(
            "the session to reference holds no raw IMU samples (a fused file by reference?): "
            "fuse its session.mcap, or write a self-contained file (--standalone)",
            where=where,
            expected=f"a {TOPIC_IMU} channel",
            found=", ".join(sorted(ch.topic for ch in summary.channels.values())) or "no channels",
        )
    st = summary.statistics
    try:
        rel: str | None = Path(os.path.relpath(s.resolve(), f.resolve().parent)).as_posix()
    except ValueError:  # no relative path (another drive)
        rel = None
    crcs = recorded_crcs(s)
    return SourceSession(
        relative_path=rel,
        file_name=s.name,
        sha256=verified_sha256(s),
        bytes=s.stat().st_size,
        samples=int(st.channel_message_counts.get(ids[0], 0)),
        first_time_ns=int(st.message_start_time),
        last_time_ns=int(st.message_end_time),
        data_crc=None if crcs is None else crcs[0],
        summary_crc=None if crcs is None else crcs[1],
    )


def recorded_crcs(path: str | os.PathLike[str]) -> tuple[int, int] | None:
    """The data-section CRC (DataEnd) and summary CRC (Footer) an MCAP file records about itself, read
    from its last bytes (not computed); None when they are not where the specification puts them or
    not recorded (0).
    """
    import struct

    from ._format import _DATA_END_LEN, _FOOTER_LEN, MAGIC, Opcode

    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        if size < len(MAGIC) * 2 + _FOOTER_LEN + _DATA_END_LEN:
            return None
        footer_at = size - len(MAGIC) - _FOOTER_LEN
        f.seek(footer_at)
        footer = f.read(_FOOTER_LEN)
        if footer[0] != Opcode.FOOTER:
            return None
        summary_start, _, summary_crc = struct.unpack_from("<QQI", footer, 9)
        f.seek((summary_start or footer_at) - _DATA_END_LEN)
        data_end = f.read(_DATA_END_LEN)
    if len(data_end) != _DATA_END_LEN or data_end[0] != Opcode.DATA_END:
        return None
    (data_crc,) = struct.unpack_from("<I", data_end, 9)
    if not data_crc or not summary_crc:
        return None
    return int(data_crc), int(summary_crc)


def resolve_source(
    record: SourceSession,
    fused: str | os.PathLike[str],
    session: str | os.PathLike[str] | None = None,
    *,
    identity_only: bool = False,
) -> Path:
    """The session file a fused file by reference was fused from, verified.

    ``session`` (given by the caller: ``read_fused(..., session=...)``, ``--session``) wins; else the
    recorded relative path from the fused file's folder. A missing file, or one whose sha256 is not the
    recorded one, is a :class:`~omotion.errors.McapFormatError` naming both files.

    ``identity_only``: for a caller that reads none of the session's data (a report from fuse-time
    report data, :mod:`omotion.mcap.report_cache`): the file's size and the data-section and summary
    CRCs it records about itself must be the recorded ones (two reads of a few bytes), instead of its
    sha256 (a pass over the whole file). A record without those CRCs (older files) is checked by sha256.
    """
    f = Path(fused)
    short = record.sha256[:12]
    if session is not None:
        p = Path(session)
        how = "given"
    elif record.relative_path is not None:
        p = f.parent / record.relative_path
        how = "beside it"
    else:
        p = f.parent / record.file_name
        how = "beside it"
    if not p.is_file():
        raise McapFormatError(
            f"the fused file holds its raw data by reference, and the session it was fused from is not "
            f"{'found' if how == 'beside it' else 'there'} ({how}: {p}); give it with --session PATH "
            "(read_fused(..., session=PATH)), or keep the two files together",
            where=str(f),
            expected=f"{record.file_name} (sha256 {short}…, {record.samples} samples)",
            found="no such file",
        )
    size = p.stat().st_size
    if size != record.bytes:  # not the file (and never hash a large wrong one)
        raise McapFormatError(
            f"{p} is not the session {f.name} was fused from (its size differs: another or a changed "
            "file); give the right one with --session PATH, or fuse this session again",
            where=str(f),
            expected=f"{record.file_name} of {record.bytes} bytes (sha256 {short}…)",
            found=f"{p.name} of {size} bytes",
        )
    if identity_only and record.data_crc is not None:
        crcs = recorded_crcs(p)
        if crcs != (record.data_crc, record.summary_crc):
            got_crcs = "none" if crcs is None else f"{crcs[0]:#010x}/{crcs[1]:#010x}"
            raise McapFormatError(
                f"{p} is not the session {f.name} was fused from (its recorded CRCs differ: another or a "
                "changed file); give the right one with --session PATH, or fuse this session again",
                where=str(f),
                expected=f"{record.file_name} with data/summary CRCs "
                f"{record.data_crc:#010x}/{record.summary_crc or 0:#010x}",
                found=f"{p.name} with {got_crcs}",
            )
        return p
    got = verified_sha256(p)
    if got != record.sha256:
        raise McapFormatError(
            f"{p} is not the session {f.name} was fused from (its sha256 differs: another or a changed "
            "file); give the right one with --session PATH, or fuse this session again",
            where=str(f),
            expected=f"{record.file_name} with sha256 {record.sha256}",
            found=f"{p.name} with sha256 {got}",
        )
    return p
