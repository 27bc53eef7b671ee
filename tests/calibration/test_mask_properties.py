"""Properties of the exclusion-mask helpers (hypothesis, seeded by its database-less default profile)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from omotion.calibration import magnetometer as mm
from omotion.spans import runs, spans_s

masks = st.lists(st.booleans(), min_size=1, max_size=200).map(np.array)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(masks, st.floats(0.0, 0.5), st.floats(0.0, 0.2))
def test_close_in_time_only_adds_and_keeps_runs(mask, gap, margin):
    t = np.arange(len(mask)) * 0.1
    out = mm._close_in_time(mask, t, gap, margin)
    assert np.all(out[mask])  # never drops an excluded sample
    if not mask.any():
        assert not out.any()
    # every added sample lies within gap + margin of an originally excluded one
    if mask.any():
        ex_t = t[mask]
        d = np.min(np.abs(t[out & ~mask][:, None] - ex_t[None, :]), axis=1) if (out & ~mask).any() else []
        assert np.all(np.asarray(d) <= gap + margin + 1e-9)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(masks, masks)
def test_hysteresis_is_between_strong_and_weak(a, b):
    n = min(len(a), len(b))
    strong, weak = a[:n] & b[:n], b[:n]
    out = mm._hysteresis(strong, weak)
    assert np.all(out[strong]) and not np.any(out & ~(weak | strong))
    starts, stops = runs(out)
    for s, e in zip(starts, stops, strict=True):
        assert strong[s:e].any()


@settings(max_examples=60, deadline=None, derandomize=True)
@given(masks)
def test_spans_cover_exactly_the_mask(mask):
    t = np.arange(len(mask)) * 0.25
    spans = spans_s(t, mask, end="last")
    inside = np.zeros(len(mask), dtype=bool)
    for a, b in spans:
        inside |= (t >= a - 1e-9) & (t <= b + 1e-9)
    assert np.array_equal(inside, mask)
