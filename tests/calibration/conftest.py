"""Fixtures of the calibration tests; the sweep generator is in ``calsim.py``."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from calsim import Sweep, make_sweep


@pytest.fixture
def sweep_factory():
    return make_sweep


@pytest.fixture(scope="session")
def clean_sweep() -> Sweep:
    return make_sweep(seed=1)


@pytest.fixture(scope="session")
def tyrex_dir() -> Path:
    root = (
        Path(os.environ["OMOTION_DATA"])
        if os.environ.get("OMOTION_DATA")
        else (Path(__file__).resolve().parents[2] / ".." / "shared" / "data")
    )
    d = (root / "tyrex_magcal").resolve()
    if not d.is_dir():
        pytest.skip(f"tyrex_magcal not found at {d}: dataset tests skipped")
    return d
