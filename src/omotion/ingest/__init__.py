"""ingest stage: raw readers (O-Motion export, generic CSV, BROAD HDF5), device profiles, the raw
writer, and (lazily, from :mod:`omotion.mcap`) the MCAP session functions.

Public API::

    read_raw(path, profile=None, *, strict=False, **overrides) -> Recording
    write_raw(recording, path, variant=RawVariant(), *, overwrite=False) -> Path
    load_profile(name_or_path) -> DeviceProfile
    read_broad(path) -> Recording
    write_session(recording, path, ...) -> Path      # omotion.mcap
    read_session(path) -> Recording                  # omotion.mcap
"""

from __future__ import annotations

import importlib
from typing import Any

from .profiles import DeviceProfile, load_profile
from .raw import read_raw
from .rawwrite import RawVariant, write_raw

__all__ = [
    "read_raw",
    "write_raw",
    "RawVariant",
    "DeviceProfile",
    "load_profile",
    "read_broad",
    "write_session",
    "read_session",
]

# name -> module: imported on first use, so that this package works before (or without) them
_LAZY = {
    "read_broad": "omotion.ingest.broad",
    "write_session": "omotion.mcap",
    "read_session": "omotion.mcap",
}


def __getattr__(name: str) -> Any:
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'omotion.ingest' has no attribute {name!r}")
    return getattr(importlib.import_module(mod), name)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
