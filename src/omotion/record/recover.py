"""Finishing the files of a recording that died (``kill -9``, power cut, full disk).

The MCAP writer writes ``<stem>.mcap.partial`` until it closes; every flushed chunk in it is
complete (flushed at least every second). The journal ``<stem>.raw.txt`` holds every line the
recorder had received up to its last block (0.1 s), and ingests to the same samples bit for bit.
:func:`finish_unfinished` therefore finishes ``<stem>.mcap`` from whichever holds more samples:
the journal (read by ``omotion ingest``'s reader and written by its MCAP writer) or, when the
journal is missing or unreadable, the chunks salvaged from the partial file (``omotion recover``'s
code). Either way the end of the recording (its QC record, the recorder's end metadata) is lost: the
caller exits 3.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from ..mcap import PARTIAL_SUFFIX

__all__ = ["finish_unfinished"]


def _recover():
    from ..mcap import recover

    return recover


def finish_unfinished(out_dir: str | Path) -> list[dict[str, Any]]:
    """Finish every ``*.mcap.partial`` of ``out_dir`` (and every journal without its MCAP) as its
    ``*.mcap``; one dict per file.

    Each dict: ``partial``, ``mcap``, ``journal``, ``finished_from`` (``journal``, ``mcap`` or
    ``nothing``), ``samples`` (in the finished file), ``mcap_samples`` (salvageable from the partial
    file), ``journal_samples`` (None without a readable journal), ``journal_error``.
    """
    from ..errors import OmotionError
    from ..ingest import read_raw
    from ..mcap import write_session

    out = []
    folder = Path(out_dir)
    stems = {p.name[: -len(".mcap" + PARTIAL_SUFFIX)] for p in folder.glob("*.mcap" + PARTIAL_SUFFIX)}
    # a journal without its MCAP: the writer died before its first flush (nothing of the MCAP is durable)
    stems |= {
        p.name[: -len(".raw.txt")]
        for p in folder.glob("*.raw.txt")
        if not (folder / (p.name[: -len(".raw.txt")] + ".mcap")).exists()
    }
    for stem in sorted(stems):
        final = folder / f"{stem}.mcap"
        partial = final.with_name(final.name + PARTIAL_SUFFIX)
        journal = final.with_name(stem + ".raw.txt")
        salvage = final.with_name(stem + ".salvaged.mcap")
        d: dict[str, Any] = {
            "partial": str(partial),
            "mcap": str(final),
            "journal": str(journal),
            "finished_from": "nothing",
            "samples": 0,
            "mcap_samples": 0,
            "journal_samples": None,
            "journal_error": "",
        }
        salvaged = 0
        if partial.exists():
            try:
                rep = _recover()(partial, salvage, overwrite=True)
                salvaged = int(rep.per_topic.get("/imu/data_raw", 0))
            except OmotionError:
                salvage.unlink(missing_ok=True)
            partial.unlink()  # salvaged (or unreadable); the MCAP writer below uses this name too
        d["mcap_samples"] = salvaged
        jrec = None
        if journal.exists():
            try:
                jrec = read_raw(journal)
                d["journal_samples"] = len(jrec)
            except OmotionError as exc:
                d["journal_error"] = str(exc)
        if jrec is not None and len(jrec) >= salvaged:
            write_session(
                jrec,
                final,
                overwrite=True,
                provenance={
                    "finished_by": "omotion record (after an interrupted recording)",
                    "finished_from": journal.name,
                },
            )
            d["finished_from"], d["samples"] = "journal", len(jrec)
            salvage.unlink(missing_ok=True)
        elif salvaged:
            os.replace(salvage, final)
            d["finished_from"], d["samples"] = "mcap", salvaged
        out.append(d)
    return out
