"""The recording of ``omotion run``, read once and written as ``session.mcap`` in bounded memory.

:func:`open_for_run` is the run's first stage (:func:`omotion.batch.run_session`): it returns the
:class:`~omotion.records.Recording` the later stages use, with ``session.mcap`` written beside it.
A raw text export (the format of day-long home recordings) is streamed into the session file block
by block (:func:`omotion.ingest.raw_session.ingest_raw`, ``omotion ingest``'s path) and the blocks
as written are copied into the Recording's arrays as they come (``ingest_raw(on_block=...)``): the
peak holds the recording's arrays (80 B a sample) and the stream's per-sample columns,
not the whole-file reader's parsed table beside the Recording (2.5 GB at 24 h at 100 Hz), nor what
reading the file back costs (``read_session``: 2.4 GB at 24 h). The Recording is the one
:func:`omotion.ingest.open_recording` returns, bit for bit, info and QC alike, and the session file
the same bytes as ``write_session(open_recording(...))`` (tests/test_runinput.py).

The whole-file path stays for what the stream does not cover: binary formats (MCAP, BROAD HDF5, Tyrex
folders) and a raw export with a simulator's ``.truth.npz`` sidecar (ingest matches it on the whole
time column, so it reads whole anyway).

Above ``omotion._spill.SPILL_BYTES`` (64 MiB an array: from ~2.8 M samples, 7.8 h at 100 Hz) the
recording's arrays live in an unlinked memory-mapped temporary file and are registered at rest:
between the run's stages (``omotion._memory.trim``, after the read and before each filter) their
pages leave the process's memory, and each stage faults back in what it reads (the smoother drops
what it has read as it goes). The values are the same (tests/test_runinput.py).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from ._memory import trim
from ._spill import _Store, release_rows, rest
from .errors import IngestError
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
    from .mcap import write_session

    if not streams(src, profile):
        from .studyplan import _read_input

        rec = _read_input(src, profile)
        planned = plan(rec)
        write_session(rec, session_path, provenance=provenance(planned), overwrite=True)
        return rec, planned
    from .ingest.open import text_profile
    from .ingest.raw_session import ingest_raw

    before = provenance(None)
    kept = _Blocks(_rows_hint(src))
    prof = text_profile(src, profile=profile)
    ing = ingest_raw(src, session_path, prof, provenance=before, overwrite=True, truth=False, on_block=kept)
    try:
        rec = kept.recording(ing)
        planned = plan(rec)
    except BaseException:
        with contextlib.suppress(OSError):
            session_path.unlink()
        raise
    trim()  # the stream's freed blocks back to the OS (omotion._memory)
    prov = provenance(planned)
    if dict(prov) != dict(before):
        write_session(rec, session_path, provenance=prov, overwrite=True)
    return rec, planned


def _array(shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
    """An empty array of the recording: in memory, or above ``omotion._spill.SPILL_BYTES`` in a
    memory-mapped temporary file (pages never written are never resident, as in memory), whose
    pages leave the process between the run's stages (``omotion._memory.trim``) and come back as a
    stage reads them.
    """
    return _Store({"a": (shape, np.dtype(dtype))}).arrays["a"]


def _rows_hint(src: Path) -> int:
    """The rows to expect in ``src``: its size over the bytes per line of its first MiB, + 25 %."""
    size = src.stat().st_size
    with src.open("rb") as fh:
        head = fh.read(1 << 20)
    lines = max(head.count(b"\n"), 1)
    return int(size / (len(head) / lines) * 1.25) + 4096


class _Blocks:
    """The blocks ``ingest_raw`` writes (its ``on_block``), copied as they come into arrays sized
    for the whole session (:func:`_rows_hint`; pages never written are never resident, and a longer
    session grows them), so that each block's own arrays are freed at once.
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = max(int(capacity), 1)
        self.arrays: dict[str, np.ndarray | None] = {}
        self.pos = 0

    def __call__(self, block: Recording, start: int) -> None:
        fields = {"acc": block.acc, "gyr": block.gyr, "mag": block.mag,
                  **{f"extra.{k}": v for k, v in (block.extra or {}).items()}}  # fmt: skip
        if start == 0:  # the first block, or the whole-file path after a fallback: start over
            self.pos = 0
            cap = max(self.capacity, len(block.time_ns))
            self.arrays = {
                k: None if a is None else _array((cap, *np.shape(a)[1:]), np.asarray(a).dtype)
                for k, a in fields.items()
            }
        if start != self.pos or fields.keys() != self.arrays.keys():
            raise IngestError(
                "blocks of the stream out of order or of another layout",
                where=block.info.session,
                expected=f"a block from sample {self.pos} with {', '.join(self.arrays)}",
                found=f"one from sample {start} with {', '.join(fields)}",
            )
        m = len(block.time_ns)
        for k, a in fields.items():
            dst = self.arrays[k]
            if (dst is None) != (a is None):
                raise IngestError(f"{k} present in some blocks of the stream only", where=block.info.session)
            if dst is None:
                continue
            if self.pos + m > len(dst):  # more rows than the hint: grow (a copy, rare)
                grown = _array((max(2 * len(dst), self.pos + m), *dst.shape[1:]), dst.dtype)
                grown[: self.pos] = dst[: self.pos]
                release_rows(grown, 0, self.pos)
                self.arrays[k] = dst = grown
            dst[self.pos : self.pos + m] = a
            release_rows(dst, self.pos, self.pos + m)  # spilled: written, out of the process's memory
        self.pos += m

    def recording(self, ingested: Any) -> Recording:
        """The Recording of ``ingested`` (an ``IngestedSession``): its info, QC and time column and the
        samples of the blocks.
        """
        n = len(ingested.time_ns)
        where = ingested.info.session
        if self.pos != n:
            raise IngestError(
                "the stream's blocks do not cover the session", where=where, expected=f"{n} samples",
                found=str(self.pos),
            )  # fmt: skip
        joined = {k: None if a is None else rest(a[:n]) for k, a in self.arrays.items()}
        self.arrays = {}
        extra = {k[len("extra.") :]: v for k, v in joined.items() if k.startswith("extra.")}
        if ingested.streamed:  # the columns kept and their dtypes, decided at the end (as read_raw does)
            extra = {
                c: extra[c].astype(dt) if dt != extra[c].dtype else extra[c]
                for c, dt in ingested.extra_dtypes.items()
            }
        return Recording(
            time_ns=np.asarray(ingested.time_ns),
            acc=joined.get("acc", np.empty((0, 3))),
            gyr=joined.get("gyr", np.empty((0, 3))),
            mag=joined.get("mag"),
            info=ingested.info,
            qc=ingested.qc,
            extra=extra,
        )
