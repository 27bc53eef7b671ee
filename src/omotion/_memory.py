"""Give the C heap's free memory back to the operating system between the stages of a long run.

glibc's ``malloc`` keeps memory freed by small and mid-sized allocations (the blocks of the streamed
ingest, the calibration's temporaries) in the process's heap for reuse; the large arrays of the next
stage (the smoother's, > 32 MiB each) are mapped afresh instead, so that heap stays resident beside
them and adds to the run's peak (measured at 24 h, 100 Hz: ~0.7 GB after the read). :func:`trim`
asks ``malloc_trim(0)`` to return it: a one-shot call that changes no allocator setting and no value,
a no-op where the C library has no such function (musl, macOS, Windows).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools


@functools.cache
def _malloc_trim():  # noqa: ANN202 - a ctypes function or None
    name = ctypes.util.find_library("c")
    if not name:
        return None
    try:
        fn = ctypes.CDLL(name).malloc_trim
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_size_t]
    fn.restype = ctypes.c_int
    return fn


def trim() -> bool:
    """Return the heap's free pages to the OS (``malloc_trim(0)``); whether the call was made. The
    spilled arrays at rest between stages (the run's recording: :func:`omotion._spill.rest`) leave
    the process's memory too (their data stays in their file).
    """
    from ._spill import release_resting

    release_resting()
    fn = _malloc_trim()
    if fn is None:
        return False
    fn(0)
    return True
