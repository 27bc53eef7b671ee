"""A study's inputs and their order: which files of a study folder are sessions
(:func:`discover_sessions`), each one's device and start time read as cheaply as its format allows
(:func:`session_identity`), and the schedule that runs one device's sessions in start order while
other devices run in parallel (:func:`order_sessions`, :class:`SessionOrder`).

Split from :mod:`omotion.batch` (which runs the sessions and writes the study table) along that
concern; ``omotion.batch`` re-exports these names.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from .errors import BatchError

log = logging.getLogger("omotion.batch")

__all__ = [
    "RAW_SUFFIXES",
    "SESSION_SUFFIXES",
    "SessionOrder",
    "discover_sessions",
    "order_sessions",
    "session_identity",
]

#: File suffixes taken as sessions in a study folder.
RAW_SUFFIXES = (".txt", ".csv", ".tsv")
#: (Tyrex ``calib_mag_*`` folders are sessions too: see :func:`discover_sessions`.)
SESSION_SUFFIXES = RAW_SUFFIXES + (".mcap", ".hdf5", ".h5")


def _read_input(path: Path, profile: str | None):
    """A Recording from any format ``omotion ingest`` reads (a truth sidecar beside it attached)."""
    from .ingest import open_recording

    return open_recording(path, profile=profile)


def discover_sessions(study_dir: str | os.PathLike[str], *, exclude: Sequence[Path] = ()) -> list[Path]:
    """Session files of a study folder (recursively; raw exports, MCAPs, BROAD HDF5 trials and Tyrex
    ``calib_mag_*`` folders; hidden files, truth sidecars and anything under ``exclude`` skipped), sorted
    by relative path.
    """
    root = Path(study_dir)
    if not root.is_dir():
        raise BatchError(
            "study folder not found", where=root.name, expected="a folder of sessions", found="no such folder"
        )
    ex = [Path(e).resolve() for e in exclude]
    found = []
    folders: list[Path] = []  # Tyrex calib_mag_* folders: one session each, their files not listed
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root)
        if any(part.startswith(".") for part in rel.parts) or any(f in p.parents for f in folders):
            continue
        if (
            p.is_dir()
            and (p / "magnetometer.txt").is_file()
            and not any(e == p.resolve() or e in p.resolve().parents for e in ex)
        ):
            folders.append(p)
            found.append(p)
            continue
        if not p.is_file():
            continue
        if p.suffix.lower() not in SESSION_SUFFIXES or p.name.endswith(".truth.npz"):
            continue
        if p.suffix.lower() == ".mcap" and p.name in ("fused.mcap",):
            continue
        rp = p.resolve()
        if any(rp == e or e in rp.parents for e in ex):
            continue
        found.append(p)
    return found


def session_identity(path: Path, profile: str | None = None) -> tuple[str, str]:
    """(device serial, start time) of a session, read as cheaply as its format allows: the header of a
    raw export, the session metadata of an MCAP, else the whole recording. ("", "") when it cannot be
    read (its run will fail and say why).

    The study runner needs them before any session runs, to run the sessions of one device in start
    order (:func:`order_sessions`).
    """
    try:
        from .ingest.open import detect_format, text_profile

        text = text_profile(path, "auto", profile)
        if text is not None:  # the header alone (the reader's own header reading)
            from .ingest.profiles import load_profile
            from .ingest.raw_findings import _Findings
            from .ingest.raw_header import read_header
            from .ingest.raw_stream import RawFile

            with RawFile(path, path.name) as raw:
                head = raw.head()
            hdr = read_header(head, path.name, _Findings(path.name), load_profile(text), {})[0]
            return str(hdr.meta.get("serial") or "").strip(), str(hdr.meta.get("start_time") or "").strip()
        if detect_format(path) == "mcap":
            from .mcap import META_SESSION
            from .mcap.reader import read_metadata

            d = read_metadata(path).get(META_SESSION) or {}
            return str(d.get("serial") or "").strip(), str(d.get("start_time") or "").strip()
        info = _read_input(path, profile).info
        return str(info.serial or "").strip(), str(info.start_time or "")
    except Exception as exc:  # noqa: BLE001 - any unreadable input: no device order; its run reports it
        log.debug("%s: serial and start time not read (%s)", path.name, exc)
        return "", ""


def same_recordings(identities: Sequence[tuple[str, str]], names: Sequence[str]) -> list[list[str]]:
    """Groups (of two or more names) of the sessions that are one recording: the same device serial
    and the same start time (a device starts one session at a time). A copy of an export under
    another name, or an export beside its own session.mcap, would be counted twice in every study
    statistic. Sessions without a serial or a start time are never grouped.
    """
    groups: dict[tuple[str, str], list[str]] = {}
    for (serial, start), name in zip(identities, names, strict=True):
        if serial and start:
            groups.setdefault((serial, start), []).append(name)
    return [sorted(g) for g in groups.values() if len(g) > 1]


@dataclass(frozen=True)
class SessionOrder:
    """How a study's sessions are scheduled (indices into the study's session list).

    ``after[i]``: the session that must have finished before session ``i`` starts (the previous
    session of the same device, by start time), or None. ``priority``: every session, most urgent
    first: the longest remaining chain of its device first (input bytes of it and the sessions after
    it), so that the long work starts first and the queue does not end with one long session running
    alone.
    """

    after: tuple[int | None, ...]
    priority: tuple[int, ...]


def order_sessions(
    identities: Sequence[tuple[str, str]], sizes: Sequence[int], names: Sequence[str]
) -> SessionOrder:
    """The :class:`SessionOrder` of sessions with these (serial, start time), input sizes and names.

    The sessions of one serial form a chain in start order (undated ones last, by name): each may
    reuse a calibration filed by an earlier one (:func:`omotion.calibration.store.usable_for`), so
    it starts only when those have finished, whatever the executor and the timing; sessions of other
    devices (or without a serial) run in parallel.
    """
    from .calibration.store import _utc_text

    n = len(identities)
    chains: dict[str, list[int]] = {}
    for i, (serial, _) in enumerate(identities):
        if serial:
            chains.setdefault(serial, []).append(i)
    after: list[int | None] = [None] * n
    remaining = [int(x) for x in sizes]
    for members in chains.values():
        members.sort(key=lambda i: (_utc_text(identities[i][1]) or "~", names[i]))
        for a, b in zip(members, members[1:], strict=False):
            after[b] = a
        total = 0
        for i in reversed(members):
            total += int(sizes[i])
            remaining[i] = total
    priority = sorted(range(n), key=lambda i: (-remaining[i], names[i]))
    return SessionOrder(tuple(after), tuple(priority))


def _input_bytes(path: Path) -> int:
    try:
        if path.is_dir():
            return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
        return path.stat().st_size
    except OSError:
        return 0
