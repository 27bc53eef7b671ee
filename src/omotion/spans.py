"""Runs of True in a boolean mask, and the time spans derived from them: one owner, one convention.

A **run** is a half-open range of sample indices ``[start, stop)``: ``mask[start:stop]`` is all True and
the samples just outside it (when they exist) are False; ``stop - start`` is the run's length. Every
function here starts from :func:`runs`; nothing else in omotion finds runs in a mask.

Seconds are derived from a run and the (N,) sample times ``t_s``, in one of two written forms (both kept
because each is a written output format, byte-identical to what the earlier copies wrote):

``end="last"``
    ``(t[start], t[stop - 1])``: the times of the run's first and last sample, both included (a single
    sample gives ``(t, t)``). Used in calibration JSON (``excluded_spans_s``, ``rest_spans_s``);
    :func:`in_spans` is its inverse.
``end="next"``
    ``(t[start], t[stop])``: the run ends where the next sample starts (the last sample's time for a run
    that reaches the end of the recording). Used by the report, whose shaded bands then touch without
    a gap between neighbouring runs.

Sample-index intervals are written as ``[start, stop]`` lists (half-open, as the runs): see
:func:`mask_to_intervals` / :func:`intervals_to_mask` (the fused MCAP's ``movement_intervals``).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Literal

import numpy as np

Spans = tuple[tuple[float, float], ...]


def runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(starts, stops)``: the half-open ``[start, stop)`` index ranges of the True runs of a (N,) mask.

    Both are int64 (K,) arrays, increasing; empty when the mask has no True sample.
    """
    m = np.concatenate([[False], np.asarray(mask, dtype=bool).ravel(), [False]])
    d = np.diff(m.astype(np.int8))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def count_runs(mask: np.ndarray) -> int:
    """Number of True runs of a (N,) bool mask."""
    return int(len(runs(mask)[0]))


def mask_to_intervals(mask: np.ndarray) -> list[list[int]]:
    """The runs of ``mask`` as JSON-able ``[[start, stop], ...]`` (half-open sample indices)."""
    starts, stops = runs(mask)
    return [[int(a), int(b)] for a, b in zip(starts, stops, strict=True)]


def intervals_to_mask(intervals: Iterable[Sequence[int]], n: int) -> np.ndarray:
    """(n,) bool mask, True in every half-open ``[start, stop)`` interval.

    The inverse of :func:`mask_to_intervals`.
    """
    mask = np.zeros(n, dtype=bool)
    for a, b in intervals:
        mask[int(a) : int(b)] = True
    return mask


def spans_s(
    t_s: np.ndarray,
    mask: np.ndarray,
    *,
    end: Literal["last", "next"],
    merge_s: float = 0.0,
    decimals: int | None = None,
) -> Spans:
    """Time spans ``(start_s, end_s)`` of the True runs of ``mask``.

    Parameters
    ----------
    t_s
        (N,) sample times, s, increasing.
    mask
        (N,) bool.
    end
        ``"last"``: a span ends at its last sample's time; ``"next"``: at the next sample's time (the
        last sample's for a run reaching the end). See the module docstring.
    merge_s
        Runs whose gap (next start − previous end, s) is at most this are joined (``end="last"`` only).
    decimals
        Round both times to this many decimals (None: no rounding).
    """
    t = np.asarray(t_s, dtype=float)
    starts, stops = runs(mask)
    if len(starts) == 0:
        return ()
    if end == "last":
        out: list[list[float]] = []
        for s, e in zip(starts, stops - 1, strict=True):
            if out and t[s] - out[-1][1] <= merge_s:
                out[-1][1] = float(t[e])
            else:
                out.append([float(t[s]), float(t[e])])
    elif end == "next":
        if merge_s:
            raise ValueError(f"spans_s: merge_s is supported with end='last' only, found end={end!r}")
        last = len(t) - 1
        out = [[float(t[a]), float(t[min(b, last)])] for a, b in zip(starts, stops, strict=True)]
    else:
        raise ValueError(f"spans_s: expected end='last' or 'next', found {end!r}")
    if decimals is not None:
        return tuple((round(a, decimals), round(b, decimals)) for a, b in out)
    return tuple((a, b) for a, b in out)


def in_spans(t_s: np.ndarray, spans: Iterable[Sequence[float]]) -> np.ndarray:
    """(N,) bool: ``t_s`` inside any ``(start_s, end_s)`` span, both ends included.

    The inverse of :func:`spans_s` with ``end="last"``.
    """
    t = np.asarray(t_s, dtype=float)
    out = np.zeros(len(t), dtype=bool)
    for a, b in spans:
        out[np.searchsorted(t, a, side="left") : np.searchsorted(t, b, side="right")] = True
    return out
