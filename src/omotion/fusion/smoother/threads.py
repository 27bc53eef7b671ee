"""When the smoother runs its independent halves in two threads (its numba kernels release the GIL)."""

from __future__ import annotations

import os

# below this many samples a second thread costs more than it saves
_PARALLEL_MIN_SAMPLES = 20_000


def _parallel(n: int) -> bool:
    """Run the two passes in two threads? (long recordings on a machine with ≥ 2 CPUs)."""
    return n >= _PARALLEL_MIN_SAMPLES and (os.cpu_count() or 1) >= 2
