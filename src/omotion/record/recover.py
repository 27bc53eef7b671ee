"""Finishing the files of a recording that died (``kill -9``, power cut, full disk).

The MCAP writer writes ``<stem>.mcap.partial`` until it closes; every flushed chunk in it is
complete. :func:`finish_unfinished` salvages each partial file of a folder into ``<stem>.mcap``
(``omotion recover``'s code) and says what was lost, comparing with the journal ``<stem>.raw.txt``,
which holds (almost) everything received: the samples it has beyond the MCAP are the loss, and
``omotion ingest`` of the journal still gives them.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

__all__ = ["finish_unfinished", "PARTIAL_SUFFIX"]

PARTIAL_SUFFIX = ".partial"


def _recover():
    for mod in ("omotion.mcap.tools", "omotion.mcap", "omotion.ingest.mcap_tools"):
        try:
            m = importlib.import_module(mod)
        except ImportError:
            continue
        if hasattr(m, "recover"):
            return m.recover
    raise ImportError("omotion's MCAP recover is not importable")


def finish_unfinished(out_dir: str | Path) -> list[dict[str, Any]]:
    """Salvage every ``*.mcap.partial`` of ``out_dir`` into its ``*.mcap``; one dict per file.

    Each dict: ``partial``, ``mcap``, ``journal``, ``status`` (``complete``: nothing lost),
    ``samples`` (IMU messages kept), ``messages_lost``, ``journal_samples`` and
    ``journal_samples_beyond`` (samples in the journal after the MCAP's last one; None without a
    readable journal), ``lost_s`` (their duration).
    """
    from ..ingest import read_raw
    from ..records import Recording

    out = []
    for partial in sorted(Path(out_dir).glob("*.mcap" + PARTIAL_SUFFIX)):
        final = partial.with_name(partial.name[: -len(PARTIAL_SUFFIX)])
        stem = final.name[: -len(".mcap")]
        journal = final.with_name(stem + ".raw.txt")
        rep = _recover()(partial, final, overwrite=True)
        imu = int(rep.per_topic.get("/imu/data_raw", 0))
        d: dict[str, Any] = {
            "partial": str(partial),
            "mcap": str(final),
            "journal": str(journal),
            "status": rep.status,
            "samples": imu,
            "messages_lost": int(rep.messages_lost),
            "journal_samples": None,
            "journal_samples_beyond": None,
            "lost_s": None,
        }
        if journal.exists():
            try:
                jr: Recording = read_raw(journal)
            except Exception:  # noqa: BLE001 - a journal that does not read is reported, not fatal here
                jr = None
            if jr is not None:
                from ..ingest.mcap_io import read_session

                have = read_session(final) if imu else None
                last = int(have.time_ns[-1]) if have is not None and len(have) else None
                beyond = jr.time_ns > last if last is not None else jr.time_ns == jr.time_ns
                d["journal_samples"] = len(jr)
                d["journal_samples_beyond"] = int(beyond.sum())
                if beyond.any():
                    tb = jr.time_ns[beyond]
                    d["lost_s"] = float((tb[-1] - tb[0]) / 1e9 + 1 / jr.sample_rate_hz)
                    if rep.status == "complete":
                        d["status"] = "samples lost (the journal has them)"
        partial.unlink()
        out.append(d)
    return out
