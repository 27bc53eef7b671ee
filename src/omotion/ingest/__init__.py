"""ingest stage: raw readers (O-Motion export, generic CSV, BROAD HDF5, Tyrex sweeps), device profiles,
the raw writer, the truth sidecar, and (lazily, from :mod:`omotion.mcap`) the MCAP session functions.

:func:`open_recording` is the one way in: every command opens its inputs with it (formats and their
detection in :mod:`omotion.ingest.open`).

Public API::

    open_recording(path, format="auto", profile=None, *, strict=False, truth=True, **options) -> Recording
    open_sensors({name: path}, ..., align="gyro") -> ({name: Recording}, ClockAlignment)  # one session
    detect_format(path) -> str                       # what format="auto" sees
    read_raw(path, profile=None, *, strict=False, **overrides) -> Recording
    write_raw(recording, path, variant=RawVariant(), *, overwrite=False) -> Path
    load_profile(name_or_path) -> DeviceProfile
    read_broad(path) -> Recording
    write_session(recording, path, ...) -> Path      # omotion.mcap
    read_session(path) -> Recording                  # omotion.mcap
    save_truth / load_truth / truth_path             # omotion.ingest.truth (<stem>.truth.npz)
"""

from __future__ import annotations

import importlib
from typing import Any

from .open import FORMATS as RECORDING_FORMATS
from .open import detect_format, open_recording, open_sensors, session_name
from .profiles import DeviceProfile, load_profile
from .raw import read_raw
from .rawwrite import RawVariant, write_raw

__all__ = [
    "RECORDING_FORMATS",
    "detect_format",
    "open_recording",
    "open_sensors",
    "session_name",
    "read_raw",
    "write_raw",
    "RawVariant",
    "DeviceProfile",
    "load_profile",
    "read_broad",
    "write_session",
    "read_session",
    "save_truth",
    "load_truth",
    "truth_path",
]

# name -> module: imported on first use, so that this package works before (or without) them
_LAZY = {
    "read_broad": "omotion.ingest.broad",
    "save_truth": "omotion.ingest.truth",
    "load_truth": "omotion.ingest.truth",
    "truth_path": "omotion.ingest.truth",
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
