"""Fixtures of the report tests (helpers live in report_helpers.py)."""

from __future__ import annotations

import pytest
from report_helpers import make_session


@pytest.fixture
def session():
    return make_session()
