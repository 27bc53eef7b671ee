"""The two-thread pipeline of the fast path: stage 1, the angle filters and the outputs over chunks.

The kernels release the GIL; with two or more CPUs the chunks' stages overlap (see :func:`_pipeline`),
with bit-identical results. :data:`PIPELINE_CHUNK` and :data:`PIPELINE_THREADS` are read at every call.
"""

from __future__ import annotations

import os

#: Samples per chunk of the two-thread pipeline of :func:`run_paper_online`.
PIPELINE_CHUNK = 65536
#: Run the pipeline's side stages in a worker thread: None = when the machine has two or more CPUs.
PIPELINE_THREADS: bool | None = None
_POOL: dict = {}


def _worker():
    """The pipeline's worker thread (one per process: a forked child makes its own)."""
    from concurrent.futures import ThreadPoolExecutor

    pid = os.getpid()
    if _POOL.get("pid") != pid:
        _POOL["pid"] = pid
        _POOL["pool"] = ThreadPoolExecutor(max_workers=1, thread_name_prefix="omotion-pipeline")
    return _POOL["pool"]


def _pipeline(n: int, stage1, stage3, out, threads: bool | None = None) -> None:
    """Run ``stage1(a, b)``, ``stage3(a, b)``, ``out(a, b)`` over consecutive chunks, in this order.

    ``stage1`` and ``stage3`` are sequential recursions (each continues its own state from chunk
    to chunk); ``stage3`` needs the chunk's ``stage1``; ``out`` needs only the chunk's ``stage3``.
    With two or more CPUs the main thread runs ``stage3`` on chunk i (then ``out`` on the first
    quarter of chunk i−1, to balance the load) while a worker thread runs ``stage1`` on chunk i+1
    and ``out`` on the rest of chunk i−1 (the kernels release the GIL). Every kernel
    sees the same data in the same order either way, so the result does not depend on it.
    """
    if threads is None:
        threads = PIPELINE_THREADS if PIPELINE_THREADS is not None else (os.cpu_count() or 1) > 1
    bounds = [(a, min(a + PIPELINE_CHUNK, n)) for a in range(0, n, PIPELINE_CHUNK)] or [(0, 0)]
    if not threads or len(bounds) == 1:
        for a, b in bounds:
            stage1(a, b)
            stage3(a, b)
            out(a, b)
        return

    def side(i: int) -> None:
        if i + 1 < len(bounds):
            stage1(*bounds[i + 1])
        if i > 0:
            out(split(i - 1), bounds[i - 1][1])

    def split(i: int) -> int:  # the main thread takes the first quarter of a chunk's outputs
        a, b = bounds[i]
        return a + (b - a) // 4

    pool = _worker()
    stage1(*bounds[0])
    for i, (a, b) in enumerate(bounds):
        job = pool.submit(side, i)
        try:
            stage3(a, b)
            if i > 0:
                out(bounds[i - 1][0], split(i - 1))
        finally:
            job.result()
    out(*bounds[-1])
