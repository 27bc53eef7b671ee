"""Every test runs with the device calibration store in its own tmp folder (never the user's)."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _calibration_store_in_tmp(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("OMOTION_CALIBRATION_STORE", str(tmp_path_factory.mktemp("calibration-store")))
