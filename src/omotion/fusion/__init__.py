"""Orientation estimation: tilt compensation, the paper's Kalman method, reference filters, smoother.

The public entry point ``fuse`` is defined in :mod:`omotion.fusion.api` (owned by the fusion stage).
"""

from __future__ import annotations

import importlib

# modules that register filters on import; missing optional ones are skipped
_BUILTIN_FILTER_MODULES = (
    "omotion.fusion.ecompass",
    "omotion.fusion.paper",
    "omotion.fusion.reference",
    "omotion.fusion.adapters",
    "omotion.fusion.smoother",
)
_loaded = False


def _load_builtin_filters() -> None:
    global _loaded
    if _loaded:
        return
    for mod in _BUILTIN_FILTER_MODULES:
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:  # a real import error inside an existing module
                raise
    _loaded = True


def __getattr__(name: str):
    if name in ("fuse", "FusionResult"):
        from . import api

        return getattr(api, name)
    raise AttributeError(name)
