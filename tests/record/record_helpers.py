"""Fixtures of the recorder tests: an emulator on a thread, an in-process recording, sample checks.

Every wait is bounded: emulator threads are joined with a timeout, recordings stop by --duration or
by the reconnect timeout, subprocesses run under ``timeout=``.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

from omotion.ingest import read_raw
from omotion.mcap import read_session, write_session
from omotion.record.emulator import Emulator, parse_faults
from omotion.record.recorder import Recorder, RecordOptions

ROOT = Path(__file__).resolve().parents[2]
THREAD_TIMEOUT_S = 60.0


@contextlib.contextmanager
def running_emulator(transport: str = "tcp", *, faults: str = "", **kw):
    """An :class:`Emulator` streaming on a thread; yields (emulator, address). Joined on exit."""
    kw.setdefault("motion", "figure8")
    kw.setdefault("duration_s", 10.0)
    kw.setdefault("speed", 20.0)
    kw.setdefault("hold_s", 0.3)
    emu = Emulator(faults=parse_faults(faults), **kw)
    addr = emu.bind_tcp() if transport == "tcp" else emu.open_pty()
    errors: list[BaseException] = []
    emu.stop_event = threading.Event()

    def run() -> None:
        try:
            emu.run(accept_timeout_s=THREAD_TIMEOUT_S, stop=emu.stop_event.is_set)
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            errors.append(exc)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        yield emu, addr
    finally:
        emu.stop_event.set()
        th.join(THREAD_TIMEOUT_S)
        emu.close()
        assert not th.is_alive(), "emulator thread did not finish"
    if errors:
        raise errors[0]


def record(addr: str, out: Path, **opts):
    """Record in this process; returns the summary."""
    opts.setdefault("reconnect_timeout_s", 1.0)
    return Recorder(addr, RecordOptions(out_dir=out, **opts)).run()


def sent_recording(emu: Emulator, tmp: Path, connection: int = 0):
    """What the emulator sent on one connection, read by ``omotion ingest`` and round-tripped through
    MCAP (the MCAP stores mag in tesla: compare MCAP with MCAP).
    """
    p = tmp / f"sent-{connection}.txt"
    p.write_bytes(bytes(emu.sent[connection]))
    return via_mcap(read_raw(p), tmp / f"sent-{connection}.mcap")


def via_mcap(rec, path: Path):
    return read_session(write_session(rec, path, overwrite=True))


def journal_recording(journal: str | Path, tmp: Path, **kw):
    """The journal read by ``omotion ingest`` and written/read as MCAP."""
    return via_mcap(read_raw(journal, **kw), tmp / (Path(journal).name + ".mcap"))


def assert_same_samples(a, b, *, times: bool = True) -> None:
    """Bit for bit: time_ns (unless ``times`` is False), acc, gyr, mag (NaN where NaN)."""
    assert len(a) == len(b), f"{len(a)} != {len(b)} samples"
    if times:
        assert np.array_equal(a.time_ns, b.time_ns)
    assert np.array_equal(a.acc, b.acc)
    assert np.array_equal(a.gyr, b.gyr)
    assert (a.mag is None) == (b.mag is None)
    if a.mag is not None:
        assert np.array_equal(a.mag, b.mag, equal_nan=True)


def cli_env(tmp: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT / "src") + os.pathsep + env.get("PYTHONPATH", "")
    env["HOME"] = str(tmp)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def cli(*args: str) -> list[str]:
    return [sys.executable, "-c", "from omotion.cli.main import cli; cli()", *args]


def run_cli(tmp: Path, *args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    """``omotion ARGS`` as a process in the environment of :func:`cli_env` (text output captured)."""
    return subprocess.run(cli(*args), capture_output=True, text=True, env=cli_env(tmp), timeout=timeout_s)


def emulator_samples(emu: Emulator, tmp: Path):
    """Every sample of the emulator's session as rendered (no faults applied but drift/wrap/restart
    counters), read by ``omotion ingest`` and round-tripped through MCAP; index = sample number.
    """
    p = tmp / "emulator-all.txt"
    p.write_bytes(b"\n".join(emu.headers_sent[0] + emu._lines[: emu._restart_at]) + b"\n")
    return via_mcap(read_raw(p), tmp / "emulator-all.mcap")


def rows(rec, idx):
    """The samples ``idx`` of ``rec`` as a Recording."""
    idx = np.asarray(idx)
    return type(rec)(
        rec.time_ns[idx], rec.acc[idx], rec.gyr[idx], None if rec.mag is None else rec.mag[idx], rec.info
    )
