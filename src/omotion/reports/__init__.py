"""reports stage: session analysis (:mod:`.analysis`), figures (:mod:`.figures`), the self-contained HTML
page (:mod:`.html`) and its PDF (:mod:`.pdf`).

Typical use::

    from omotion.reports import build_report, render_html, write_pdf
    report = build_report(recording, orientations, calibration, provenance=prov)
    html = render_html(report)
    write_pdf(report, "report.pdf", html=html)
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "analyze_session": "omotion.reports.analysis",
    "build_report": "omotion.reports.html",
    "render_html": "omotion.reports.html",
    "write_html": "omotion.reports.html",
    "write_pdf": "omotion.reports.pdf",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'omotion.reports' has no attribute {name!r}")
    return getattr(importlib.import_module(mod), name)
