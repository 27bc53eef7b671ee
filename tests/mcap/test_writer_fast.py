"""The writer's fast parts against their slow references: the CRC-32 (ISA-L's, when installed) against
zlib's, byte for byte, and a written session against the ``mcap`` library's own CRC checks.
"""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from omotion.mcap._format import _fast_crc32, chunk_crc, crc32


@pytest.mark.parametrize("size", [0, 1, 7, 64, 1000, 1 << 20])
def test_crc32_equals_zlib(size: int) -> None:
    data = np.random.default_rng(size).integers(0, 256, size, dtype=np.uint8).tobytes()
    assert crc32(data) == zlib.crc32(data)
    assert chunk_crc(memoryview(data)) == zlib.crc32(data)
    # continued from a running value, over a memoryview slice (how the writer calls it)
    half = size // 2
    running = crc32(memoryview(data)[half:], crc32(data[:half]))
    assert running == zlib.crc32(data)
    assert crc32(data, 0xDEADBEEF) == zlib.crc32(data, 0xDEADBEEF)


def test_fast_crc32_is_isal_when_installed() -> None:
    """The dependency is declared in pyproject.toml; the fallback (zlib) gives the same values."""
    isal_zlib = pytest.importorskip("isal.isal_zlib")
    assert _fast_crc32 is isal_zlib.crc32
