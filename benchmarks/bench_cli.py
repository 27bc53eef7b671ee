"""CLI start-up: the wall time of ``omotion --help`` and ``omotion CMD --help`` (issue 10: < 0.3 s).

Run as ``python benchmarks/bench_cli.py [--runs 5]``. Each line is the median wall and CPU time of ``--runs``
fresh interpreters (``python -m omotion.cli.main ...``, the ``omotion`` entry point's code), beside a bare
``python -c pass`` and ``python -c "import click"`` (the floor no CLI code can go under), and the
number of modules ``--help`` imports. Numbers are printed, never asserted: machines are shared and noisy.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

SRC = str(Path(__file__).resolve().parents[1] / "src")


def _median_s(argv: list[str], runs: int) -> tuple[float, float]:
    """Median wall time and median CPU time (user + system) of ``runs`` fresh processes, s. On a shared,
    loaded machine the CPU time is the steadier number.
    """
    env = {**os.environ, "PYTHONPATH": SRC}
    wall, cpu = [], []
    for _ in range(runs):
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
        wall.append(time.perf_counter() - t0)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
    return statistics.median(wall), statistics.median(cpu)


def _modules(args: list[str]) -> int:
    code = (
        "import sys; from omotion.cli.main import cli\n"
        "try:\n cli(sys.argv[1:], prog_name='omotion', standalone_mode=False)\n"
        "except SystemExit: pass\nprint(len(sys.modules), file=sys.stderr)"
    )
    p = subprocess.run(
        [sys.executable, "-c", code, *args],
        env={**os.environ, "PYTHONPATH": SRC},
        capture_output=True,
        text=True,
        check=True,
    )
    return int(p.stderr.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--data", help="unused (run_all passes it to every benchmark)")
    args = ap.parse_args(argv)
    py = sys.executable
    rows = [
        ("python -c pass", [py, "-c", "pass"], None),
        ("python -c 'import click'", [py, "-c", "import click"], None),
        ("omotion --help", [py, "-m", "omotion.cli.main", "--help"], ["--help"]),
        ("omotion fuse --help", [py, "-m", "omotion.cli.main", "fuse", "--help"], ["fuse", "--help"]),
        ("omotion ingest --help", [py, "-m", "omotion.cli.main", "ingest", "--help"], ["ingest", "--help"]),
        ("omotion --version", [py, "-m", "omotion.cli.main", "--version"], None),
    ]
    print(
        f"{'command':28s} {'wall s':>7s} {'cpu s':>7s} {'modules':>8s}   (medians of {args.runs} fresh "
        "interpreters; target < 0.3 s for --help)"
    )
    for label, cmd, help_args in rows:
        wall, cpu = _median_s(cmd, args.runs)
        n = _modules(help_args) if help_args else None
        print(f"{label:28s} {wall:7.3f} {cpu:7.3f} {n if n is not None else '-':>8}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
