"""Studies that survive what happens to real runs (issue 15 item 4): a real ``dask scheduler`` with two
``dask worker`` processes on loopback, one of them killed with ``kill -9`` mid-study; a process-pool
worker killed mid-session; the whole ``omotion batch`` killed and rerun; progress on stderr.

Every process is real (subprocesses in their own process groups, torn down by a finalizer even when a
test fails); every comparison is against the study.csv of an uninterrupted local process-pool run.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("omotion.fusion.api", reason="fusion stage not in the tree yet")

import omotion  # noqa: E402
from omotion._io import LOCK_NAME  # noqa: E402
from omotion.batch import SessionResult, StudyProgress, run_study  # noqa: E402
from omotion.ingest.rawwrite import write_raw  # noqa: E402
from omotion.simulation import save_truth, simulate  # noqa: E402
from test_batch import FAST, _study, frozen_configs  # noqa: E402, F401  (frozen_configs: autouse here too)

CLI_FAST = ("--filter", "paper", "--no-pdf")
#: Generous bound of any wait on a loaded, shared machine (a session takes 5-60 s there).
TIMEOUT_S = 600.0


def _env() -> dict[str, str]:
    env = dict(os.environ)  # OMOTION_CONFIG_DIR and OMOTION_CALIBRATION_STORE of the fixtures included
    src = str(Path(omotion.__file__).resolve().parents[1])
    env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


class Processes:
    """Subprocesses, each in its own process group, killed (the whole group) at teardown."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self, argv: list[str], log: Path) -> subprocess.Popen:
        fh = log.open("w")
        p = subprocess.Popen(
            argv, env=_env(), stdout=fh, stderr=subprocess.STDOUT, start_new_session=True, text=True
        )
        fh.close()
        self.procs.append(p)
        return p

    def cli(self, *args, log: Path) -> subprocess.Popen:
        return self.start(
            [sys.executable, "-c", "from omotion.cli.main import cli; cli()", *map(str, args)], log
        )

    def teardown(self) -> None:
        for p in self.procs:
            with contextlib.suppress(OSError, subprocess.TimeoutExpired):
                os.killpg(p.pid, signal.SIGKILL)
        for p in self.procs:
            with contextlib.suppress(OSError, subprocess.TimeoutExpired):
                p.wait(timeout=30)


@pytest.fixture
def procs():
    ps = Processes()
    try:
        yield ps
    finally:
        ps.teardown()


def _data_rows(p: Path) -> list[str]:
    return [ln for ln in p.read_text(encoding="utf-8").splitlines() if not ln.startswith("#")]


def _manifest(d: Path) -> dict | None:
    try:
        m = json.loads((d / "run.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return m if isinstance(m, dict) else None


def _running_pid(out: Path, groups: set[int] | None = None) -> tuple[Path, int] | None:
    """A session folder whose run.json says ``running``, and the pid running it (in ``groups``)."""
    for rj in sorted(out.rglob("run.json")):
        if "broken" in rj.parent.name:  # it fails at once: kill a session that has work to lose
            continue
        m = _manifest(rj.parent)
        if m and m.get("status") == "running" and m.get("pid"):
            pid = int(m["pid"])
            try:
                g = os.getpgid(pid)
            except ProcessLookupError:
                continue
            if groups is None or g in groups:
                return rj.parent, pid
    return None


def _wait_for(what: str, cond, proc: subprocess.Popen | None = None, log: Path | None = None):
    t0 = time.monotonic()
    while time.monotonic() - t0 < TIMEOUT_S:
        v = cond()
        if v:
            return v
        if proc is not None and proc.poll() is not None:
            text = log.read_text() if log is not None else ""
            pytest.fail(f"the process ended (rc {proc.returncode}) before {what}:\n{text[-3000:]}")
        time.sleep(0.02)
    pytest.fail(f"timed out after {TIMEOUT_S:.0f} s waiting for {what}")


def _assert_clean(session_dir: Path) -> None:
    """One finished run's outputs, nothing a killed run left (temporary files, a stale lock)."""
    m = _manifest(session_dir)
    assert m is not None and m["status"] == "ok", m
    names = set(os.listdir(session_dir))
    assert names == set(m["outputs"]) | {"run.json"}, names
    assert LOCK_NAME not in names


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    return _study(tmp_path_factory.mktemp("cluster"))


@pytest.fixture(scope="module")
def reference(study, tmp_path_factory):
    """study.csv of an uninterrupted run on the local process pool."""
    out = tmp_path_factory.mktemp("ref") / "process"
    res = run_study(study, out, jobs=2, executor="process", options=FAST)
    assert res.n_ok == 2 and res.n_failed == 1
    return res.study_csv.read_text(encoding="utf-8")


# --------------------------------------------------------------------------------------------------
# A real Dask cluster: a scheduler and two workers on loopback
# --------------------------------------------------------------------------------------------------


@pytest.fixture
def dask_cluster(procs, tmp_path):
    """A ``dask scheduler`` and two ``dask worker`` processes (nanny + one single-threaded worker each),
    on 127.0.0.1 with ports the kernel picked (read back from the scheduler file). Yields (address,
    worker Popen list, scheduler Popen); every process group is killed at teardown.
    """
    pytest.importorskip(
        "distributed", reason="dask.distributed not installed: external-scheduler tests skipped"
    )
    from distributed import Client

    sched_file = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]
    scheduler = procs.start(
        [
            *dask,
            "scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            "0",
            "--no-dashboard",
            "--scheduler-file",
            str(sched_file),
        ],
        tmp_path / "scheduler.log",
    )
    _wait_for("the scheduler file", lambda: sched_file.is_file() and sched_file.stat().st_size > 0)
    address = json.loads(sched_file.read_text())["address"]
    workers = [
        procs.start(
            [
                *dask,
                "worker",
                "--scheduler-file",
                str(sched_file),
                "--host",
                "127.0.0.1",
                "--nthreads",
                "1",
                "--nworkers",
                "1",
                "--no-dashboard",
                "--local-directory",
                str(tmp_path / f"w{i}"),
                "--name",
                f"w{i}",
            ],
            tmp_path / f"worker{i}.log",
        )
        for i in range(2)
    ]
    with Client(address, timeout="60s") as c:
        c.wait_for_workers(2, timeout=TIMEOUT_S)
    return address, workers, scheduler


@pytest.mark.slow
def test_external_scheduler_two_workers_same_study_csv(study, reference, dask_cluster, procs, tmp_path):
    address, _, _ = dask_cluster
    out = tmp_path / "dask"
    log = tmp_path / "batch.log"
    # the command: --scheduler alone runs on Dask (no --executor needed)
    p = procs.cli("batch", study, "-o", out, "--scheduler", address, *CLI_FAST, log=log)
    assert p.wait(timeout=TIMEOUT_S) == 1, log.read_text()  # 1: the broken session failed (and only it)
    text = log.read_text()
    assert "3 sessions: 2 ok (0 up to date), 1 failed" in text, text
    assert (out / "study.csv").read_text(encoding="utf-8") == reference
    for s in ("S01/S01-0", "S01/S01-1"):
        _assert_clean(out / s)


@pytest.mark.slow
def test_worker_killed_mid_study_its_session_runs_elsewhere(study, reference, dask_cluster, procs, tmp_path):
    address, workers, _ = dask_cluster
    out = tmp_path / "dask-kill"
    log = tmp_path / "batch.log"
    p = procs.cli("batch", study, "-o", out, "--executor", "dask", "--scheduler", address, *CLI_FAST, log=log)
    groups = {w.pid for w in workers}
    session, pid = _wait_for("a worker running a session", lambda: _running_pid(out, groups), p, log)
    victim = os.getpgid(pid)
    os.killpg(victim, signal.SIGKILL)  # nanny and worker: nothing restarts it
    assert p.wait(timeout=TIMEOUT_S) == 1, log.read_text()
    assert next(w for w in workers if w.pid == victim).wait(timeout=30) == -signal.SIGKILL
    text = log.read_text()
    assert "3 sessions: 2 ok (0 up to date), 1 failed" in text, text
    assert (out / "study.csv").read_text(encoding="utf-8") == reference
    _assert_clean(session)  # the killed session was run again (elsewhere), its folder holds that run


@pytest.mark.slow
def test_scheduler_killed_mid_study_stops_the_batch_with_a_message(study, dask_cluster, procs, tmp_path):
    """Losing the scheduler is not a study with missing rows: exit 1, no study.csv, the way out said."""
    address, workers, scheduler = dask_cluster
    out = tmp_path / "dask-nosched"
    log = tmp_path / "batch.log"
    p = procs.cli("batch", study, "-o", out, "--executor", "dask", "--scheduler", address, *CLI_FAST, log=log)
    _wait_for("a worker running a session", lambda: _running_pid(out, {w.pid for w in workers}), p, log)
    os.killpg(scheduler.pid, signal.SIGKILL)
    assert p.wait(timeout=TIMEOUT_S) == 1, log.read_text()
    text = log.read_text()
    assert "Traceback" not in text, text
    assert "Dask scheduler" in text and "run the batch again" in text, text
    assert not (out / "study.csv").exists()


def test_identity_mismatch_is_a_failed_row(tmp_path):
    """A worker with another omotion or other configs does not compute a row of this study."""
    from omotion.executors import Task, run_task

    r = run_task(
        Task(str(tmp_path / "x.txt"), str(tmp_path / "o"), FAST, "x.txt", ("0.0.0-other", "ab" * 32))
    )
    assert isinstance(r, SessionResult) and r.status == "failed"
    assert "another omotion or other configs" in r.error and "0.0.0-other" in r.error
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------------------------------
# The local process pool: a worker killed mid-session
# --------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_pool_worker_killed_mid_session_is_retried(study, reference, procs, tmp_path):
    out = tmp_path / "pool-kill"
    log = tmp_path / "batch.log"
    p = procs.cli("batch", study, "-o", out, "--jobs", "2", *CLI_FAST, log=log)
    session, pid = _wait_for("a pool worker running a session", lambda: _running_pid(out, {p.pid}), p, log)
    assert pid != p.pid  # a worker of the pool, not the batch process
    os.kill(pid, signal.SIGKILL)
    assert p.wait(timeout=TIMEOUT_S) == 1, log.read_text()
    text = log.read_text()
    assert "a worker process died" in text and "run again" in text, text
    assert "3 sessions: 2 ok (0 up to date), 1 failed" in text, text
    assert (out / "study.csv").read_text(encoding="utf-8") == reference
    _assert_clean(session)


# --------------------------------------------------------------------------------------------------
# The whole batch killed and rerun; progress on stderr
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def study5(tmp_path_factory):
    """Five 10-s sessions and a broken one: enough that a kill lands between two of them."""
    root = tmp_path_factory.mktemp("five") / "five"
    for i in range(5):
        rec = simulate(
            "arm-raise",
            duration_s=10.0,
            sample_rate_hz=50.0,
            seed=20 + i,
            subject=f"P{i % 2}",
            session=f"P{i % 2}-{i}",
            start_time=f"2026-04-{1 + i:02d}T09:00:00+02:00",
        )
        save_truth(rec, write_raw(rec, root / f"P{i % 2}" / f"P{i % 2}-{i}.txt"))
    (root / "broken.txt").write_text("# omotion_format: 1\ntime_ms,acc_x\nnot,a,number\n", encoding="utf-8")
    return root


def _progress_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.startswith("sessions ") and " done (" in ln]


@pytest.mark.slow
def test_batch_killed_and_rerun_finishes_only_what_is_missing(study5, procs, tmp_path):
    # the uninterrupted run, and its progress lines
    ref = tmp_path / "ref"
    ref_log = tmp_path / "ref.log"
    p = procs.cli("batch", study5, "-o", ref, "--jobs", "2", *CLI_FAST, log=ref_log)
    assert p.wait(timeout=TIMEOUT_S) == 1, ref_log.read_text()
    lines = _progress_lines(ref_log.read_text())
    assert 1 <= len(lines) <= 6, lines  # at most one a session (and a second)
    assert lines[-1].startswith("sessions 6/6 done (5 ok, 1 failed, 0 up to date)"), lines
    assert "ETA 0 s" in lines[-1] and all("ETA" in ln for ln in lines)

    # the same study killed (kill -9 of the batch process only) once a session is done and others are not
    out = tmp_path / "killed"
    log = tmp_path / "killed.log"
    p = procs.cli("batch", study5, "-o", out, "--jobs", "2", *CLI_FAST, log=log)

    def some_done():
        ms = [_manifest(d.parent) for d in out.rglob("run.json")]
        return sum(1 for m in ms if m and m.get("status") == "ok") >= 1

    _wait_for("a first finished session", some_done, p, log)
    os.kill(p.pid, signal.SIGKILL)
    assert p.wait(timeout=30) == -signal.SIGKILL
    # its pool workers die with it (no orphan still writing and holding a session folder's lock)
    _wait_for("the killed batch's workers to be gone", lambda: not _group_alive(p.pid))
    done_before = {
        d.parent.relative_to(out).as_posix(): (d.parent / "session.mcap").stat().st_mtime_ns
        for d in out.rglob("run.json")
        if (_manifest(d.parent) or {}).get("status") == "ok"
    }
    assert 1 <= len(done_before) < 5, done_before

    # the rerun skips what was done, runs the rest, and equals the uninterrupted run
    log2 = tmp_path / "rerun.log"
    p2 = procs.cli("batch", study5, "-o", out, "--jobs", "2", "--json", *CLI_FAST, log=log2)
    assert p2.wait(timeout=TIMEOUT_S) == 1, log2.read_text()
    text = log2.read_text()
    summary = json.loads(text[text.index("{") : text.rindex("}") + 1])
    assert summary["skipped"] == len(done_before) and summary["ok"] == 5 and summary["failed"] == 1
    skipped = {s["input"].removesuffix(".txt") for s in summary["sessions"] if s["skipped"]}
    assert skipped == set(done_before)
    for rel, mtime in done_before.items():
        assert (out / rel / "session.mcap").stat().st_mtime_ns == mtime, rel  # not rewritten
    assert (out / "study.csv").read_text(encoding="utf-8") == (ref / "study.csv").read_text(encoding="utf-8")
    for d in out.rglob("run.json"):
        if (_manifest(d.parent) or {}).get("status") == "ok":
            _assert_clean(d.parent)
    assert _progress_lines(text)[-1].startswith(
        f"sessions 6/6 done (5 ok, 1 failed, {len(done_before)} up to date)"
    )

    # --quiet: no progress lines
    log3 = tmp_path / "quiet.log"
    p3 = procs.cli("-q", "batch", study5, "-o", out, *CLI_FAST, log=log3)
    assert p3.wait(timeout=TIMEOUT_S) == 1
    assert _progress_lines(log3.read_text()) == []


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    # zombies count as gone: they hold no lock and write nothing
    for pid in os.listdir("/proc"):
        if pid.isdigit():
            try:
                stat = Path(f"/proc/{pid}/stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2 :].split()
            if int(fields[2]) == pgid and fields[0] != "Z":
                return True
    return False


# --------------------------------------------------------------------------------------------------
# The progress record
# --------------------------------------------------------------------------------------------------


def test_study_progress_counts_and_eta():
    p = StudyProgress(total=4, started=time.monotonic() - 10.0)
    assert p.eta_s is None and "ETA unknown" in p.line()
    p.add(SessionResult("a", "", "ok", skipped=True))
    assert p.eta_s is None  # an up-to-date session says nothing about the pace
    p.add(SessionResult("b", "", "ok"))
    p.add(SessionResult("c", "", "failed", error="x"))
    assert p.eta_s == pytest.approx(10.0 / 2 * 1, rel=0.05)  # 2 sessions ran in ~10 s, 1 left
    line = p.line()
    assert line.startswith("sessions 3/4 done (2 ok, 1 failed, 1 up to date), 10 s elapsed, ETA 5 s"), line
    p.add(SessionResult("d", "", "ok"))
    assert p.eta_s == 0.0 and p.line().endswith("ETA 0 s")
