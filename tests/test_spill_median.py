"""The blocked medians of ``omotion._spill`` (``median_of_blocks``, ``median``) against ``np.median``:
the same float64 bits, both selections (bracketed, radix), at block sizes 1, 7, 1000 and whole.
"""

from __future__ import annotations

import numpy as np
import pytest

from omotion import _spill


def _cases() -> list[np.ndarray]:
    rng = np.random.default_rng(3)
    out = []
    for n in (1, 2, 3, 10, 11, 1000, 1001, 4099):
        out += [
            rng.normal(size=n),
            np.round(rng.normal(size=n), 1),  # many ties
            np.full(n, 0.01),
            rng.integers(-3, 3, n).astype(float),  # negatives and zeros
            np.abs(rng.normal(size=n)) * 1e-300,  # subnormals
            rng.choice([0.01, 0.010000001], n),
            np.where(np.arange(n) % 2 == 0, 1e9, 0.0),  # a strided sample misses the middle
        ]
    return out


def _bits(x: float) -> int:
    return int(np.array(x, dtype=np.float64).view(np.uint64))


@pytest.mark.parametrize("block", [1, 7, 1000, 10**6])
def test_median_of_blocks_is_np_median(block):
    rng = np.random.default_rng(4)
    for x in _cases():
        if len(x) > 100 * block:  # the radix's passes make one histogram a block: small cases only
            continue
        for use in (None, rng.random(len(x)) < 0.4):
            ref = float(np.median(x if use is None else x[use])) if use is None or use.any() else None
            if ref is None:
                continue

            def values(lo, hi, x=x, use=use):
                return x[lo:hi] if use is None else x[lo:hi][use[lo:hi]]

            spans = [(lo, min(len(x), lo + block)) for lo in range(0, len(x), block)]
            got = _spill.median_of_blocks(values, len(x), block, whole_rows=0)
            radix = _spill._median_radix(values, spans)
            assert _bits(got) == _bits(ref), (len(x), block)
            assert _bits(radix) == _bits(ref), (len(x), block)


def test_median_bracket_misses_then_radix():
    # the strided sample sees only the even positions (1e9): the bracket misses, the radix answers
    x = np.where(np.arange(300_000) % 2 == 0, 1e9, 0.0)
    spans = [(lo, min(len(x), lo + 4096)) for lo in range(0, len(x), 4096)]
    assert _spill._median_bracketed(lambda lo, hi: x[lo:hi], spans, 1 << 20) is None
    assert _bits(_spill.median_of_blocks(lambda lo, hi: x[lo:hi], len(x), 4096, whole_rows=0)) == _bits(
        float(np.median(x))
    )


def test_median_nan_and_empty_as_np_median():
    x = np.arange(5000.0)
    x[1234] = np.nan
    assert np.isnan(_spill.median_of_blocks(lambda lo, hi: x[lo:hi], len(x), 100, whole_rows=0))
    with pytest.warns(RuntimeWarning):
        got = _spill.median_of_blocks(lambda lo, hi: x[lo:hi][:0], len(x), 100, whole_rows=0)
    assert np.isnan(got)


def test_median_of_a_spilled_array_releases_its_rows(monkeypatch, tmp_path):
    monkeypatch.setattr(_spill, "SPILL_BYTES", 0)
    monkeypatch.setattr(_spill, "SPILL_DIR", str(tmp_path))
    monkeypatch.setattr(_spill, "MEDIAN_WHOLE_ROWS", 0)
    rng = np.random.default_rng(5)
    store = _spill._Store({"a": ((200_000,), np.dtype(np.float64))})
    a = store.arrays["a"]
    a[:] = rng.normal(size=len(a))
    use = rng.random(len(a)) < 0.7
    released = []
    real = _spill.release_rows
    monkeypatch.setattr(
        _spill, "release_rows", lambda arr, lo=0, hi=None: (released.append((lo, hi)), real(arr, lo, hi))
    )
    assert _bits(_spill.median(a, use, block=1000)) == _bits(float(np.median(a[use])))
    assert _bits(_spill.median(a, block=1000)) == _bits(float(np.median(a)))
    assert (0, 1000) in released and (199_000, 200_000) in released
