"""omotion: O-Motion 9-axis AHRS recordings → calibrated orientation angles and clinician-ready reports.

``omotion.__version__`` is read from the installed package's metadata on first use (PEP 562 module
``__getattr__``): ``importlib.metadata`` costs ~0.1 s to import, which ``omotion --help`` must not pay.
"""

from __future__ import annotations

from typing import Any

__all__ = ["__version__"]


def __getattr__(name: str) -> Any:
    if name == "__version__":
        from importlib.metadata import PackageNotFoundError, version

        try:
            value = version("omotion")
        except PackageNotFoundError:  # running from a source tree that is not installed
            value = "0.0.0+unknown"
        globals()["__version__"] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
