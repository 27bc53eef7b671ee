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

import dataclasses
import logging
import os
import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .errors import BatchError

if TYPE_CHECKING:  # imported where used: the batch starts the forkserver (pool_context) before them
    from .batch import RunOptions, SessionResult

__all__ = [
    "DASK_PRELOAD",
    "FREEZE_ENV",
    "ONE_THREAD_ENV",
    "PRELOAD",
    "WORKER_DEATH_RETRIES",
    "Schedule",
    "Task",
    "died_result",
    "identity",
    "limit_threads",
    "pool_context",
    "run_dask",
    "run_process_pool",
    "run_serial",
    "run_task",
    "start_forkserver",
]

#: The batch's logger (the messages of a study are the batch's, whichever module runs it).
log = logging.getLogger("omotion.batch")


#: Modules a worker needs for every session, imported once by the forkserver (a name that does not
#: import is skipped by it). Beyond the stages' packages, what the first session of a worker imported
#: lazily (measured: 607 modules, ~2 CPU-s, numba/llvmlite, pandas and the filters among them), which
#: every worker paid again before. Measured again with the calibration modules split out of
#: ``omotion.calibration``'s lazy package: a worker's first session still imported 464 modules
#: (scipy.optimize/sparse/linalg/spatial/special/ndimage/fft, the calibration modules, numba's CPU
#: target) and took 3.5 CPU-s against 1.5 for its second; with them here, 2 modules and 1.4 vs 1.2.
#: Not matplotlib: a session's report draws its own SVG (:mod:`omotion.reports.svgplot`) and its PDF
#: is Typst's; measured, a session imports no matplotlib module (only a joint session's figures do,
#: lazily), and its import was 0.37 CPU-s of the serial preload that every worker waits for. Not
#: scipy.ndimage either: the calibration's moving averages are :mod:`omotion.moving_average`'s (bit for
#: bit scipy's ``uniform_filter1d``), ~0.17 CPU-s less preload. Nor scipy.optimize (and the scipy.fft
#: it imports: 0.32-0.34 CPU-s, 147 modules, beside the rest): only a magnetometer fit's refinement
#: calls it (``least_squares``, imported there), and a planar session's fit is refused before it; a
#: worker whose session fits imports it then, beside the other worker rather than before both. Nor
#: scipy.spatial.transform (with the scipy.special and scipy.sparse it imports: 0.27-0.29 CPU-s, 91
#: modules): only the smoother's preparation uses it, so a paper-only study preloaded it for nothing;
#: a smoother session imports it in each worker's first session, the workers side by side, which
#: costs the wall that the serial preload did (the forkserver is the lead's critical path: ready
#: after 2.8-2.9 CPU-s, the batch's first submission after 1.4-1.5) and one import more of CPU.
#: Last (also after :data:`DASK_PRELOAD`): :mod:`omotion._worker_preload`, numba's CPU target and then
#: :func:`gc.freeze` of all that was imported, so that no worker's collections scan it.
PRELOAD = (
    "omotion.batch",
    "omotion.executors",
    "omotion.ingest",
    "omotion.ingest.truth",
    "omotion.mcap",
    "omotion.calibration",
    "omotion.calibration.core",
    "omotion.calibration.consistency",
    "omotion.calibration.io",
    "omotion.calibration.store",
    "omotion.calibration.validate",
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
    "scipy.linalg",
    "zstandard",
    "mcap.records",
    "mcap.data_stream",
    "omotion._worker_preload",  # numba's CPU target, loaded once
)

#: The preload's last module: numba's CPU target, then :func:`gc.freeze` of everything imported when
#: :data:`FREEZE_ENV` is ``"1"`` (only in the forkserver: :func:`pool_context` starts it so).
_FREEZE = "omotion._worker_preload"
FREEZE_ENV = "OMOTION_FORKSERVER_FREEZE"

#: Added to the forkserver's preload when it also starts a LocalCluster's workers
#: (:func:`run_dask`): their worker code, which each one imported in its own process before.
DASK_PRELOAD = ("distributed", "distributed.worker", "distributed.nanny")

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
    #: run the session on one thread (:func:`limit_threads`): the study runs sessions in parallel, and a
    #: session's own threads would compete with the other workers for the same cores
    one_thread: bool = False


def identity() -> tuple[str, str]:
    """(omotion version, sha256 of the configs) of this process: what a study's rows depend on."""
    # imported here: the version's importlib.metadata and the configs' modules (~0.06 CPU-s) are not
    # needed to start the forkserver, which the CLI does first (its preload is the batch's lead)
    from . import __version__
    from .config import config_hashes, json_sha256

    return __version__, json_sha256(config_hashes())


#: Environment of a worker that runs one session at a time on one core: the BLAS and OpenMP pools
#: (read when numpy is first imported: set before the forkserver imports it) and the MCAP
#: (de)compression threads (read per file).
ONE_THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
    "OMOTION_MCAP_THREADS": "1",
}


def limit_threads() -> None:
    """Make this process run a session on one thread: the environment of :data:`ONE_THREAD_ENV` (for
    what reads it later), the paper pipeline's worker thread off, and the smoother's two passes run
    one after the other. The results do not depend on it (each of these runs the same kernels on
    the same data either way); only the wall time of a lone session does.
    """
    os.environ.update(ONE_THREAD_ENV)
    from .fusion.paper import pipeline
    from .fusion.smoother import threads

    pipeline.PIPELINE_THREADS = False
    threads._PARALLEL_MIN_SAMPLES = 1 << 62  # never parallel (its only switch)


def run_task(t: Task) -> SessionResult:
    """The per-session function every executor runs (module level: picklable)."""
    t0 = time.monotonic()
    r = _run_task(t)
    if _settle[0] == "first" and not r.skipped:  # a session that ran: the pipeline is imported
        _freeze_imports()
    return dataclasses.replace(r, started_s=t0, ended_s=time.monotonic(), worker_pid=os.getpid())


#: ``"first"`` while this process is to freeze the collector's view after its next session that runs
#: (:func:`run_serial`; a pool worker, :func:`_worker_init`); ``""`` once done, and in a Dask worker,
#: whose process is not the study's
_settle = [""]


def _freeze_imports() -> None:
    """After the first session of a process that runs sessions one after another (the batch itself at
    ``--jobs 1``, a pool worker): collect its garbage once, then freeze every object left
    (:func:`gc.freeze`): the modules that session imported (the whole pipeline in the batch process,
    what the forkserver did not preload in a worker), numba's kernels loaded from the cache, the
    per-process caches. The next sessions' full collections (``ReportData.add``: one per filter) then
    scan only what they made (measured: 52-74 ms a collection before, 1.6 ms after, of a 0.12-0.19
    CPU-s session of the bench's hard case). The first session's own garbage is collected first, so
    nothing it left is kept.
    """
    import gc

    _settle[0] = ""
    gc.collect()
    gc.freeze()


def _run_task(t: Task) -> SessionResult:
    from .batch import SessionResult, run_session

    if t.one_thread:
        limit_threads()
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
    from .batch import SessionResult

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

    _settle[0] = "first"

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


def pool_context(extra: Sequence[str] = ()):
    """The process pool's multiprocessing context, its forkserver started (once per process: the
    server imports :data:`PRELOAD` and ``extra`` in the background; a pool's first worker waits for
    it; a server already running keeps its preload).
    """
    import multiprocessing

    # forkserver: workers fork from a clean server process (never from this one, which may hold
    # threads) that has imported the pipeline once, so each worker does not pay the imports;
    # spawn where there is no forkserver (Windows)
    if "forkserver" in multiprocessing.get_all_start_methods():
        from multiprocessing import forkserver

        ctx = multiprocessing.get_context("forkserver")
        # the module that freezes the collector's view of the preload last, after the extra modules too
        ctx.set_forkserver_preload([*(m for m in PRELOAD if m != _FREEZE), *extra, _FREEZE])
        # the server imports numpy (its BLAS pool sized from the environment then): started here with
        # the one-thread environment, this process's own left as it was; and told to freeze its preload
        # (omotion._worker_preload, which freezes nothing in another process that imports it)
        server_env = {**ONE_THREAD_ENV, FREEZE_ENV: "1"}
        saved = {k: os.environ.get(k) for k in server_env}
        os.environ.update(server_env)
        try:
            forkserver.ensure_running()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        return ctx
    return multiprocessing.get_context("spawn")


def start_forkserver(jobs: int, executor: str, scheduler: str | None) -> None:
    """Start the forkserver now when a study with these settings forks its workers from it (a process
    pool of two or more, a LocalCluster), so that its preload (the pipeline's imports: seconds, which
    no worker can start before) runs beside whatever the batch process does next (its own imports,
    the sessions' headers, :func:`omotion.batch.prepare_study_files`). Nothing otherwise.
    """
    if (executor == "process" and jobs > 1) or (executor == "dask" and not scheduler):
        pool_context(DASK_PRELOAD if executor == "dask" else ())


class Schedule:
    """Which sessions may start: every session whose predecessor (``after``, the previous session of
    its device: :func:`omotion.batch.order_sessions`) has finished, most urgent first (``priority``).
    ``done(i)`` marks one finished (a failed or died row included: its successors then run).
    """

    def __init__(
        self, n: int, after: Sequence[int | None] | None = None, priority: Sequence[int] | None = None
    ):
        self.after = tuple(after) if after is not None else (None,) * n
        self.priority = tuple(priority) if priority is not None else tuple(range(n))
        if sorted(self.priority) != list(range(n)) or len(self.after) != n:
            raise ValueError("Schedule: priority must order every session once, after give one per session")
        self.finished: set[int] = set()

    def done(self, i: int) -> None:
        self.finished.add(i)

    def ready(self, pending: Collection[int]) -> list[int]:
        """The sessions of ``pending`` that may start now, most urgent first."""
        return [
            i
            for i in self.priority
            if i in pending and (self.after[i] is None or self.after[i] in self.finished)
        ]


def run_serial(
    tasks: list[Task], done: Callable[[SessionResult], None], schedule: Schedule | None = None
) -> None:
    """Run ``tasks`` one after another in this process, in the schedule's order.

    After the first session that runs, this process's objects are frozen for the collector
    (:func:`_freeze_imports`) until the last one ends, then unfrozen (:func:`gc.unfreeze`): a library
    caller's heap is scanned as before once the study is done (an object of it that became cyclic
    garbage meanwhile is collected then). Not when the caller froze objects itself (it keeps its own).
    """
    import gc

    own = len(tasks) > 1 and gc.get_freeze_count() == 0
    _settle[0] = "first" if own else ""
    try:
        _run_serial(tasks, done, schedule)
    finally:
        _settle[0] = ""
        if own:
            gc.unfreeze()


def _run_serial(tasks: list[Task], done: Callable[[SessionResult], None], schedule: Schedule | None) -> None:
    sched = schedule or Schedule(len(tasks))
    pending = set(range(len(tasks)))
    while pending:
        ready = sched.ready(pending)
        if not ready:  # cannot happen for chains (each waits for an earlier one): a broken schedule
            raise BatchError("the study's session order has a cycle", found=f"{len(pending)} sessions left")
        i = ready[0]
        pending.discard(i)
        r = run_task(tasks[i])
        sched.done(i)
        done(r)


def run_process_pool(
    tasks: list[Task], jobs: int, done: Callable[[SessionResult], None], schedule: Schedule | None = None
) -> None:
    """Run ``tasks`` on a local process pool; sessions lost with a dead worker are run again.

    A session is submitted when it may start (``schedule``: the previous session of its device has
    finished), most urgent first; the pool runs what was submitted in submission order.

    A worker that dies breaks the whole :class:`~concurrent.futures.ProcessPoolExecutor` (every
    unfinished future fails with ``BrokenProcessPool``). Which session it was running is not said, but
    the pool hands work out in submission order to at most ``jobs + 1`` slots, so it is one of the
    first ``jobs + 1`` unfinished sessions (in submission order): those are suspects, run again one
    at a time in a pool of one (where a death is unambiguous); the others go back to the parallel
    pool. A suspect that has been running in :data:`WORKER_DEATH_RETRIES` + 1 dead workers is
    recorded as failed.
    """
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    sched = schedule or Schedule(len(tasks))
    ctx = pool_context()
    deaths = [0] * len(tasks)
    pending = set(range(len(tasks)))
    suspects: list[int] = []

    def finish(i: int, r: SessionResult) -> None:
        sched.done(i)
        done(r)

    while pending or suspects:
        if sched.ready(pending):
            width = jobs
        elif suspects:
            width = 1
        else:
            raise BatchError("the study's session order has a cycle", found=f"{len(pending)} sessions left")
        submitted: list[int] = []  # submission order
        lost: list[int] = []
        futs: dict[Any, int] = {}
        with ProcessPoolExecutor(
            max_workers=width, mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(),)
        ) as pool:
            if width == 1:
                _submit(pool, tasks, suspects.pop(0), futs, submitted)
            broken = False
            while True:
                if width > 1 and not broken:
                    for i in sched.ready(pending):
                        pending.discard(i)
                        if not _submit(pool, tasks, i, futs, submitted):
                            broken = True
                            lost.append(i)
                            break
                running = [f for f in futs if not f.done()]
                finished = [f for f in futs if f.done()]
                if not running and not finished:
                    break
                if not finished:
                    finished = list(wait(running, return_when=FIRST_COMPLETED).done)
                for fut in finished:
                    i = futs.pop(fut)
                    try:
                        r = fut.result()
                    except BrokenProcessPool:
                        broken = True
                        lost.append(i)
                        continue
                    finish(i, r)
        if not lost:
            continue
        rank = {i: k for k, i in enumerate(submitted)}
        lost.sort(key=lambda i: rank.get(i, len(rank)))  # submission order
        n_suspect = 1 if width == 1 else jobs + 1
        log.warning(
            "a worker process died (killed, or crashed): %d session(s) lost with the pool are run again",
            len(lost),
        )
        for i in lost[:n_suspect]:
            if i not in rank:  # never started (submitted to a broken pool)
                pending.add(i)
                continue
            deaths[i] += 1
            if deaths[i] > WORKER_DEATH_RETRIES:
                finish(i, died_result(tasks[i], f"{deaths[i]} worker processes killed or crashed running it"))
            elif i not in suspects:
                suspects.append(i)
        pending.update(lost[n_suspect:])


def _submit(pool: Any, tasks: list[Task], i: int, futs: dict[Any, int], submitted: list[int]) -> bool:
    """Submit session ``i`` to ``pool``; False when the pool is broken (a worker died)."""
    from concurrent.futures.process import BrokenProcessPool

    try:
        futs[pool.submit(run_task, tasks[i])] = i
    except BrokenProcessPool:
        return False
    submitted.append(i)
    return True


def run_dask(
    tasks: list[Task],
    jobs: int,
    scheduler: str | None,
    done: Callable[[SessionResult], None],
    schedule: Schedule | None = None,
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
            import multiprocessing

            import dask

            # the workers forked from the batch's forkserver (the pipeline and distributed preloaded,
            # numpy's pools sized for one thread: started by run_study already, else here), not
            # spawned: each spawned worker imported both itself
            method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
            if method == "forkserver":
                pool_context(DASK_PRELOAD)
            with dask.config.set({"distributed.worker.multiprocessing-method": method}):
                cluster = LocalCluster(
                    n_workers=jobs,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
            client = Client(cluster)
        sched = schedule or Schedule(len(tasks))
        pending = set(range(len(tasks)))
        with client:
            by_key: dict[str, int] = {}

            def submit_ready() -> list[Any]:
                new = []
                for i in sched.ready(pending):
                    pending.discard(i)
                    # the scheduler runs the earliest submitted first among equals: priority keeps the
                    # most urgent first when there are more ready sessions than workers
                    f = client.submit(run_task, tasks[i], pure=False, priority=len(tasks) - len(by_key))
                    by_key[f.key] = i
                    new.append(f)
                return new

            ac = as_completed(submit_ready())
            for fut in ac:
                i = by_key[fut.key]
                t = tasks[i]
                try:
                    r = fut.result()
                except KilledWorker as exc:
                    r = died_result(t, f"Dask's KilledWorker ({exc})")
                except CancelledError as exc:  # the scheduler went away (or was restarted)
                    raise BatchError(
                        "the Dask scheduler lost the study's sessions",
                        where=scheduler or "LocalCluster",
                        expected="the scheduler up until the study ends",
                        found=f"{t.name} cancelled ({type(exc).__name__}); run the batch again: the "
                        "sessions that finished are up to date and skipped",
                    ) from exc
                sched.done(i)
                done(r)
                for f in submit_ready():
                    ac.add(f)
            if pending:
                raise BatchError(
                    "the study's session order has a cycle", found=f"{len(pending)} sessions left"
                )
    except OSError as exc:
        raise BatchError(
            f"cannot reach the Dask scheduler: {exc}", where=scheduler or "LocalCluster"
        ) from exc
    finally:
        if cluster is not None:
            cluster.close()
        for name, lg in quiet.items():
            lg.setLevel(levels[name])
