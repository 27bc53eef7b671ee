"""Fixtures of the multi-sensor tests: raw exports of two sensors of one simulated session."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from ms_helpers import rigid_pair  # noqa: E402

from omotion.ingest import save_truth, write_raw  # noqa: E402


@pytest.fixture(scope="session")
def pair_files(tmp_path_factory):
    """(THIGH.txt, SHANK.txt): a 60 s figure-8 seen by two sensors on one body; the second sensor's
    clock reads 0.37 s late and it was switched on 1.5 s after the first. The first has its truth
    sidecar (as ``omotion simulate`` writes it), the second none.
    """
    d = tmp_path_factory.mktemp("ms_raw")
    a, b = rigid_pair("figure8", duration_s=60.0, clock_offset_s=0.37)
    thigh = write_raw(a, d / "THIGH.txt")
    save_truth(a, thigh)
    return thigh, write_raw(b, d / "SHANK.txt")
