"""The centred moving average of the calibration's rest and consistency checks, without scipy.ndimage.

:func:`uniform_filter1d` gives, bit for bit, what ``scipy.ndimage.uniform_filter1d(x, size, axis,
mode="nearest")`` gives for a float64 array: the same running sum in the same order of operations.
It has scipy's name and arguments so that a call site changes only its import; it has only the
``"nearest"`` mode, and ``mode`` has no default (scipy's is ``"reflect"``: a call written for scipy
without a mode fails here instead of averaging other values).
It exists so that a session does not import ``scipy.ndimage`` (its package and array-API wrappers:
~0.17 CPU-s at load 5, paid before any worker's first session) for three moving averages
(``docs/decisions.md``, "Two jobs, f and S").

The arithmetic (scipy's ``NI_UniformFilter1D``, ``scipy/ndimage/src/ni_filters.c``, as of scipy 1.17;
implemented here from its description, with numpy): the line is extended by its first value
``size // 2`` times before and by its last value ``size - size // 2 - 1`` times after
(``mode="nearest"``); a running sum ``s`` starts at ``0.0`` and adds the first ``size`` values of the
extended line one after the other; then for each next output ``s += new - old`` (the value entering
the window minus the value leaving it, subtracted first), and every output is ``s / size``. A running
sum, not a sum of each window: the outputs carry the rounding of every earlier step (for ``size=1``
the output is not exactly the input), which is what keeps them bit-equal to scipy's. numpy's
``cumsum`` adds sequentially, element after element (it is ``np.add.accumulate``, not the pairwise
summation of ``np.sum``), so the sum of the differences is the same sequence of roundings.
"""

from __future__ import annotations

import numpy as np

__all__ = ["uniform_filter1d"]


def uniform_filter1d(x: np.ndarray, size: int, axis: int = -1, *, mode: str) -> np.ndarray:
    """Centred moving average of ``size`` samples along ``axis``, the ends extended by their edge value.

    Parameters
    ----------
    x
        Any shape, float64 (other dtypes are converted to float64 first; scipy would return the
        input's dtype). Any float value, NaN and ±inf included: a NaN or inf entering the window
        stays in the running sum for the rest of the line, as in scipy.
    size
        Window length, samples (≥ 1). For an even ``size`` the window is ``size // 2`` samples
        before the output sample and ``size // 2 - 1`` after it (scipy's origin 0). May exceed the
        length of the line.
    axis
        The axis along which to average (each other index is its own line).
    mode
        ``"nearest"`` (the only one: the ends extended by their edge value).

    Returns
    -------
    ndarray
        float64, the shape of ``x``: equal bit for bit to
        ``scipy.ndimage.uniform_filter1d(x, size, axis=axis, mode="nearest")``.

    Raises
    ------
    ValueError
        ``size`` is less than 1, or ``mode`` is not ``"nearest"``.
    """
    if mode != "nearest":
        raise ValueError(f"uniform_filter1d: mode must be 'nearest' (the only one here), got {mode!r}")
    size = int(size)
    if size < 1:
        raise ValueError(f"uniform_filter1d: size must be at least 1, got {size}")
    a = np.moveaxis(np.asarray(x, dtype=np.float64), axis, 0)
    n = a.shape[0]
    if n == 0 or a.size == 0:
        return np.zeros(np.shape(x), dtype=np.float64)
    before = size // 2
    after = size - before - 1
    # the extended line: first value repeated `before` times, the line, last value repeated `after` times
    ext = np.concatenate([np.repeat(a[:1], before, axis=0), a, np.repeat(a[-1:], after, axis=0)], axis=0)
    out = np.empty(a.shape, dtype=np.float64)
    # the running sum's start: 0.0 + e[0] + e[1] + ... in order (cumsum adds in order; 0.0 + e0 is e0
    # except for a -0.0 start, which adding 0.0 at the end turns into scipy's +0.0: the two sums can
    # only differ in the sign of a zero)
    # (inf - inf is NaN, a sum past the float range inf: silently, as in scipy's C)
    with np.errstate(invalid="ignore", over="ignore"):
        out[0] = np.cumsum(ext[:size], axis=0)[-1] + 0.0
        # each next step: the value entering the window minus the one leaving it
        np.subtract(ext[size : size + n - 1], ext[: n - 1], out=out[1:])
        del ext
        np.cumsum(out, axis=0, out=out)
    out /= float(size)
    out = np.moveaxis(out, 0, axis)
    return out if out.flags.c_contiguous else np.ascontiguousarray(out)
