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


def _blocks_written(path, rec, cuts, *, wait: bool, threads: int, monkeypatch) -> bytes:
    from omotion.mcap import SessionWriter
    from omotion.mcap._topics import extra_columns

    monkeypatch.setenv("OMOTION_MCAP_THREADS", str(threads))
    edges = [0, *cuts, len(rec)]
    with SessionWriter(
        path,
        rec.info,
        with_mag=rec.mag is not None,
        extra_fields=extra_columns(rec.extra, len(rec), str(path)),
        defer_metadata=True,
    ) as w:
        for a, z in zip(edges[:-1], edges[1:], strict=True):
            block = rec.__class__(
                time_ns=rec.time_ns[a:z].copy(),
                acc=rec.acc[a:z].copy(),
                gyr=rec.gyr[a:z].copy(),
                mag=rec.mag[a:z].copy(),
                info=rec.info,
                extra={k: v[a:z].copy() for k, v in rec.extra.items()},
            )
            w.append(block, wait=wait)
        w.set_qc(rec.qc)
    return path.read_bytes()


def test_append_without_waiting_writes_the_same_bytes(tmp_path, monkeypatch) -> None:
    """``wait=False`` (the streamed ingest: chunks compressed on the writer's threads while the next
    block is read) writes the bytes of ``wait=True``, with 1 and 3 threads, blocks of many chunks.
    """
    from mcap_helpers import make_recording

    rec = make_recording(30_000, seed=3, truth=False)
    cuts = [1, 7_000, 7_001, 19_999, 25_000]
    want = _blocks_written(tmp_path / "a.mcap", rec, cuts, wait=True, threads=1, monkeypatch=monkeypatch)
    for threads in (1, 3):
        got = _blocks_written(
            tmp_path / f"b{threads}.mcap", rec, cuts, wait=False, threads=threads, monkeypatch=monkeypatch
        )
        assert got == want
    assert len(want) > 1 << 20  # several chunks per block, not one


def test_the_emitter_keeps_its_first_error_and_writes_nothing_after_it() -> None:
    """An error of the emitter thread (a failed write) is raised by every later call, and no piece after
    the failed one is emitted: a writer never closes into a file with a chunk missing.
    """
    import time

    from omotion.mcap._emit import Emitter

    done: list[int] = []

    def emit(k: int) -> None:
        if k == 3:
            raise OSError(28, "No space left on device")
        done.append(k)

    e = Emitter(emit)  # type: ignore[arg-type]  (any piece type: the emitter only passes them on)
    e.put([0, 1])  # type: ignore[list-item]
    e.put([2, 3, 4])  # type: ignore[list-item]
    with pytest.raises(OSError, match="No space"):
        e.wait()
    for call in (lambda: e.put([5]), e.wait, e.stop):  # type: ignore[list-item]
        with pytest.raises(OSError, match="No space"):
            call()
    time.sleep(0.05)
    assert done == [0, 1, 2]


def test_the_emitter_stops_with_blocks_waiting_when_cancelled() -> None:
    """``stop(cancel=True)`` (the writer's abort) returns without emitting what is still waiting."""
    import threading

    from omotion.mcap._emit import Emitter

    gate = threading.Event()
    done: list[int] = []

    def emit(k: int) -> None:
        gate.wait(5)
        done.append(k)

    e = Emitter(emit)  # type: ignore[arg-type]
    e.put([0])  # type: ignore[list-item]
    e.put([1, 2])  # type: ignore[list-item]
    threading.Timer(0.05, gate.set).start()
    e.stop(cancel=True)
    assert done in ([0], [])  # the piece being emitted ends; nothing after it


@pytest.mark.parametrize("seed", range(5))
def test_chunk_index_bytes_equal_the_mcap_library_s(seed: int) -> None:
    """The summary's chunk indexes, packed by the writer, are the bytes ``ChunkIndex.write`` writes."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import ChunkIndex

    from omotion.mcap.writer import chunk_index_bytes

    rng = np.random.default_rng(seed)
    for _ in range(50):
        big = [int(x) for x in rng.integers(0, 2**63, 8, dtype=np.int64)]
        channels = rng.integers(0, 65536, rng.integers(0, 5))
        ci = ChunkIndex(
            message_start_time=big[0],
            message_end_time=big[1],
            chunk_start_offset=big[2],
            chunk_length=big[3],
            message_index_offsets={int(c): int(o) for c, o in zip(channels, big, strict=False)},
            message_index_length=big[4],
            compression=str(rng.choice(["zstd", "lz4", "", "zstd-ü"])),
            compressed_size=big[5],
            uncompressed_size=2**64 - 1 - big[6],
        )
        rb = RecordBuilder()
        ci.write(rb)
        assert chunk_index_bytes(ci) == rb.end()


@pytest.mark.parametrize("len2", [0, 1, 7, 1000, 49_000_000, 2**40 + 3])
def test_crc32_combine_equals_the_pure_python_one_and_zlib(len2: int) -> None:
    from omotion.mcap.writer import _crc32_combine_py, crc32_combine

    rng = np.random.default_rng(len2 % 1000)
    a, b = (int(x) for x in rng.integers(0, 2**32, 2))
    assert crc32_combine(a, b, len2) == _crc32_combine_py(a, b, len2)
    if len2 <= 1000:
        x, y = rng.bytes(37), rng.bytes(len2)
        assert crc32_combine(zlib.crc32(x), zlib.crc32(y), len2) == zlib.crc32(x + y)
