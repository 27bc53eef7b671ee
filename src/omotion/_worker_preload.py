"""Imported by the batch's forkserver (:data:`omotion.executors.PRELOAD`), never by the pipeline: what
every session pays on its worker's first run and is the same in every worker, done once before the
workers fork.

numba loads its CPU target (the typing and lowering registries: ~200 modules, 0.77 CPU-s measured)
the first time any jitted kernel is called or loaded from its cache; here it is loaded once in the
server, so a forked worker starts with it.

Then the garbage collector's view of all that is frozen (:func:`gc.freeze`, as the Python docs advise for
a process that forks workers): the ~120,000 objects the preload created (modules, functions, numba's
registries) go to the permanent generation, which no collection scans. A worker forked from the server
inherits them frozen, so its full collections (``ReportData.add`` runs one per filter, to free the filter
stage's cycles) scan only what its sessions made: measured 52-74 ms a collection before, 1.6 ms after,
of a 0.12-0.19 CPU-s session of the bench's hard case (10 s at 50 Hz, the paper filter). Nothing is
freed later than before (the preload's modules live as long as the process), and a session's own
cycles are collected as before. It is last in the server's preload (:func:`omotion.executors.
pool_context`), so that everything preloaded is frozen. It freezes only where
``$OMOTION_FORKSERVER_FREEZE`` is ``1`` (:data:`omotion.executors.FREEZE_ENV`: set in the server's
environment when it is started, and removed here, so the workers it forks do not carry it): a process
that imports this module otherwise (a test walking the package's modules) keeps its collector as it was.
"""

from __future__ import annotations

import gc
import os

try:
    from numba.core.registry import cpu_target
except ImportError:  # numba absent: the pipeline's pure-Python paths run, nothing to warm
    cpu_target = None

if cpu_target is not None:
    cpu_target.target_context.refresh()
    cpu_target.typing_context.refresh()

if os.environ.pop("OMOTION_FORKSERVER_FREEZE", "") == "1":
    gc.freeze()
