"""When the smoother runs its independent halves in two threads (its numba kernels release the GIL)."""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

# below this many samples a second thread costs more than it saves
_PARALLEL_MIN_SAMPLES = 20_000


def _parallel(n: int) -> bool:
    """Run the two passes in two threads? (long recordings on a machine with ≥ 2 CPUs)."""
    return n >= _PARALLEL_MIN_SAMPLES and (os.cpu_count() or 1) >= 2


def in_halves(work: Callable[[int, int], None], n: int) -> None:
    """``work(lo, hi)`` over ``[0, n)``: as two halves in two threads when :func:`_parallel` (the
    work is independent per sample and its kernel releases the GIL), else in one call.
    """
    if not _parallel(n):
        work(0, n)
        return
    h = n // 2
    with ThreadPoolExecutor(max_workers=2) as ex:
        fut = ex.submit(work, h, n)
        work(0, h)
        fut.result()
