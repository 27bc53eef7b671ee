"""The end-of-file passes over the time steps in pieces (``raw_columns._Steps``, ``check_times``) equal
the whole-array code they replaced (kept here as the reference), bit for bit, wherever the pieces end.
"""

from __future__ import annotations

import numpy as np
import pytest
from raw_helpers import literal, rows

from omotion.errors import McapFormatError
from omotion.ingest import raw_columns, read_raw
from omotion.ingest.raw_assemble import RATE_BLOCK
from omotion.ingest.raw_columns import _Steps
from omotion.mcap import session as session_mod


def _columns(rng: np.random.Generator) -> list[np.ndarray]:
    """Time columns (int64 ns) of every kind the passes meet: regular, jittered, with gaps, stretches at
    another rate, repeated and backward steps, a few distinct steps, steps near the int64 range.
    """
    n = int(rng.integers(2, 3000))
    reg = np.arange(n, dtype=np.int64) * 10_000_000
    jit = np.cumsum(rng.integers(9_990_000, 10_010_000, n))
    gaps = reg.copy()
    gaps[rng.integers(1, n, 5)] += 10**12
    gaps = np.cumsum(np.concatenate([[0], np.maximum(np.diff(gaps), 1)]))
    two = np.cumsum(rng.choice([5_000_000, 10_000_000], n))
    mixed = rng.integers(-(10**6), 10**6, n)
    wide = np.array(rng.integers(-(2**62), 2**62, n), dtype=np.int64)
    few = np.cumsum(rng.choice([1, 2, 3], n))
    return [reg, jit, gaps, two, mixed, wide, few]


def _median_ref(t: np.ndarray, rows_: np.ndarray | None = None) -> float:
    return float(np.median(np.diff(t if rows_ is None else t[rows_])))


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("piece", [5, 64, 1 << 20])
def test_median_equals_numpy(seed, piece):
    rng = np.random.default_rng(seed)
    for t in _columns(rng):
        got = _Steps(t, piece=piece).median()
        assert np.float64(got).view(np.uint64) == np.float64(_median_ref(t)).view(np.uint64)
        keep = rng.random(len(t)) < 0.4
        keep[:2] = True
        got = _Steps(t, keep, piece=piece).median()
        assert np.float64(got).view(np.uint64) == np.float64(_median_ref(t, keep)).view(np.uint64)


@pytest.mark.parametrize("piece", [4, 33])
def test_kth_is_the_sorted_value(piece):
    rng = np.random.default_rng(11)
    for t in _columns(rng):
        d = np.sort(np.diff(t))
        s = _Steps(t, piece=piece)
        for k in {0, len(d) // 3, len(d) // 2, len(d) - 1}:
            assert s.kth(k) == d[k]


@pytest.mark.parametrize("piece", [9, 1000, 1 << 20])
def test_thresholds_searches_and_block_medians_equal_the_whole_steps(piece):
    rng = np.random.default_rng(3)
    for t in _columns(rng):
        dt = np.diff(t)
        s = _Steps(t, piece=piece)
        x = float(np.median(dt)) * 1.5
        np.testing.assert_array_equal(s.where_above(x), np.flatnonzero(dt > x))
        nb = len(dt) // RATE_BLOCK
        if nb:
            want = np.median(dt[: nb * RATE_BLOCK].reshape(nb, RATE_BLOCK), axis=1)
            np.testing.assert_array_equal(s.block_medians(RATE_BLOCK, nb), want)
        for a in (0, len(dt) // 2, max(len(dt) - 1, 0)):
            hit = dt > x
            want_i = a + int(np.argmax(hit[a:])) if hit[a:].any() else len(dt)
            assert s.first_from(a, lambda lo, hi, s=s, x=x: s.part(lo, hi) > x) == want_i
            np.testing.assert_array_equal(s.part(a, a + 17), dt[a : a + 17])


def test_rate_change_and_gaps_do_not_depend_on_the_pieces(tmp_path, monkeypatch):
    body = rows(1000) + rows(400, period_ms=20.0, start_ms=10_000.0) + rows(1000, start_ms=18_000.0)
    body += rows(600, start_ms=40_000.0)  # a gap
    path = literal(tmp_path, body)
    whole = read_raw(path).qc
    monkeypatch.setattr(raw_columns, "STEP_PIECE", 37)
    assert raw_columns._Steps(np.arange(3)).piece == 37  # the pieces are in effect (read at the call)
    pieces = read_raw(path).qc
    assert pieces == whole
    assert pieces.by_kind("rate_change") and pieces.by_kind("gap")


@pytest.mark.parametrize("piece", [1, 3, 1 << 20])
def test_check_times_names_the_first_bad_sample_wherever_the_pieces_end(monkeypatch, piece):
    monkeypatch.setattr(session_mod, "_CHECK_PIECE", piece)
    t = np.arange(20, dtype=np.int64) * 10
    t[13] = t[12]  # a repeat at sample 13 (and one later)
    t[17] = 0
    with pytest.raises(McapFormatError, match=r"strictly increasing") as err:
        session_mod.check_times(t, "x")
    assert err.value.where == "x sample 13" and "> 120" in str(err.value)
    np.testing.assert_array_equal(session_mod.check_times(np.arange(5) * 2, "x"), np.arange(5) * 2)


@pytest.mark.parametrize("seed", range(6))
def test_line_runs_equal_the_whole_line_column(seed):
    """The kept rows' lines as runs (``_Lines``) index like the whole array they replaced, fed in
    blocks of any size, with skipped lines anywhere, and kept whole when runs would cost more.
    """
    from omotion.ingest.raw_columns import _Lines

    rng = np.random.default_rng(seed)
    skip_p = [0.0, 0.001, 0.3, 0.9][seed % 4]  # a clean file .. a line skipped nearly every row
    n = 12_000 if skip_p == 0.9 else int(rng.integers(1, 20_000))
    steps = 1 + rng.binomial(3, skip_p, n) * (rng.random(n) < skip_p)
    lines = 17 + np.cumsum(steps) - steps[0]
    col = _Lines()
    a = 0
    while a < n:
        b = min(n, a + int(rng.integers(0, 3000)))
        col.put(lines[a:b].astype(np.int32 if seed % 2 else np.int64))
        a = b
    assert len(col) == n
    np.testing.assert_array_equal(col.values(), lines)
    idx = rng.integers(0, n, 500)
    np.testing.assert_array_equal(col[idx], lines[idx])
    assert col[n - 1] == lines[-1] and col[0] == lines[0]
    np.testing.assert_array_equal(col[np.zeros(0, dtype=np.int64)], lines[:0])
    with pytest.raises(IndexError):
        col[n]
    if skip_p == 0.9:
        assert col.whole is not None  # kept whole: runs would have cost more
    if skip_p == 0.0:
        assert col.runs == 1


@pytest.mark.parametrize("piece", [4, 33, 1000])
def test_neighbouring_kth_values_from_the_sample_bracket_equal_the_sorted_ones(piece):
    rng = np.random.default_rng(21)
    for t in _columns(rng):
        d = np.sort(np.diff(t))
        s = _Steps(t, piece=piece)
        for k in {0, len(d) // 2 - 1, len(d) // 2, len(d) - 2}:
            ks = [max(k, 0), min(max(k, 0) + 1, len(d) - 1)]
            assert s.kths(ks) == [int(d[i]) for i in ks]


def test_the_sample_bracket_decides_a_long_jittered_column_alone(monkeypatch):
    """200,000 jittered steps in pieces of 2**16: the bracket holds the middle values (no narrowing
    passes: ``kth`` is never called) and the median is numpy's.
    """
    rng = np.random.default_rng(8)
    for n in (200_000, 200_001):
        t = np.cumsum(10_000_000 + rng.integers(-5000, 5000, n))
        s = _Steps(t, piece=1 << 16)
        monkeypatch.setattr(_Steps, "kth", lambda self, k: pytest.fail("narrowing passes were needed"))
        got = s.median()
        monkeypatch.undo()
        assert np.float64(got).view(np.uint64) == np.float64(_median_ref(t)).view(np.uint64)
