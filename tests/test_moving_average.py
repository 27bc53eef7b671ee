"""omotion.moving_average.uniform_filter1d is scipy.ndimage.uniform_filter1d(mode="nearest"), bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import uniform_filter1d as scipy_uniform_filter1d

from omotion.moving_average import uniform_filter1d


def _assert_bits_equal(ours: np.ndarray, theirs: np.ndarray) -> None:
    assert ours.shape == theirs.shape
    assert ours.dtype == theirs.dtype == np.float64
    assert ours.flags.c_contiguous
    # the bits, not the values: -0.0 against 0.0 and NaN payloads count
    diff = np.flatnonzero(ours.view(np.int64) != theirs.view(np.int64))
    assert diff.size == 0, (
        f"{diff.size} of {ours.size} differ, first at {diff[0]}: "
        f"{ours.flat[diff[0]]!r} vs {theirs.flat[diff[0]]!r}"
    )


def _lines(rng: np.random.Generator, n: int, kind: str) -> np.ndarray:
    x = rng.normal(size=n) * 10 ** rng.uniform(-8, 8)
    if kind == "rounded":  # many exact cancellations in the running sum
        x = np.round(x, 1)
    elif kind == "signed zeros":
        x[rng.random(n) < 0.4] = -0.0
        x[rng.random(n) < 0.2] = 0.0
    elif kind == "all -0.0":  # scipy's sum starts at +0.0
        x = np.full(n, -0.0)
    elif kind == "constant":
        x = np.full(n, 0.1)
    elif kind == "offset":  # a large offset: every step rounds
        x = np.cumsum(x) + 1e12
    elif kind == "nan":
        x[rng.random(n) < 0.05] = np.nan
    elif kind == "inf":
        hit = rng.random(n) < 0.05
        x[hit] = np.inf * rng.choice([-1.0, 1.0], size=int(hit.sum()))
    return x


@pytest.mark.parametrize("kind", ["normal", "rounded", "signed zeros", "all -0.0", "constant", "offset"])
@pytest.mark.parametrize("n", [1, 2, 3, 10, 257])
def test_every_width_gives_scipy_s_bits(kind, n):
    """Every width from 1 to past twice the line (the window wider than the data: the edges repeated)."""
    rng = np.random.default_rng([n, len(kind)])
    x = _lines(rng, n, kind)
    for size in [*range(1, min(n, 40) + 1), n + 1, n + 2, 2 * n, 2 * n + 1, 3 * n + 7]:
        _assert_bits_equal(
            uniform_filter1d(x, size, mode="nearest"), scipy_uniform_filter1d(x, size, mode="nearest")
        )


@pytest.mark.parametrize("kind", ["nan", "inf"])
def test_non_finite_values_propagate_as_scipy_s(kind):
    """A NaN or inf that enters the running sum stays in it for the rest of the line, in both."""
    rng = np.random.default_rng(7)
    x = _lines(rng, 500, kind)
    assert not np.isfinite(x).all()
    for size in (1, 2, 5, 50, 499, 501, 1200):
        with np.errstate(all="raise"):  # silently, as scipy's C: no warning, no error
            ours = uniform_filter1d(x, size, mode="nearest")
        _assert_bits_equal(ours, scipy_uniform_filter1d(x, size, mode="nearest"))


def test_random_lines_and_widths():
    """Random lengths and widths, the session's case (6,000 samples, a 1 s window at 100 Hz) among them."""
    rng = np.random.default_rng(2026)
    cases = [(6000, 100), (6000, 25), (100_000, 1001)]
    cases += [(int(rng.integers(1, 3000)), 0) for _ in range(200)]
    for n, size in cases:
        size = size or int(rng.integers(1, 2 * n + 3))
        x = _lines(rng, n, "normal" if n % 2 else "offset")
        _assert_bits_equal(
            uniform_filter1d(x, size, mode="nearest"), scipy_uniform_filter1d(x, size, mode="nearest")
        )


@pytest.mark.parametrize("axis", [0, 1, -1, -2])
def test_along_an_axis_of_a_2d_array(axis):
    """gyro._moving_std filters (N, 3) columns along axis 0: each other index its own line."""
    rng = np.random.default_rng(abs(axis) + 10)
    x = rng.normal(size=(401, 3)) * 100 if axis in (0, -2) else rng.normal(size=(3, 401)) * 100
    x[::7] = np.round(x[::7], 2)
    for size in (1, 2, 4, 51, 400, 401, 402, 900):
        ours = uniform_filter1d(x, size, axis=axis, mode="nearest")
        _assert_bits_equal(ours, scipy_uniform_filter1d(x, size, axis=axis, mode="nearest"))


def test_input_is_not_modified_and_booleans_are_averaged_as_float():
    rng = np.random.default_rng(3)
    x = rng.normal(size=300)
    keep = x.copy()
    uniform_filter1d(x, 9, mode="nearest")
    assert np.array_equal(x, keep)
    mask = rng.random(300) < 0.1  # gyro.detect_rest: (~finite).astype(float)
    _assert_bits_equal(
        uniform_filter1d(mask.astype(float), 9, mode="nearest"),
        scipy_uniform_filter1d(mask.astype(float), 9, mode="nearest"),
    )


def test_refusals_name_the_argument():
    with pytest.raises(ValueError, match="size must be at least 1, got 0"):
        uniform_filter1d(np.zeros(5), 0, mode="nearest")
    with pytest.raises(ValueError, match="mode must be 'nearest'.*'reflect'"):
        uniform_filter1d(np.zeros(5), 3, mode="reflect")
    with pytest.raises(TypeError):  # no default mode: a call written for scipy's default fails
        uniform_filter1d(np.zeros(5), 3)  # type: ignore[call-arg]


def test_the_calibration_uses_it_not_scipy_ndimage():
    """The consistency check calls this module's function (one owner); the rest detection its blocked
    form (``omotion.calibration.blocks.MovingMean``, the same arithmetic with the running sum carried
    from block to block: tests/calibration/test_calibration_blocks.py), not scipy.ndimage.
    """
    from omotion.calibration import blocks, consistency, gyro

    assert gyro.MovingMean is blocks.MovingMean
    assert consistency.uniform_filter1d is uniform_filter1d
