"""Peak memory of ``omotion run`` on a long session, measured in subprocesses (issue 15 item 1).

Two synthetic raw exports at 100 Hz (a sensor turning slowly about the vertical, with noise, written
by ``write_raw``), a short one (2 min) and a longer one (60 min), each run by ``omotion run --no-pdf``
(default three filters) in a fresh process that reports its own peak RSS (``VmHWM``). What the
longer session adds per sample is the number that grows with a day-long recording: it must stay
under :data:`BOUND_B_PER_SAMPLE` (the growth is printed). Measured (load 8-12, 2 cores): 2 → 60 min
628 B a sample before the smoother's output stage in blocks and the run's report from the fuse-time
data (session 7), 555-558 B after; 535 B with the report data built per filter (session 8: the
reference filters' records not held, the main one's in float32 where the file's values are; at 60
min the run's peak is in the smoother's stage, so little of that shows here). The longer session is
60 min, not 20 as before: between 2 and 20 min the fixed costs (imports, numba kernels, ~250 MB)
dominate and both codes gave ~790-800 B a sample (968 B once in a fresh-clone CI run beside another
worker, where a bound of 900 failed), so no per-sample change of this size showed. The bound leaves
≥ 25 % over 535 B × the CI run's 1.21 inflation (535 × 1.21 × 1.25 = 810); holding the paper
filter's whole result again (~420 B a sample, estimated) exceeds it.
Not a timing test.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from omotion.conventions import quat_conj, quat_from_euler, quat_rotate
from omotion.ingest.rawwrite import RawVariant, write_raw
from omotion.records import Recording, SessionInfo

#: What ``omotion run`` may add per sample of a longer session, bytes.
BOUND_B_PER_SAMPLE = 810

_CHILD = r"""
import json, sys
from click.testing import CliRunner
from omotion.cli.main import cli
res = CliRunner().invoke(cli, ["run", sys.argv[1], "-o", sys.argv[2], "--no-pdf"])
with open("/proc/self/status") as fh:
    peak = next(int(x.split()[1]) for x in fh if x.startswith("VmHWM:")) / 1024
print(json.dumps({"exit": res.exit_code, "peak_mb": peak, "out": res.output[-500:]}))
"""


def _export(path: Path, minutes: float) -> int:
    n, fs = int(minutes * 60 * 100), 100.0
    rng = np.random.default_rng(7)
    t = np.arange(n) / fs
    yaw = 0.8 * np.sin(2 * np.pi * t / 40.0)
    pitch = 0.3 * np.sin(2 * np.pi * t / 7.0)
    q = quat_from_euler(np.zeros(n), pitch, yaw)
    acc = quat_rotate(quat_conj(q), np.array([0.0, 0.0, 9.81])) + 0.02 * rng.standard_normal((n, 3))
    mag = quat_rotate(quat_conj(q), np.array([0.0, 20.0, -40.0])) + 0.3 * rng.standard_normal((n, 3))
    gyr = np.zeros((n, 3))
    gyr[:, 1] = np.gradient(pitch, t)
    gyr[:, 2] = np.gradient(yaw, t)
    gyr += 0.002 * rng.standard_normal((n, 3))
    start = 1773472925 * 10**9
    info = SessionInfo(
        session=path.stem, nominal_rate_hz=fs, start_time="2026-03-14T10:22:05+03:00", start_time_ns=start
    )
    rec = Recording(time_ns=start + (t * 1e9).round().astype(np.int64), acc=acc, gyr=gyr, mag=mag, info=info)
    write_raw(rec, path, RawVariant())
    return n


def _peak(raw: Path, out: Path) -> float:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")}
    r = subprocess.run(
        [sys.executable, "-c", _CHILD, str(raw), str(out)],
        capture_output=True,
        text=True,
        env=env,
        timeout=1800,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["exit"] == 0, got["out"]
    return float(got["peak_mb"])


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="needs /proc (VmHWM)")
def test_long_session_run_peak_memory(tmp_path: Path) -> None:
    n_short = _export(tmp_path / "SHORT.txt", 2.0)
    n_long = _export(tmp_path / "LONG.txt", 60.0)
    short = _peak(tmp_path / "SHORT.txt", tmp_path / "out_short")
    long = _peak(tmp_path / "LONG.txt", tmp_path / "out_long")
    per_sample = (long - short) * 2**20 / (n_long - n_short)
    print(f"omotion run peak RSS: 2 min {short:.0f} MB, 60 min {long:.0f} MB: {per_sample:.0f} B a sample")
    assert per_sample <= BOUND_B_PER_SAMPLE, (
        f"omotion run adds {per_sample:.0f} B of peak RSS per sample of a longer session "
        f"(2 min: {short:.0f} MB, 60 min: {long:.0f} MB); expected at most {BOUND_B_PER_SAMPLE} B: "
        "something holds per-sample arrays it did not before "
        "(python benchmarks/run_memory_stages.py RAW -o OUT --no-pdf shows where)"
    )
