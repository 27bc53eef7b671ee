"""The smoother's field references without a calibration (``preparation._field_refs``): the
per-sample norm and dip in a store and the medians partitioned in place give the values of the
whole-array code they replaced (kept here as the reference), in memory and spilled.
"""

from __future__ import annotations

import numpy as np
import pytest

from omotion import _spill
from omotion.fusion import _smoother_kernels as K
from omotion.fusion.api import FusionInputs
from omotion.fusion.smoother import preparation


def reference_field_refs(acc: np.ndarray, mag: np.ndarray, rest: np.ndarray) -> tuple[float, float]:
    """The code of before: whole arrays and np.median's own copies."""
    n = len(acc)
    mn = np.empty(n)
    dip = np.empty(n)
    valid = np.empty(n, dtype=np.bool_)
    K.mag_ref_kernel(acc, mag, mn, dip, valid)
    use = valid & rest if (valid & rest).sum() >= 10 else valid
    return float(np.median(mn[use])), float(np.median(dip[use]))


def inputs_of(acc: np.ndarray, mag: np.ndarray) -> FusionInputs:
    n = len(acc)
    return FusionInputs(
        time_ns=np.arange(n, dtype=np.int64) * 10_000_000,
        acc=acc,
        gyr=np.zeros((n, 3)),
        mag=mag,
        dt_s=np.full(n, 0.01),
        sample_rate_hz=100.0,
    )


@pytest.mark.parametrize("spill", [False, True])
@pytest.mark.parametrize("n, rest_frac", [(7, 0.0), (1000, 0.5), (20_001, 0.001), (50_000, 0.9)])
def test_field_refs_equal_the_whole_array_code(monkeypatch, spill: bool, n: int, rest_frac: float) -> None:
    if spill:
        monkeypatch.setattr(_spill, "SPILL_BYTES", 0)
    rng = np.random.default_rng(n)
    acc = rng.normal([0.1, 0.2, 9.7], 0.5, (n, 3))
    mag = rng.normal([20.0, -5.0, -40.0], 3.0, (n, 3))
    mag[rng.random(n) < 0.05] = np.nan  # missing samples
    acc[rng.random(n) < 0.01] = 0.0  # |acc| = 0: not valid
    rest = rng.random(n) < rest_frac
    got = preparation._field_refs(inputs_of(acc, mag), acc, mag, rest, True)
    want = reference_field_refs(acc, mag, rest)
    assert np.array_equal(np.array(got).view(np.uint64), np.array(want).view(np.uint64)), (got, want)


def test_median_in_place_is_np_median_bit_for_bit() -> None:
    rng = np.random.default_rng(3)
    for k in (1, 2, 3, 10, 11, 1000, 1001):
        x = rng.normal(0, 1e3, 2 * k) * 10.0 ** rng.integers(-5, 5, 2 * k)
        use = rng.random(2 * k) < 0.5
        use[0] = True
        want = float(np.median(x[use]))
        assert np.float64(preparation._median_of(x, use)).view(np.uint64) == np.float64(want).view(np.uint64)
    x = np.array([1.0, np.nan, 3.0])
    assert np.isnan(preparation._median_of(x, np.ones(3, bool)))  # NaN as np.median gives it
