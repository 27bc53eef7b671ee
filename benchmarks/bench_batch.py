"""Study scaling: ``omotion batch`` of N short simulated sessions at ``--jobs 1``, ``--jobs 2`` and on a
local Dask cluster of 2 workers (issue 15: ``--jobs 2`` on two cores ≥ 1.8× ``--jobs 1``).

Run as ``python benchmarks/bench_batch.py [--sessions 20] [--runs 3] [--duration 10] [--rate 50]
[--filter paper]`` (``--filter default``: the default filters of ``omotion run``). Each mode runs
``--runs`` times as a fresh ``omotion batch`` process (what a user runs) into a fresh output folder, the modes
interleaved so that a change of the machine's load hits them alike; the table gives the median wall
time, sessions per second and the ratio to ``--jobs 1`` (of the medians, and the median of the
per-round ratios, the steadier one on a shared machine) and the CPU time of the whole process tree
(the batch, its forkserver and pool workers, reaped here as a subreaper on Linux). On a loaded machine
the wall ratio says little: with the kernel's autogroup scheduling (``/proc/sys/kernel/sched_autogroup_
enabled``) every process of this terminal session shares one group's CPU share, so two workers get no
more than one (measured at load 7: the sessions got 0.46 cores at ``--jobs 2``, 0.48 at ``--jobs 1``);
the CPU times say what parallel mode costs over serial. The load average is printed before and after.
omotion's bytecode is compiled first (``python -m compileall``), as an installed package has it, unless
``--source-only``.
The default sessions are 10 s at 50 Hz with one filter and no PDF (``--filter paper --no-pdf``): the
per-session fixed costs (imports, numba kernels, report figures) weigh most there, so it is the hard
case for scaling; ``--duration 60 --rate 100 --filter default`` is a realistic one.
Where the wall goes, from each session's start and end in its worker (``batch --json``): ``lead`` from
the batch process's start to the first session's (Python, the CLI, the sessions' headers, the
forkserver's preload), ``tail`` from the last session's end to the exit (the study files), ``idle`` the
workers' idle share between the two. Numbers are printed, never asserted: machines are shared and noisy.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SRC = str(Path(__file__).resolve().parents[1] / "src")

MODES = {
    "jobs 1": ["--jobs", "1"],
    "jobs 2": ["--jobs", "2"],
    "dask local 2": ["--executor", "dask", "--jobs", "2"],
}
#: Modes run only when named in ``--modes``: ``jobs 2 threads`` is ``--jobs 2`` with each session's own
#: threads left on (the MCAP zstd threads, the paper pipeline's worker thread, the smoother's parallel
#: passes; BLAS still one thread), the A/B of ``executors.limit_threads`` on an idle machine: whether a
#: worker's threads fill the other core while that worker waits (fsync) or runs alone (the last session);
#: ``jobs 1 unfrozen`` is ``--jobs 1`` without the freeze after its first session
#: (``executors._freeze_imports``), as before session 10: every full collection of its sessions scans the
#: whole imported pipeline again (the pool's workers start frozen from the forkserver), the A/B of what
#: that freeze does to ``--jobs 1`` and so to the ratio
EXTRA_MODES = {"jobs 2 threads": ["--jobs", "2"], "jobs 1 unfrozen": ["--jobs", "1"]}
_CLI = "from omotion.cli.main import cli; cli()"
#: the same CLI with the study's tasks built with ``one_thread=False`` and the forkserver's environment
#: limited to BLAS and OpenMP (the bench's patch of the batch process; the product has no such switch)
_CLI_THREADS = (
    "import omotion.executors as E\n"
    "E.ONE_THREAD_ENV = {k: v for k, v in E.ONE_THREAD_ENV.items() if k != 'OMOTION_MCAP_THREADS'}\n"
    "_init = E.Task.__init__\n"
    "def _threads(self, *a, **k):\n"
    "    _init(self, *a, **k)\n"
    "    object.__setattr__(self, 'one_thread', False)\n"
    "E.Task.__init__ = _threads\n" + _CLI
)
#: the same CLI with run_serial's freeze after the first session turned off (the bench's patch)
_CLI_UNFROZEN = (
    "import omotion.executors as E\n"
    "def _no_freeze():\n"
    "    E._settle[0] = ''\n"
    "E._freeze_imports = _no_freeze\n" + _CLI
)
#: the CLI code of each extra mode
_EXTRA_CODE = {"jobs 2 threads": _CLI_THREADS, "jobs 1 unfrozen": _CLI_UNFROZEN}


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _make_study(root: Path, n: int, duration_s: float = 10.0, rate_hz: float = 50.0) -> None:
    from omotion.ingest.rawwrite import write_raw
    from omotion.simulation import save_truth, simulate

    for i in range(n):
        subj = f"S{i % 5:02d}"
        rec = simulate(
            "arm-raise",
            duration_s=duration_s,
            sample_rate_hz=rate_hz,
            seed=100 + i,  # one device per session: the calibration store links no two sessions
            subject=subj,
            session=f"{subj}-{i:03d}",
            start_time=f"2026-03-{1 + i % 28:02d}T10:00:00+03:00",
        )
        save_truth(rec, write_raw(rec, root / subj / f"{subj}-{i:03d}.txt"))


def _subreaper() -> bool:
    """Become the reaper of our orphaned descendants (Linux ``PR_SET_CHILD_SUBREAPER``), so that the CPU
    time of the forkserver (and, through it, of the pool workers it reaped) reaches our
    ``RUSAGE_CHILDREN``: the batch process exits without waiting for its forkserver.
    """
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        return ctypes.CDLL(None).prctl(36, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _reap_orphans(timeout_s: float = 60.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            time.sleep(0.05)


def _idle_share(spans: list[tuple[float, float]], jobs: int) -> float:
    """The share of ``jobs`` workers' time between the first start and the last end of ``spans`` (the
    sessions' (start, end), s) in which they ran no session.
    """
    if not spans:
        return float("nan")
    t0, t1 = min(a for a, _ in spans), max(b for _, b in spans)
    busy = sum(b - a for a, b in spans)
    return 1.0 - busy / (jobs * (t1 - t0)) if t1 > t0 else 0.0


def _batch(
    study: Path,
    out: Path,
    args: list[str],
    env: dict[str, str],
    filters: list[str],
    jobs: int,
    code: str = _CLI,
) -> dict[str, float]:
    """One ``omotion batch`` as a process: its wall time, the CPU time of the whole process tree
    (user + system), the sessions' own CPU time (the sum of each session's, from ``--json``), the
    study's serial parts (before the first session, after the last), and where the wall went (the
    lead-in, the tail and the workers' idle share: :func:`_idle_share`), s.
    """
    argv = [sys.executable, "-c", code, "-q", "batch", str(study)]
    argv += ["-o", str(out), *filters, "--no-pdf", "--json", *args]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    m0 = time.monotonic()  # the clock of the sessions' started_s / ended_s
    p = subprocess.run(argv, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    m1 = time.monotonic()
    _reap_orphans()
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise RuntimeError(f"omotion batch {' '.join(args)} exited {p.returncode}: {p.stderr[-2000:]}")
    d = json.loads(p.stdout)
    spans = [(float(x["started_s"]), float(x["ended_s"])) for x in d["sessions"] if x.get("started_s")]
    return {
        "lead": min(a for a, _ in spans) - m0 if spans else float("nan"),
        "tail": m1 - max(b for _, b in spans) if spans else float("nan"),
        "idle": _idle_share(spans, jobs),
        "wall": wall,
        "cpu": r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime,
        "tasks_cpu": float(d["sessions_cpu_s"]),
        "tasks_wall": sum(float(s["elapsed_s"]) for s in d["sessions"]),
        "serial": float(d["setup_s"]) + float(d["report_s"]),
    }


def _jobs(mode: str) -> int:
    args = {**MODES, **EXTRA_MODES}[mode]
    return int(args[args.index("--jobs") + 1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sessions", type=int, default=20)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument(
        "--modes", default=",".join(MODES), help="comma-separated, of: " + ", ".join([*MODES, *EXTRA_MODES])
    )
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per session")
    ap.add_argument("--rate", type=float, default=50.0, help="sample rate, Hz")
    ap.add_argument("--filter", default="paper", help="filter(s), comma-separated; 'default': as omotion run")
    ap.add_argument(
        "--source-only",
        action="store_true",
        help="run omotion from source only, as under PYTHONDONTWRITEBYTECODE=1 (default: its bytecode "
        "compiled first, as an installed package has it)",
    )
    ap.add_argument("--data", help="unused (run_all passes it to every benchmark)")
    args = ap.parse_args(argv)
    filters = [] if args.filter == "default" else [f"--filter={f}" for f in args.filter.split(",") if f]
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    try:
        import distributed  # noqa: F401
    except ImportError:
        modes = [m for m in modes if not m.startswith("dask")]
        print("dask.distributed not installed: the dask mode is skipped")
    with tempfile.TemporaryDirectory(prefix="omotion-bench-batch-") as tmp:
        root = Path(tmp)
        study = root / "study"
        _make_study(study, args.sessions, args.duration, args.rate)
        path = os.environ.get("PYTHONPATH")
        env = {
            **os.environ,
            "PYTHONPATH": SRC + (os.pathsep + path if path else ""),
            "OMOTION_CALIBRATION_STORE": str(root / "store"),  # never the user's store
        }
        if not args.source_only:
            # an installed omotion has its bytecode; a shell with PYTHONDONTWRITEBYTECODE=1 made every
            # batch process compile omotion's sources again (~0.4 CPU-s of the forkserver's preload
            # alone, on the path before any worker starts)
            env.pop("PYTHONDONTWRITEBYTECODE", None)
            subprocess.run([sys.executable, "-m", "compileall", "-q", SRC], env=env, check=True)
        load0 = _load()
        print(
            f"omotion batch of {args.sessions} sessions ({args.duration:g} s at {args.rate:g} Hz, "
            f"--filter {args.filter} --no-pdf, {'source only' if args.source_only else 'bytecode'}), "
            f"{args.runs} rounds, {os.cpu_count()} cores; load average before: {load0}",
            flush=True,
        )
        reaper = _subreaper()
        # untimed: one session first, so that no timed mode compiles the numba kernels (a checkout whose
        # kernel sources changed compiles them into numba's cache: ~1 min) or reads the files cold
        warm = root / "warm"
        first = sorted(study.rglob("*.txt"))[0]
        (warm / "study").mkdir(parents=True)
        for f in first.parent.glob(first.stem + ".*"):  # its truth sidecar too
            os.link(f, warm / "study" / f.name)
        _batch(warm / "study", warm / "out", MODES["jobs 1"], env, filters, 1)
        runs: dict[str, list[dict[str, float]]] = {m: [] for m in modes}
        for r in range(args.runs):
            # the modes in another order each round (rotated), so that no mode always runs first
            for m in modes[r % len(modes) :] + modes[: r % len(modes)]:
                out = root / f"out-{m.replace(' ', '-')}-{r}"
                args_m = {**MODES, **EXTRA_MODES}[m]
                x = _batch(study, out, args_m, env, filters, _jobs(m), _EXTRA_CODE.get(m, _CLI))
                runs[m].append(x)
                row = (
                    f"  round {r + 1} {m:14s} {x['wall']:7.1f} s wall {x['cpu']:7.1f} s CPU "
                    f"{x['tasks_cpu']:7.1f} s in sessions {x['serial']:5.1f} s serial, "
                    f"lead {x['lead']:.1f} s, tail {x['tail']:.1f} s, idle {x['idle']:.0%}  (load {_load()})"
                )
                print(row, flush=True)
        base = [x["wall"] for x in runs["jobs 1"]] if "jobs 1" in runs else None
        head = f"{'mode':14s} {'wall s':>7s} {'best':>6s} {'ratio':>6s} {'best':>6s} {'/round':>7s}"
        tree = "the whole process tree" if reaper else "pool workers missing (no subreaper)"
        print(
            f"{head} {'CPU s':>6s} {'sess.CPU':>8s} {'CPU/wall':>8s} {'occup.':>6s} {'serial':>6s} "
            f"{'lead':>5s} {'tail':>5s} {'idle':>5s}   "
            f"(medians; CPU: {tree})"
        )
        for m in modes:
            walls = [x["wall"] for x in runs[m]]
            w, best = statistics.median(walls), min(walls)
            ratio = statistics.median(base) / w if base else float("nan")
            best_ratio = min(base) / best if base else float("nan")
            per_round = statistics.median(b / x for b, x in zip(base, walls, strict=True)) if base else 0
            cpu = statistics.median(x["cpu"] for x in runs[m])
            tcpu = statistics.median(x["tasks_cpu"] for x in runs[m])
            # how many cores the sessions got on average (their CPU over the study's wall), and how
            # much of the time the workers were busy (the sessions' wall over jobs × the study's wall)
            par = statistics.median(x["tasks_cpu"] / x["wall"] for x in runs[m])
            jobs = _jobs(m)
            occ = statistics.median(x["tasks_wall"] / (jobs * x["wall"]) for x in runs[m])
            ser = statistics.median(x["serial"] for x in runs[m])
            lead, tail, idle = (statistics.median(x[k] for x in runs[m]) for k in ("lead", "tail", "idle"))
            print(
                f"{m:14s} {w:7.1f} {best:6.1f} {ratio:6.2f} {best_ratio:6.2f} {per_round:7.2f} "
                f"{cpu:6.1f} {tcpu:8.1f} {par:8.2f} {occ:6.2f} {ser:6.1f} "
                f"{lead:5.1f} {tail:5.1f} {idle:5.0%}",
                flush=True,
            )
        print(
            "ratio: jobs 1's median wall over the mode's (best: of the best walls; /round: the median of "
            "the rounds' ratios); sess.CPU: the sessions' own CPU; CPU/wall: sess.CPU over the study's "
            "wall (cores the sessions got); occup.: the sessions' wall over jobs x the study's wall; "
            "serial: the study's wall before the first session and after the last; lead: from the batch "
            "process's start to the first session's; tail: from the last session's end to its exit; idle: "
            "the workers' idle share between the first session's start and the last one's end"
        )
        print(f"load average after: {_load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
