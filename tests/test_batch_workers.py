"""How a study's sessions are handed to workers (issue 14 item 4 / issue 15 item 4, `--jobs 2` scaling):
the schedule (one device's sessions in start order, the longest work first), a session on one thread
in a parallel worker, and the forkserver's preload that each worker starts from.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from concurrent.futures import ProcessPoolExecutor

import pytest

from omotion.batch import order_sessions
from omotion.errors import BatchError
from omotion.executors import ONE_THREAD_ENV, PRELOAD, Schedule, pool_context


def test_schedule_releases_a_device_s_sessions_one_after_the_other():
    # sessions 0..4: 0 and 2 and 3 one device (start order 2, 0, 3), 1 and 4 other devices
    ids = [("A", "2026-03-12T10:00:00Z"), ("B", "2026-03-01T10:00:00Z"), ("A", "2026-03-10T10:00:00+03:00")]
    ids += [("A", "2026-03-20T10:00:00Z"), ("", "")]
    order = order_sessions(ids, [100, 500, 100, 100, 50], ["a", "b", "c", "d", "e"])
    assert order.after == (2, None, None, 0, None)
    # the most remaining work first: B (500 bytes), then A's chain from its head (300, 200, 100), e
    assert order.priority == (1, 2, 0, 3, 4)
    s = Schedule(5, order.after, order.priority)
    pending = set(range(5))
    assert s.ready(pending) == [1, 2, 4]  # A's later sessions wait for its first
    s.done(2)
    pending -= {1, 2, 4}
    assert s.ready(pending) == [0]
    s.done(0)
    assert s.ready({3}) == [3]
    with pytest.raises(ValueError, match="priority must order every session once"):
        Schedule(3, (None, None, None), (0, 1))


def test_run_serial_follows_the_schedule():
    from omotion.batch import SessionResult
    from omotion.executors import Task, run_serial

    # tasks of sessions that do not exist: each is a failed row, run in the schedule's order
    tasks = [Task(f"/nonexistent/{n}.txt", f"/nonexistent/out/{n}", _fast(), n) for n in "abc"]
    got: list[SessionResult] = []
    run_serial(tasks, got.append, Schedule(3, (2, None, None), (1, 2, 0)))
    assert [r.input_name for r in got] == ["b", "c", "a"]
    assert all("input not found" in r.error for r in got)
    with pytest.raises(BatchError, match="session order has a cycle"):
        run_serial(tasks, got.append, Schedule(3, (1, 0, None), (0, 1, 2)))


def _fast():
    from omotion.batch import RunOptions

    return RunOptions(filters=("paper",), pdf=False)


def _worker_view() -> dict:
    import gc
    import threading

    from omotion import executors

    return {
        "env": {k: os.environ.get(k) for k in ONE_THREAD_ENV},
        "preloaded": [m for m in PRELOAD if m in sys.modules],
        "threads": threading.active_count(),
        "frozen": gc.get_freeze_count(),
        "env_all": sorted(os.environ),
        "settle": executors._settle[0],
    }


@pytest.mark.skipif("forkserver" not in multiprocessing.get_all_start_methods(), reason="no forkserver")
def test_pool_workers_start_preloaded_on_one_thread_and_the_batch_keeps_its_environment():
    before = {k: os.environ.get(k) for k in ONE_THREAD_ENV}
    ctx = pool_context()
    assert {k: os.environ.get(k) for k in ONE_THREAD_ENV} == before  # this process's own: unchanged
    with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
        view = pool.submit(_worker_view).result(timeout=300)
    # the BLAS/OpenMP pools are sized when numpy is imported: in the forkserver, with one thread
    assert view["env"] == ONE_THREAD_ENV
    # every preload module that imports is already there when a worker starts (numba's target too)
    assert "omotion._worker_preload" in view["preloaded"] and "omotion.calibration.core" in view["preloaded"]
    assert len(view["preloaded"]) >= len(PRELOAD) - 2
    assert view["threads"] == 1
    # the preload's objects are frozen for the collector in the server (its last module), so a worker's
    # full collections do not scan them (~120,000 objects: 52-74 ms a collection measured)
    assert view["frozen"] > 50_000, view["frozen"]
    assert "OMOTION_FORKSERVER_FREEZE" not in view["env_all"]


def test_the_preload_freezes_only_in_the_forkserver():
    import json
    import subprocess

    from omotion.executors import FREEZE_ENV

    code = (
        "import gc, json, os, omotion._worker_preload\n"
        "print(json.dumps([gc.get_freeze_count(), os.environ.get('OMOTION_FORKSERVER_FREEZE')]))"
    )
    env = {k: v for k, v in os.environ.items() if k != FREEZE_ENV}
    # imported elsewhere (a test walking the package's modules): nothing frozen
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    assert json.loads(p.stdout) == [0, None]
    # as the forkserver imports it: frozen, and the variable gone (the workers it forks do not carry it)
    env[FREEZE_ENV] = "1"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    frozen, left = json.loads(p.stdout)
    assert frozen > 50_000 and left is None


@pytest.mark.skipif("forkserver" not in multiprocessing.get_all_start_methods(), reason="no forkserver")
def test_a_pool_worker_freezes_what_its_first_session_left_and_only_then():
    from omotion.executors import Task, _worker_init, run_task

    task = Task("/nonexistent/a.txt", "/nonexistent/out/a", _fast(), "a")
    with ProcessPoolExecutor(
        max_workers=1, mp_context=pool_context(), initializer=_worker_init, initargs=(os.getpid(),)
    ) as pool:
        before = pool.submit(_worker_view).result(timeout=300)
        r = pool.submit(run_task, task).result(timeout=300)
        after = pool.submit(_worker_view).result(timeout=300)
        r2 = pool.submit(run_task, task).result(timeout=300)
        again = pool.submit(_worker_view).result(timeout=300)
    assert r.status == r2.status == "failed" and "input not found" in r.error
    assert before["settle"] == "first" and after["settle"] == again["settle"] == ""
    # the first session's objects joined the preload's in the permanent generation, once (the flag)
    assert after["frozen"] > before["frozen"] > 50_000


def test_run_serial_freezes_after_its_first_session_and_unfreezes_at_its_end():
    import gc

    from omotion.executors import Task, run_serial

    tasks = [Task(f"/nonexistent/{n}.txt", f"/nonexistent/out/{n}", _fast(), n) for n in "abc"]
    counts: list[int] = []
    gc.collect()
    # nothing of the test runner's frozen before (an earlier test that froze and did not unfreeze)
    assert gc.get_freeze_count() == 0, "something earlier in this process left objects frozen"
    run_serial(tasks, lambda r: counts.append(gc.get_freeze_count()))
    # frozen from the first session on (it ran: a failed row is a session that ran), not after the study
    # (a frozen object that loses its last reference is still freed: the count may drop a little)
    assert counts[0] > 10_000 and all(counts[0] - 1_000 < c <= counts[0] for c in counts[1:])
    assert gc.get_freeze_count() == 0
    # one session: nothing to gain, nothing frozen
    run_serial(tasks[:1], lambda r: counts.append(gc.get_freeze_count()))
    assert counts[3] == 0
    # a caller that froze objects itself keeps them frozen, and nothing of the study's is added
    gc.freeze()
    try:
        own = gc.get_freeze_count()
        run_serial(tasks, lambda r: counts.append(gc.get_freeze_count()))
        assert counts[4:] == [own] * 3 and gc.get_freeze_count() == own
    finally:
        gc.unfreeze()


def _sessions(root, n: int):
    from omotion.ingest.rawwrite import write_raw
    from omotion.simulation import simulate

    study = root / "study"
    for i in range(n):
        rec = simulate("arm-raise", duration_s=10.0, sample_rate_hz=50.0, seed=40 + i, subject="S01")
        write_raw(rec, study / f"s{i}.txt")
    return study


def _batch_cli(study, out, *args: str):
    import json
    import subprocess

    argv = [sys.executable, "-c", "from omotion.cli.main import cli; cli()", "-q", "batch", str(study)]
    argv += ["-o", str(out), "--filter", "paper", "--no-pdf", "--json", *args]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout)


@pytest.mark.skipif("forkserver" not in multiprocessing.get_all_start_methods(), reason="no forkserver")
def test_batch_json_says_when_and_where_each_session_ran(tmp_path):
    study = _sessions(tmp_path, 4)
    two = _batch_cli(study, tmp_path / "two", "--jobs", "2")
    one = _batch_cli(study, tmp_path / "one", "--jobs", "1")
    for d in (one, two):
        assert [s["status"] for s in d["sessions"]] == ["ok"] * 4
        for s in d["sessions"]:
            # the task's span holds the session's own run (its elapsed_s) and lies within the study
            assert d["started_s"] < s["started_s"] < s["ended_s"]
            assert s["ended_s"] - s["started_s"] >= s["elapsed_s"] > 0
            assert s["ended_s"] - d["started_s"] <= d["elapsed_s"]
    # one worker (the batch itself) against two pool workers, which ran sessions at the same time
    assert len({s["worker_pid"] for s in one["sessions"]}) == 1
    pids = {s["worker_pid"] for s in two["sessions"]}
    assert len(pids) == 2 and not pids & {s["worker_pid"] for s in one["sessions"]}
    spans = sorted((s["started_s"], s["ended_s"]) for s in two["sessions"])
    assert any(b[0] < a[1] for a, b in zip(spans, spans[1:], strict=False)), spans
    # and the study table does not depend on it
    assert (tmp_path / "one" / "study.csv").read_text() == (tmp_path / "two" / "study.csv").read_text()


_FORKSERVER_PROBE = """
import json, sys
from multiprocessing import forkserver
from omotion.executors import start_forkserver
start_forkserver(int(sys.argv[1]), sys.argv[2], sys.argv[3] or None)
print(json.dumps(forkserver._forkserver._forkserver_pid is not None))
"""


@pytest.mark.skipif("forkserver" not in multiprocessing.get_all_start_methods(), reason="no forkserver")
@pytest.mark.parametrize(
    ("jobs", "executor", "scheduler", "started"),
    [
        (2, "process", "", True),
        (1, "process", "", False),  # the sessions run in the batch process
        (1, "dask", "", True),  # a LocalCluster's workers fork from it
        (2, "dask", "tcp://127.0.0.1:1", False),  # an external cluster's workers are elsewhere
    ],
)
def test_the_forkserver_starts_only_for_workers_that_fork_from_it(jobs, executor, scheduler, started):
    import json
    import subprocess

    argv = [sys.executable, "-c", _FORKSERVER_PROBE, str(jobs), executor, scheduler]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert json.loads(p.stdout) is started


_SESSION_IMPORTS = """
import json, sys
from omotion.batch import RunOptions, run_session, prepare_study_files
from omotion.executors import PRELOAD, limit_threads
limit_threads()
opts = RunOptions(pdf=False)  # the default filters, as `omotion batch` without --filter
r = run_session(sys.argv[1], sys.argv[2], options=opts, raise_errors=False)
# what a one-sensor session never needs (a plotting library, the cluster client, the study's own report,
# the CLI, the simulator, the multi-sensor stages, scipy.ndimage: the calibration's moving averages are
# omotion.moving_average's): imported by a session, it would be preloaded or paid in every worker's
# first session
NOT_A_SESSIONS = ("matplotlib", "PIL", "dask", "distributed", "omotion.reports.study", "omotion.cli",
                  "omotion.simulation", "omotion.anatomy", "omotion.jointrun", "omotion.multirun",
                  "scipy.ndimage")
session = {"status": r.status, "matplotlib": sorted(m for m in sys.modules if m.startswith("matplotlib"))[:3],
           "unneeded": sorted(m for m in sys.modules if m.split(".")[0] in NOT_A_SESSIONS
                              or any(m == p or m.startswith(p + "_") or m.startswith(p + ".")
                                     for p in NOT_A_SESSIONS if "." in p))[:5],
           "preload": [m for m in PRELOAD if m not in sys.modules],
           "optimize": "scipy.optimize" in sys.modules, "notes": list(r.notes)}
prepare_study_files(opts)
print(json.dumps({**session, "after": "omotion.reports.study_figures" in sys.modules,
                  "after_matplotlib": sorted(m for m in sys.modules if m.startswith("matplotlib"))[:3]}))
"""


def test_a_session_imports_no_matplotlib_and_the_study_files_are_prepared_ahead(tmp_path):
    """The forkserver does not preload matplotlib because a session does not import it (its report
    draws its own SVG); the batch process imports the study files' modules ahead, and no matplotlib
    either (study.html's trend figures are svgplot's too).
    """
    import json
    import subprocess

    study = _sessions(tmp_path, 1)
    argv = [sys.executable, "-c", _SESSION_IMPORTS, str(study / "s0.txt"), str(tmp_path / "out")]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    d = json.loads(p.stdout)
    assert d["status"] == "ok"
    assert d["matplotlib"] == [], "a session imported matplotlib: add it to executors.PRELOAD"
    assert d["unneeded"] == [], f"a one-sensor session imported {d['unneeded']}: import them where used"
    assert "matplotlib.backends.backend_svg" not in PRELOAD
    # every preloaded module is one a session of the default filters imports (numba's target, loaded by
    # its kernels, aside): a name listed here would be preloaded for nothing, on the path before every
    # worker's start (a paper-only session needs no scipy.spatial: the smoother's preparation does)
    assert d["preload"] == ["omotion._worker_preload"], d["preload"]
    # a planar session's magnetometer fit is refused before its refinement: no scipy.optimize imported
    # (0.3 CPU-s; magnetometer._lm imports it where a fit calls it)
    assert any("magnetometer samples lie in a plane" in n for n in d["notes"]), d["notes"]
    assert d["optimize"] is False
    assert d["after"] is True
    assert d["after_matplotlib"] == [], (
        "the study files imported matplotlib (its trend figures are svgplot's)"
    )
