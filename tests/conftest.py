"""Tests never write outside their temp folders.

Before any test module is imported (matplotlib reads ``MPLCONFIGDIR`` on import), this process and the
subprocesses it starts get a throwaway home: ``HOME``, the XDG folders and matplotlib's config/cache point
into one temp folder per test process, removed at exit, so no font cache, Chromium profile or calibration
store lands in the user's home. Every test also gets the device calibration store in its own tmp folder.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest

_HOME = Path(tempfile.mkdtemp(prefix="omotion-test-home-"))
atexit.register(shutil.rmtree, _HOME, ignore_errors=True)
for _var, _sub in (
    ("HOME", ""),
    ("XDG_CACHE_HOME", ".cache"),
    ("XDG_CONFIG_HOME", ".config"),
    ("XDG_DATA_HOME", ".local/share"),
    ("MPLCONFIGDIR", ".config/matplotlib"),
):
    (_HOME / _sub).mkdir(parents=True, exist_ok=True)
    os.environ[_var] = str(_HOME / _sub)


@pytest.fixture(autouse=True)
def _calibration_store_in_tmp(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("OMOTION_CALIBRATION_STORE", str(tmp_path_factory.mktemp("calibration-store")))
