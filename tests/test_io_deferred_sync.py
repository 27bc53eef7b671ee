"""fsync off a session's path (``omotion._io.deferred_sync``): the session writer renames its finished
file at once and a background thread syncs it while the session goes on; the session's run.json says
ok only after the syncs, so a run killed before them is run again, never trusted.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import omotion
from omotion._io import DeferredSync, current_deferred_sync, deferred_sync
from omotion.mcap.session import write_session
from omotion.simulation import simulate

#: Generous bound of a wait on a loaded, shared machine.
TIMEOUT_S = 600.0


@pytest.fixture(scope="module")
def recording():
    return simulate("arm-raise", duration_s=10.0, sample_rate_hz=50.0, seed=3)


def test_inside_the_block_the_file_is_renamed_at_once_and_synced_on_a_thread(recording, tmp_path):
    with deferred_sync() as d:
        assert current_deferred_sync() is d
        path = write_session(recording, tmp_path / "session.mcap")
        # complete under its final name at once, the partial file gone: readers see it now
        assert path.is_file() and not (tmp_path / "session.mcap.partial").exists()
        d.wait()
        assert d.synced == 1 and d.sync_s > 0
        # another thread is not in the block: its writers sync themselves (before the rename)
        seen: list[DeferredSync | None] = []
        t = threading.Thread(target=lambda: seen.append(current_deferred_sync()))
        t.start()
        t.join()
        assert seen == [None]
        write_session(recording, tmp_path / "b" / "session.mcap")
    assert d.synced == 2
    assert current_deferred_sync() is None
    assert not any(t.name == "omotion-fsync" for t in threading.enumerate())  # the thread ended
    # outside any block: synced by the writer itself, nothing handed over
    write_session(recording, tmp_path / "c" / "session.mcap")
    assert d.synced == 2
    from omotion.mcap import read_session

    assert len(read_session(path).time_ns) == len(recording.time_ns)


def test_a_failed_fsync_is_raised_by_wait_naming_the_file(tmp_path):
    """fsync of a pipe fails (EINVAL), a real failure of the call the thread makes: the file is not
    known to be on disk, so ``wait`` raises it with the file's name, and so does leaving the block
    when nothing waited.
    """
    target = tmp_path / "fused.mcap"
    with deferred_sync() as d:
        r, w = os.pipe()
        os.close(w)
        d.submit(r, target)
        with pytest.raises(OSError) as err:
            d.wait()
        assert err.value.filename == str(target)
    with pytest.raises(OSError) as err:
        with deferred_sync() as d:
            r, w = os.pipe()
            os.close(w)
            d.submit(r, target)
    assert err.value.filename == str(target)
    # the block's own error wins: the sync error does not replace it
    with pytest.raises(KeyError):
        with deferred_sync() as d:
            r, w = os.pipe()
            os.close(w)
            d.submit(r, target)
            raise KeyError("the session's error")


# A session killed after its files were renamed, before their syncs: the rerun runs it again
# --------------------------------------------------------------------------------------------------

#: ``omotion`` whose fsync thread never gets to sync (a power cut before the disk has the files: the
#: process is killed while it waits), every other fsync as usual. A fault injected into the real CLI
#: in its own process, not a mock of the run: everything else is the real ``omotion run``.
_HELD_SYNC = """
import os, threading
_fsync = os.fsync
def _held(fd):
    if threading.current_thread().name == "omotion-fsync":
        threading.Event().wait()
    return _fsync(fd)
os.fsync = _held
from omotion.cli.main import cli
cli()
"""


def _env() -> dict[str, str]:
    env = dict(os.environ)  # the conftest's throwaway home, store and configs included
    src = str(Path(omotion.__file__).resolve().parents[1])
    env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _manifest(out: Path) -> dict:
    try:
        return json.loads((out / "run.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


@pytest.mark.slow
def test_a_run_killed_before_its_files_are_synced_is_run_again(tmp_path):
    from omotion.ingest.rawwrite import write_raw

    rec = simulate("arm-raise", duration_s=10.0, sample_rate_hz=50.0, seed=11)
    raw = write_raw(rec, tmp_path / "s.txt")
    out = tmp_path / "out"
    args = ["run", str(raw), "-o", str(out), "--filter", "paper", "--no-pdf"]
    log = tmp_path / "held.log"
    with log.open("w") as fh:
        p = subprocess.Popen(
            [sys.executable, "-c", _HELD_SYNC, *args], env=_env(), stdout=fh, stderr=subprocess.STDOUT
        )
    try:
        # every output written and renamed (report.html is the last), run.json still "running": the
        # session waits for its syncs
        deadline = time.monotonic() + TIMEOUT_S
        while not (out / "report.html").is_file():
            assert p.poll() is None, log.read_text()
            assert time.monotonic() < deadline, "the held run never wrote report.html"
            time.sleep(0.1)
        time.sleep(0.5)
        assert p.poll() is None, log.read_text()
        assert (out / "session.mcap").is_file() and (out / "fused.mcap").is_file()
        assert _manifest(out).get("status") == "running"
        os.kill(p.pid, signal.SIGKILL)
        assert p.wait(timeout=30) == -signal.SIGKILL
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    mtime = (out / "session.mcap").stat().st_mtime_ns

    # the rerun (the real CLI, syncs as usual) does not trust the unsynced session: it runs it again
    r = subprocess.run(
        [sys.executable, "-c", "from omotion.cli.main import cli; cli()", *args],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "did not finish (run.json says running)" in r.stderr
    m = _manifest(out)
    assert m["status"] == "ok" and set(m["outputs"]) >= {"session.mcap", "fused.mcap", "report.html"}
    assert (out / "session.mcap").stat().st_mtime_ns != mtime  # written again
    # and a third run trusts the synced one: up to date, nothing rewritten
    mtime = (out / "fused.mcap").stat().st_mtime_ns
    r = subprocess.run(
        [sys.executable, "-c", "from omotion.cli.main import cli; cli()", *args],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert (out / "fused.mcap").stat().st_mtime_ns == mtime
