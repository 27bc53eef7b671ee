"""The recording of ``omotion run``, read once and written as ``session.mcap`` in bounded memory.

:func:`open_for_run` is the run's first stage (:func:`omotion.batch.run_session`): it returns the
:class:`~omotion.records.Recording` the later stages use, with ``session.mcap`` written beside it.
A raw text export (the format of day-long home recordings) is streamed into the session file block
by block (:func:`omotion.ingest.raw_session.ingest_raw`, ``omotion ingest``'s path) and the recording
read back from that file (:func:`omotion.mcap.read_session`): the peak holds the recording's arrays
(80 B a sample) and the stream's per-sample columns, never the parsed text table beside the
Recording (the whole-file reader's 160 B a sample, 2.5 GB at 24 h at 100 Hz). The recording read back
is the one :func:`omotion.ingest.open_recording` returns, array for array and info/QC alike, and
the session file the same bytes as ``write_session(open_recording(...))`` (tests/test_runinput.py).

The whole-file path stays for what the stream does not cover: binary formats (MCAP, BROAD HDF5, Tyrex
folders) and a raw export with a simulator's ``.truth.npz`` sidecar (ingest matches it on the whole
time column, so it reads whole anyway).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

from .records import Recording

P = TypeVar("P")


def streams(src: Path, profile: str | None) -> bool:
    """Whether :func:`open_for_run` streams ``src``: a raw text export without a truth sidecar."""
    from .ingest.open import text_profile
    from .ingest.truth import truth_path

    return src.is_file() and text_profile(src, profile=profile) is not None and not truth_path(src).is_file()


def open_for_run(
    src: Path,
    session_path: Path,
    *,
    profile: str | None,
    plan: Callable[[Recording], P],
    provenance: Callable[[P | None], Mapping[str, Any]],
) -> tuple[Recording, P]:
    """Read ``src``, decide ``plan(recording)``, write ``session_path`` with ``provenance(plan)``
    (``provenance(None)``: before anything is planned).

    ``plan`` may refuse the recording (raise): nothing is left at ``session_path`` then, as when the
    session file was written only after it (the whole-file path's order). With the stream, the file is
    written first with ``provenance(None)`` and the recording read back from it; if ``provenance(plan)``
    differs from the one written (``plan`` found more, e.g. a ``--location`` segment named in the
    session's metadata), the file is written again from the recording (the same bytes as the
    whole-file path).
    """
    from .mcap import read_session, write_session

    if not streams(src, profile):
        from .studyplan import _read_input

        rec = _read_input(src, profile)
        planned = plan(rec)
        write_session(rec, session_path, provenance=provenance(planned), overwrite=True)
        return rec, planned
    from .ingest.open import text_profile
    from .ingest.raw_session import ingest_raw

    before = provenance(None)
    prof = text_profile(src, profile=profile)
    ingest_raw(src, session_path, prof, provenance=before, overwrite=True, truth=False)
    try:
        rec = read_session(session_path)
        planned = plan(rec)
    except BaseException:
        with contextlib.suppress(OSError):
            session_path.unlink()
        raise
    prov = provenance(planned)
    if dict(prov) != dict(before):
        write_session(rec, session_path, provenance=prov, overwrite=True)
    return rec, planned
