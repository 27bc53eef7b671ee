"""Benchmarks as library functions returning typed rows (``omotion bench`` and ``benchmarks/`` print them).

Not a pipeline stage: it drives the stages (simulation → calibration → fusion, or the BROAD reader →
fusion) and scores them; the stages never import it (``tests/simulation/test_layout.py`` checks).
One bench per module:

* :mod:`~omotion.evaluation.table1` — the paper's Table I protocol on a simulated sensor
  (:func:`table1`, :func:`table1_end_to_end`);
* :mod:`~omotion.evaluation.broad` — every BROAD trial of a folder (:func:`broad`);
* :mod:`~omotion.evaluation.speed` — samples/s of every filter beside peer libraries (:func:`speed`).

Benchmarks are tables, never assertions.
"""

from __future__ import annotations

from .broad import BroadRow, broad, broad_trials
from .common import default_filters
from .speed import SpeedRow, speed, speed_session
from .table1 import (
    PAPER_TABLE1,
    PAPER_TRUE_YAW_DEG,
    Table1Row,
    Table1Setup,
    table1,
    table1_calibration,
    table1_end_to_end,
)

__all__ = [
    "PAPER_TABLE1",
    "PAPER_TRUE_YAW_DEG",
    "BroadRow",
    "SpeedRow",
    "Table1Row",
    "Table1Setup",
    "broad",
    "broad_trials",
    "default_filters",
    "speed",
    "speed_session",
    "table1",
    "table1_calibration",
    "table1_end_to_end",
]
