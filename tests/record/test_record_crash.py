"""Crash safety, measured: ``kill -9`` at seeded random moments loses at most the last second, and
re-running ``omotion record`` finishes the file (exit 3); Ctrl-C (SIGINT) stops cleanly, nothing lost.
"""

from __future__ import annotations

import random
import signal
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from record_helpers import (
    assert_same_samples,
    cli,
    cli_env,
    journal_recording,
    run_cli,
    running_emulator,
    sent_recording,
)

from omotion.mcap import read_session
from omotion.record.recover import _recover

mcap_recover = _recover()

RATE_HZ = 100.0


def _start_recorder(addr: str, out: Path, tmp: Path) -> subprocess.Popen:
    return subprocess.Popen(
        cli("record", addr, "-o", str(out), "--session", "s", "-q", "--reconnect-timeout", "2"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=cli_env(tmp),
    )


def _wait_for_samples(journal: Path, proc: subprocess.Popen, timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise AssertionError(f"recorder exited early: {proc.returncode} {proc.stderr.read().decode()}")
        if journal.exists() and journal.stat().st_size > 2000:
            return
        time.sleep(0.02)
    raise AssertionError("recorder wrote no journal in time")


def _record_then_signal(
    addr: str, out: Path, tmp: Path, delay_s: float, signum: int, *, wait_s: float = 30.0
) -> tuple[subprocess.Popen, int]:
    """Start ``omotion record``, wait for its first samples, ``delay_s`` later send ``signum`` and wait
    ``wait_s`` for it to end (killed if it has not); the process and the signal's wall time, ns.
    """
    proc = _start_recorder(addr, out, tmp)
    try:
        _wait_for_samples(out / "s.raw.txt", proc)
        time.sleep(delay_s)
        signal_ns = time.time_ns()
        proc.send_signal(signum)
        proc.wait(timeout=wait_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
    return proc, signal_ns


def _sent_before(emu, t_ns: int) -> int:
    return sum(1 for v in emu.truth_ns.values() if v < t_ns)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_kill9_loses_at_most_one_second(tmp_path: Path, seed: int) -> None:
    out = tmp_path / "out"
    delay = random.Random(seed).uniform(0.3, 2.5)
    with running_emulator("tcp", speed=1.0, duration_s=30.0) as (emu, addr):
        proc, kill_ns = _record_then_signal(addr, out, tmp_path, delay, signal.SIGKILL)
        emu.stop_event.set()
        sent = _sent_before(emu, kill_ns)
    assert proc.returncode == -signal.SIGKILL
    partial = out / "s.mcap.partial"
    assert partial.exists() and not (out / "s.mcap").exists()
    # the MCAP alone (its flushed chunks, as `omotion recover` salvages them) lost at most 1 s
    import shutil

    copy = tmp_path / "copy.mcap.partial"
    shutil.copy(partial, copy)
    salvaged = 0
    if copy.stat().st_size > 0:
        rep = mcap_recover(copy, tmp_path / "salvaged.mcap")
        salvaged = int(rep.per_topic.get("/imu/data_raw", 0))
    assert sent - salvaged <= RATE_HZ * 1.0, f"MCAP chunks lost {sent - salvaged} of {sent} samples"
    # running record again finishes the file: exit 3, and it says what was lost
    p = run_cli(tmp_path, "record", "tcp://127.0.0.1:9", "-o", str(out), "-q")
    assert p.returncode == 3, p.stderr
    assert "finished" in p.stderr and "s.mcap" in p.stderr and "lost" in p.stderr and "journal" in p.stderr
    assert not partial.exists()
    got = read_session(out / "s.mcap")
    lost = sent - len(got)
    assert 0 <= lost <= RATE_HZ * 1.0, f"lost {lost} samples of {sent} (kill after {delay:.2f} s)"
    # what is there is exactly what the emulator sent, and the journal holds at least as much
    first = sent_recording(emu, tmp_path)
    n = len(got)
    assert_same_samples(
        got, type(first)(first.time_ns[:n], first.acc[:n], first.gyr[:n], first.mag[:n], first.info)
    )
    journal = journal_recording(out / "s.raw.txt", tmp_path)
    assert len(journal) >= len(got) and np.array_equal(journal.time_ns[:n], got.time_ns)
    assert sent - len(journal) <= RATE_HZ * 0.2  # the journal loses only the block not yet written


def test_recover_command_finishes_the_partial(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with running_emulator("tcp", speed=1.0, duration_s=30.0) as (emu, addr):
        _record_then_signal(addr, out, tmp_path, 1.5, signal.SIGKILL)
    p = run_cli(tmp_path, "recover", str(out / "s.mcap.partial"), "-o", str(out / "s.mcap"))
    assert p.returncode in (0, 3), p.stderr
    assert len(read_session(out / "s.mcap")) >= 50


def test_sigint_stops_cleanly_nothing_lost(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with running_emulator("tcp", speed=1.0, duration_s=30.0) as (emu, addr):
        proc, t_int = _record_then_signal(addr, out, tmp_path, 1.2, signal.SIGINT, wait_s=60.0)
        emu.stop_event.set()
        sent = _sent_before(emu, t_int)
    assert proc.returncode == 0, proc.stderr.read().decode()
    assert (out / "s.mcap").exists() and not (out / "s.mcap.partial").exists()
    got = read_session(out / "s.mcap")
    # every sample received is in the MCAP (a few may still have been on the wire at the signal)
    assert len(got) >= sent - 3
    first = sent_recording(emu, tmp_path)
    n = len(got)
    assert_same_samples(
        got, type(first)(first.time_ns[:n], first.acc[:n], first.gyr[:n], first.mag[:n], first.info)
    )
    assert_same_samples(journal_recording(out / "s.raw.txt", tmp_path), got)
    assert got.qc.rows_kept == n  # the QC record was written at the end


def test_a_signal_stop_reads_the_lines_already_received(tmp_path: Path) -> None:
    """What the system had received when Ctrl-C came is kept: a starved recorder (a busy machine) has
    not read it yet, and it was sent before the user asked to stop. A real loopback TCP connection.
    """
    from omotion.record.recorder import Recorder, RecordOptions
    from omotion.record.sources import Connection, open_source

    server = socket.create_server(("127.0.0.1", 0))
    addr = f"tcp://127.0.0.1:{server.getsockname()[1]}"
    rec = Recorder(addr, RecordOptions(out_dir=tmp_path / "out"))
    conn = Connection(open_source(addr), reconnect_timeout_s=5.0)
    conn.read(0.01)  # opens
    peer, _ = server.accept()
    lines = [b"time_ms,acc_x,acc_y,acc_z,gyr_x,gyr_y,gyr_z"]
    lines += [b"%d,0.01,0.02,0.98,0.1,0.2,0.3" % (10 * i) for i in range(300)]
    peer.sendall(b"\n".join(lines) + b"\n")
    time.sleep(0.3)  # all of it in the recorder's socket buffer, none read
    try:
        got = rec._drain(conn)
        assert [ln.data for ln in got] == lines
        assert rec._drain(conn) == []  # nothing waiting: it returns at once with nothing
    finally:
        peer.close()
        conn.close()
        server.close()
