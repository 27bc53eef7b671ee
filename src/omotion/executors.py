"""How a study's sessions run: the tasks sent to workers and the two executors (issue 15 item 4).

:func:`omotion.batch.run_study` builds one :class:`Task` per session and hands them to
:func:`run_process_pool` (a local process pool, forkserver with the pipeline preloaded) or
:func:`run_dask` (a ``dask.distributed`` cluster: a LocalCluster, or the scheduler given). Both call
``done(result)`` once per session, in completion order, and never lose a study to a dead worker: a
session whose worker died runs again (:data:`WORKER_DEATH_RETRIES`), then becomes a failed row
(:func:`died_result`). A worker whose omotion version or configs differ from the batch's refuses the
session (:func:`identity`). Split out of :mod:`omotion.batch` (the per-session pipeline, the rerun keys
and the study table stay there).
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

from . import __version__
from .batch import RunOptions, SessionResult, _sha_json, run_session
from .config import config_hashes
from .errors import BatchError

__all__ = [
    "PRELOAD",
    "WORKER_DEATH_RETRIES",
    "Task",
    "died_result",
    "identity",
    "run_dask",
    "run_process_pool",
    "run_task",
]

#: The batch's logger (the messages of a study are the batch's, whichever module runs it).
log = logging.getLogger("omotion.batch")


#: Modules a worker needs for every session, imported once by the forkserver (a name that does not
#: import is skipped by it). Beyond the stages' packages, what the first session of a worker imported
#: lazily (measured: 607 modules, ~2 CPU-s, numba/llvmlite, pandas and the filters among them), which
#: every worker paid again before.
PRELOAD = (
    "omotion.batch",
    "omotion.executors",
    "omotion.ingest",
    "omotion.ingest.truth",
    "omotion.mcap",
    "omotion.calibration",
    "omotion.fusion.api",
    "omotion.fusion.adapters",
    "omotion.fusion.paper",
    "omotion.fusion.smoother",
    "omotion.fusion.reference",
    "omotion.fusion.ecompass",
    "omotion.fusion.uncertainty",
    "omotion.fusion.metrics",
    "omotion.reports.html",
    "omotion.reports.pdf",
    "pandas",
    "matplotlib.backends.backend_svg",
)

#: How many times a session is started again after the worker process running it died (``kill -9``,
#: the OOM killer, a crash in native code) before it is recorded as failed. The process pool runs
#: such a session again alone (one worker), so a second death is its own and not a neighbour's.
WORKER_DEATH_RETRIES = 2


@dataclass(frozen=True)
class Task:
    """One session of a study, as sent to a worker (picklable). ``expect`` is the client's omotion
    version and configs hash: a worker with others would compute another study, and refuses.
    """

    src: str
    out: str
    options: RunOptions
    name: str
    expect: tuple[str, str] = ("", "")


def identity() -> tuple[str, str]:
    """(omotion version, sha256 of the configs) of this process: what a study's rows depend on."""
    return __version__, _sha_json(config_hashes())


def run_task(t: Task) -> SessionResult:
    """The per-session function every executor runs (module level: picklable)."""
    if t.expect != ("", ""):
        mine = identity()
        if mine != t.expect:
            return SessionResult(
                input_name=t.name,
                out_dir=t.out,
                status="failed",
                error=str(
                    BatchError(
                        "the worker runs another omotion or other configs than the batch",
                        where=f"{t.name} on {_hostname()}",
                        expected=f"omotion {t.expect[0]}, configs sha256 {t.expect[1][:12]}…",
                        found=f"omotion {mine[0]}, configs sha256 {mine[1][:12]}…",
                    )
                ),
            )
    return run_session(t.src, t.out, options=t.options, raise_errors=False, input_name=t.name)


def _hostname() -> str:
    import socket

    return socket.gethostname()


def died_result(t: Task, found: str) -> SessionResult:
    """The failed row of a session whose worker died every time it ran it (``found``: how often)."""
    return SessionResult(
        input_name=t.name,
        out_dir=t.out,
        status="failed",
        error=str(
            BatchError(
                "the worker process running this session died every time",
                where=t.name,
                expected="the session to finish (it is retried after a worker dies)",
                found=f"{found}; the session may crash the interpreter or exhaust the memory",
            )
        ),
    )


def _worker_init(batch_pid: int) -> None:
    """A pool worker dies with the batch process: a batch killed with ``kill -9`` leaves no orphan worker
    still writing into (and locking) a session folder its rerun needs.

    Nothing else does it: a forkserver worker's parent is the forkserver, which stays up as long as a
    worker holds the batch's "alive" pipe (each one does), and a pool worker blocks on its queue (or
    finishes its session) when the batch is gone. So a daemon thread waits on a pidfd of the batch
    (Linux ≥ 5.3; elsewhere it polls the pid once a second) and ends the worker when it exits.
    """
    import threading

    def watch() -> None:
        try:
            fd = os.pidfd_open(batch_pid)
        except ProcessLookupError:  # already gone
            os._exit(1)
        except (AttributeError, OSError):  # no pidfd: poll
            while True:
                time.sleep(1.0)
                try:
                    os.kill(batch_pid, 0)
                except ProcessLookupError:
                    os._exit(1)
                except PermissionError:  # alive, another user's pid (reused): keep going
                    pass
        import select

        select.select([fd], [], [])
        os._exit(1)

    threading.Thread(target=watch, name="omotion-batch-watch", daemon=True).start()


def _pool_context():
    import multiprocessing

    # forkserver: workers fork from a clean server process (never from this one, which may hold
    # threads) that has imported the pipeline once, so each worker does not pay the imports;
    # spawn where there is no forkserver (Windows)
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(PRELOAD))
        return ctx
    return multiprocessing.get_context("spawn")


def run_process_pool(tasks: list[Task], jobs: int, done: Callable[[SessionResult], None]) -> None:
    """Run ``tasks`` on a local process pool; sessions lost with a dead worker are run again.

    A worker that dies breaks the whole :class:`~concurrent.futures.ProcessPoolExecutor` (every
    unfinished future fails with ``BrokenProcessPool``). Which session it was running is not said, but
    the pool hands work out in submission order to at most ``jobs + 1`` slots, so it is one of the
    first ``jobs + 1`` unfinished sessions: those are suspects, run again one at a time in a pool of one
    (where a death is unambiguous); the others go back to the parallel pool. A suspect that has been
    running in :data:`WORKER_DEATH_RETRIES` + 1 dead workers is recorded as failed.
    """
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    ctx = _pool_context()
    deaths = [0] * len(tasks)
    pending = list(range(len(tasks)))
    suspects: list[int] = []
    while pending or suspects:
        if pending:
            batch, width, pending = pending, jobs, []
        else:
            batch, width = [suspects.pop(0)], 1
        lost: list[int] = []
        with ProcessPoolExecutor(
            max_workers=width, mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(),)
        ) as pool:
            futs = {pool.submit(run_task, tasks[i]): i for i in batch}
            for fut in as_completed(futs):
                try:
                    done(fut.result())
                except BrokenProcessPool:
                    lost.append(futs[fut])
        if not lost:
            continue
        lost.sort()  # submission order
        n_suspect = 1 if width == 1 else jobs + 1
        log.warning(
            "a worker process died (killed, or crashed): %d session(s) lost with the pool are run again",
            len(lost),
        )
        for i in lost[:n_suspect]:
            deaths[i] += 1
            if deaths[i] > WORKER_DEATH_RETRIES:
                done(died_result(tasks[i], f"{deaths[i]} worker processes killed or crashed running it"))
            elif i not in suspects:
                suspects.append(i)
        pending = lost[n_suspect:]


def run_dask(
    tasks: list[Task], jobs: int, scheduler: str | None, done: Callable[[SessionResult], None]
) -> None:
    """Run ``tasks`` on a Dask cluster. A worker lost mid-session (killed, its machine gone) makes the
    scheduler run its sessions on another worker (``distributed.scheduler.allowed-failures`` times,
    3 by default); past that, ``KilledWorker`` is recorded as the session's failure. Losing the
    scheduler itself stops the study (a rerun finishes what is missing).
    """
    from concurrent.futures import CancelledError

    try:
        from dask.distributed import Client, LocalCluster, as_completed
        from distributed.scheduler import KilledWorker
    except ImportError as exc:
        raise BatchError(
            "the dask executor needs dask.distributed", expected="pip install 'omotion[dask]'", found=str(exc)
        ) from exc
    cluster = None
    # distributed logs its own tracebacks when it loses the scheduler; the error raised here says it
    # (what was lost, what to do): its log is for -vv
    quiet = {
        name: logging.getLogger(name)
        for name in ["distributed", "distributed.client", *logging.root.manager.loggerDict]
        if name.startswith("distributed")
    }
    levels = {name: lg.level for name, lg in quiet.items()}
    if not log.isEnabledFor(logging.DEBUG):
        for lg in quiet.values():
            lg.setLevel(logging.CRITICAL)
    try:
        if scheduler:
            client = Client(scheduler, timeout="30s")
        else:
            cluster = LocalCluster(
                n_workers=jobs,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            client = Client(cluster)
        with client:
            futs = client.map(run_task, tasks, pure=False)
            by_key = {f.key: t for f, t in zip(futs, tasks, strict=True)}
            for fut in as_completed(futs):
                t = by_key[fut.key]
                try:
                    done(fut.result())
                except KilledWorker as exc:
                    done(died_result(t, f"Dask's KilledWorker ({exc})"))
                except CancelledError as exc:  # the scheduler went away (or was restarted)
                    raise BatchError(
                        "the Dask scheduler lost the study's sessions",
                        where=scheduler or "LocalCluster",
                        expected="the scheduler up until the study ends",
                        found=f"{t.name} cancelled ({type(exc).__name__}); run the batch again: the "
                        "sessions that finished are up to date and skipped",
                    ) from exc
    except OSError as exc:
        raise BatchError(
            f"cannot reach the Dask scheduler: {exc}", where=scheduler or "LocalCluster"
        ) from exc
    finally:
        if cluster is not None:
            cluster.close()
        for name, lg in quiet.items():
            lg.setLevel(levels[name])
