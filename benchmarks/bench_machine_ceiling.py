"""The machine's own two-process ceiling (issue 15 item 4).

How much slower is one CPU-bound process when a second one runs beside it, with no file written and
nothing shared but the machine?

Run as ``python benchmarks/bench_machine_ceiling.py [--rounds 3] [--work session,python]``. Each round
runs, for each workload, two identical fresh processes one after the other ("alone") and then two at
the same time ("together"); every process times only its measured part (after its imports and one
warm-up), and reports that part's wall, its CPU (``time.process_time``) and the time it spent ready
but not running (``/proc/self/schedstat``'s run delay, the other processes' CPU share). The table
gives, per workload, the median over rounds of:

* ``f wall``: a process's wall together over its wall alone. On an idle two-core machine this is the
  ``f`` of ``docs/decisions.md`` ("Two jobs at 1.8×"): two jobs cannot scale better than ``2 / f``.
* ``f cpu``: its CPU seconds together over alone: the same work's CPU inflated by the other process
  (shared caches, memory bandwidth, the hypervisor's frequency): not sensitive to other load that
  only queues the process, so the number to read on a shared machine.
* ``f on-cpu``: (wall − run delay) together over alone: the time on a core, a check of ``f cpu``.

Workloads (one process each, one thread: ``OMP/OPENBLAS/MKL/NUMBA_NUM_THREADS=1``):

* ``session``: a session's compute in memory: one simulated 60 s, 100 Hz recording, then
  ``calibrate`` + ``fuse`` with the default filters (numpy and numba kernels) ``--repeat`` times.
* ``python``: a pure-Python loop (integer arithmetic and a dict), no numpy.

Numbers are printed, never asserted: machines are shared and noisy.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

#: a measurement aid run by hand (its own arguments): ``make bench`` (run_all.py) skips it
RUN_ALL = False

SRC = str(Path(__file__).resolve().parents[1] / "src")
ONE_THREAD = {
    k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")
}


def _schedstat() -> tuple[float, float]:
    """(time on a core, time ready but waiting), s, of this process's main thread."""
    try:
        run_ns, wait_ns, _ = Path("/proc/self/schedstat").read_text().split()
    except (OSError, ValueError):
        return float("nan"), float("nan")
    return int(run_ns) / 1e9, int(wait_ns) / 1e9


def _session_work(repeat: int):
    from omotion.calibration.core import calibrate
    from omotion.errors import CalibrationError
    from omotion.fusion.api import default_filter, fuse
    from omotion.simulation import simulate

    rec = simulate("arm-raise", duration_s=60.0, sample_rate_hz=100.0, seed=7)
    filters = [default_filter(), "paper"] if default_filter() != "paper" else ["paper"]

    def once() -> None:
        try:  # as a batch session: a recording the magnetometer fit refuses is fused uncalibrated
            cal = calibrate(rec)
        except CalibrationError:
            cal = None
        fuse(rec, cal, filter=filters)

    once()  # warm-up: imports done, numba kernels loaded from their cache
    return lambda: [once() for _ in range(repeat)]


def _python_work(repeat: int):
    def once() -> int:
        d: dict[int, int] = {}
        acc = 0
        for i in range(1_500_000):
            acc = (acc * 31 + i) % 1_000_003
            d[i & 4095] = acc
        return acc + len(d)

    once()
    return lambda: [once() for _ in range(repeat)]


def _child(work: str, repeat: int) -> None:
    run = (_session_work if work == "session" else _python_work)(repeat)
    # both processes of a "together" pair begin their measured part at the same moment: when told
    print("ready", flush=True)
    sys.stdin.readline()
    r0, w0 = _schedstat()
    c0, t0 = time.process_time(), time.perf_counter()
    run()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    r1, w1 = _schedstat()
    print(json.dumps({"wall": wall, "cpu": cpu, "oncpu": r1 - r0, "delay": w1 - w0}))


def _spawn(work: str, repeat: int) -> subprocess.Popen:
    env = {**os.environ, **ONE_THREAD, "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", "")}
    cmd = [sys.executable, __file__, "--child", work, "--repeat", str(repeat)]
    return subprocess.Popen(cmd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def _run(procs: list[subprocess.Popen]) -> list[dict[str, float]]:
    """Wait until every process is ready (imports and warm-up done), start them at once, collect."""
    for p in procs:
        if p.stdout.readline().strip() != "ready":
            raise SystemExit("child failed before its measured part")
    for p in procs:
        p.stdin.write("go\n")
        p.stdin.flush()
    out = []
    for p in procs:
        text, _ = p.communicate()
        if p.returncode != 0:
            raise SystemExit(f"child failed with exit code {p.returncode}")
        out.append(json.loads(text.strip().splitlines()[-1]))
    return out


def _round(work: str, repeat: int) -> tuple[list[dict], list[dict]]:
    alone = _run([_spawn(work, repeat)]) + _run([_spawn(work, repeat)])
    together = _run([_spawn(work, repeat), _spawn(work, repeat)])
    return alone, together


def _mean(xs: list[dict[str, float]], key: str) -> float:
    return statistics.mean(x[key] for x in xs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--work", default="session,python", help="comma-separated: session, python")
    ap.add_argument(
        "--repeat",
        type=int,
        default=0,
        help="measured repetitions (default: 40 session, 5 python: ~3 CPU-s each)",
    )
    ap.add_argument("--child", default="", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        _child(a.child, a.repeat)
        return
    print(f"load before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    rows = []
    for work in a.work.split(","):
        repeat = a.repeat or (40 if work == "session" else 5)
        ratios: dict[str, list[float]] = {"wall": [], "cpu": [], "oncpu": []}
        for r in range(a.rounds):
            alone, together = _round(work, repeat)
            for k in ratios:
                ratios[k].append(_mean(together, k) / _mean(alone, k))
            fmt = "  ".join(
                f"{name} wall {_mean(xs, 'wall'):6.2f} s cpu {_mean(xs, 'cpu'):6.2f} s "
                f"delay {_mean(xs, 'delay'):5.2f} s"
                for name, xs in (("alone", alone), ("together", together))
            )
            print(f"{work:8s} round {r + 1}: {fmt}  (load {os.getloadavg()[0]:.2f})", flush=True)
        rows.append((work, {k: statistics.median(v) for k, v in ratios.items()}, ratios))
    print(f"load after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"\n{'workload':10s} {'f wall':>8s} {'f cpu':>8s} {'f on-cpu':>9s}   (median; per round: cpu)")
    for work, med, ratios in rows:
        per = ", ".join(f"{x:.3f}" for x in ratios["cpu"])
        print(f"{work:10s} {med['wall']:8.3f} {med['cpu']:8.3f} {med['oncpu']:9.3f}   ({per})")


if __name__ == "__main__":
    main()
