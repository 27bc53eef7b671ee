"""The one mask → runs → spans helper (omotion.spans): half-open runs, the two written time forms."""

from __future__ import annotations

import numpy as np
import pytest

from omotion.spans import count_runs, in_spans, intervals_to_mask, mask_to_intervals, runs, spans_s

M = np.array([0, 1, 1, 0, 0, 1, 0, 0, 1, 1], bool)
T = np.arange(10.0)


def test_runs_are_half_open():
    starts, stops = runs(M)
    assert starts.tolist() == [1, 5, 8] and stops.tolist() == [3, 6, 10]
    for a, b in zip(starts, stops, strict=True):
        assert M[a:b].all() and (a == 0 or not M[a - 1]) and (b == len(M) or not M[b])
    assert count_runs(M) == 3 and count_runs(np.zeros(4, bool)) == 0
    assert runs(np.zeros(0, bool))[0].size == 0


def test_intervals_round_trip():
    assert mask_to_intervals(M) == [[1, 3], [5, 6], [8, 10]]
    assert np.array_equal(intervals_to_mask(mask_to_intervals(M), len(M)), M)


def test_end_last_is_the_last_sample_and_in_spans_inverts_it():
    sp = spans_s(T, M, end="last")
    assert sp == ((1.0, 2.0), (5.0, 5.0), (8.0, 9.0))
    assert np.array_equal(in_spans(T, sp), M)
    # joined when the gap (next start − previous end) is at most merge_s
    assert spans_s(T, M, end="last", merge_s=3.0) == ((1.0, 9.0),)
    assert spans_s(T, M, end="last", merge_s=2.9) == sp
    assert spans_s(T + 1e-5, M, end="last", decimals=4)[0] == (1.0, 2.0)


def test_end_next_is_the_next_sample():
    # the report's bands: a run ends where the next sample starts (the last sample at the end)
    assert spans_s(T, M, end="next") == ((1.0, 3.0), (5.0, 6.0), (8.0, 9.0))
    assert spans_s(T, np.zeros(10, bool), end="next") == ()


def test_bad_end_and_merge_refused():
    with pytest.raises(ValueError, match="expected end='last' or 'next'"):
        spans_s(T, M, end="stop")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="merge_s is supported with end='last' only"):
        spans_s(T, M, end="next", merge_s=1.0)
