"""Scale: ``omotion run`` on long sessions, and ingest beside ``pandas.read_csv`` (issue 15).

Run as ``python benchmarks/bench_scale.py [--hours 1 4] [--long] [--ingest-only]``. For each length it
prints, in one table:

(a) ``omotion run RAW -o OUT --no-pdf`` in a subprocess: wall time, CPU time (user + system, all
    threads, from ``wait4``) and peak RSS (the child's own ``VmHWM``, printed by a wrapper at its exit:
    ``ru_maxrss`` would include the benchmark process it was forked from), and the file sizes: the raw
    export, ``session.mcap`` and ``fused.mcap`` with their ratios to the raw text (targets: session
    ≤ 1.5×, fused ≤ 3×; fused.mcap references session.mcap for the raw topics since issue 15);
(b) ingest in this process: ``read_raw``, ``read_raw`` + ``write_session`` (the whole-recording path)
    and ``ingest_raw`` (what ``omotion ingest`` does: streamed block by block into the writer) beside
    ``pandas.read_csv`` of the same file (target: ingest ≤ 3× read_csv), best wall and CPU time
    (CPU of every thread of this process: the sha256 and the chunk compression run on threads), and
    the CPU of the calling thread alone (the critical path: the wall time when the other threads find
    idle cores);
(c) with ``--ingest-only``: peak RSS of ``omotion ingest`` in a fresh process (its ``VmHWM``, which
    unlike ``ru_maxrss`` does not carry the parent's peak over ``exec``) and the small-file baseline.

(d) with ``--run-table 1 4 24``: ``omotion run`` alone on numpy exports of those lengths (the same
    generator for every length, so that the lengths compare like for like): wall, CPU, peak RSS,
    sizes, and each against the first: the targets of issue 15 item 1 (24 h peak <= 2 GB and
    <= 1.5x the 1 h run's; CPU per hour within 1.1x); with ``--sweep``, every run given a figure-8
    sweep, so that the calibration is applied (the calibrated path). Without ``--ingest-only`` or
    ``--no-day`` (so in ``make bench``), ``--run-table 1 1 24 --sweep`` follows the table of (a).

The 1 h and 4 h sessions are simulated knee-flexion repetitions at 100 Hz (``omotion simulate``, with
its truth sidecar), cached under ``.bench_cache/`` (git-ignored). ``--long`` adds a 24 h export
generated on the fly with numpy (not the simulator, which would take most of an hour) and measures its
ingest alone (``omotion ingest`` in a subprocess: wall, peak RSS) unless ``--run-long`` asks for the
whole ``run``. Numbers are printed, never asserted: machines are shared and noisy (CPU time is the
steadier number).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / ".bench_cache"
MB = 1 << 20


def _omotion(*args: str) -> list[str]:
    return [sys.executable, "-m", "omotion.cli.main", *args]


#: Runs the omotion CLI and prints its own peak RSS (VmHWM, kB) on stderr at exit.
_HWM_WRAPPER = (
    "import atexit, sys\n"
    "def _hwm():\n"
    "    for line in open('/proc/self/status'):\n"
    "        if line.startswith('VmHWM'):\n"
    "            sys.stderr.write('\\nOMOTION_VMHWM_KB ' + line.split()[1] + '\\n')\n"
    "atexit.register(_hwm)\n"
    "from omotion.cli.main import cli\n"
    "cli(sys.argv[1:], prog_name='omotion')\n"
)


def _timed(cmd: list[str], env: dict[str, str] | None = None) -> tuple[float, float, int, str, float]:
    """Run ``cmd``: (wall s, peak RSS MB of the child, exit code, its stderr tail, CPU s). An omotion
    command (``_omotion(...)``) reports its own VmHWM; any other falls back to ``ru_maxrss``.
    """
    if cmd[1:3] == ["-m", "omotion.cli.main"]:
        cmd = [cmd[0], "-c", _HWM_WRAPPER, *cmd[3:]]
    t0 = time.perf_counter()
    p = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env={**_env(), **(env or {})}
    )
    err_all = p.stderr.read().decode(errors="replace") if p.stderr else ""
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    peak = usage.ru_maxrss / 1024.0
    for line in err_all.splitlines():
        if line.startswith("OMOTION_VMHWM_KB "):
            peak = int(line.split()[1]) / 1024.0
    cpu = usage.ru_utime + usage.ru_stime
    return wall, peak, os.waitstatus_to_exitcode(status), err_all[-800:], cpu


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT / "src") + os.pathsep + env.get("PYTHONPATH", "")
    return env


def simulated(hours: float, log) -> Path:
    """The cached simulated export of ``hours`` (100 Hz knee flexion, seed 7) with its truth sidecar."""
    folder = CACHE / f"scale_knee_{hours:g}h"
    raw = folder / "SIM01-knee-flexion.txt"
    if not raw.is_file():
        log(f"simulating {hours:g} h (once; cached in {folder.relative_to(ROOT)}/)")
        shutil.rmtree(folder, ignore_errors=True)
        cmd = _omotion(
            "simulate", "--motion", "knee-flexion", "--duration", str(hours * 3600), "--seed", "7",
            "-o", str(folder),
        )  # fmt: skip
        subprocess.run(cmd, check=True, env=_env(), stdout=subprocess.DEVNULL)
    return raw


def numpy_export(hours: float, path: Path, rate_hz: float = 100.0) -> int:
    """An O-Motion export of ``hours`` written by numpy (a slow swing, 6-decimal fields). Returns rows."""
    import numpy as np

    n = int(hours * 3600 * rate_hz)
    k = 4000
    ph = np.linspace(0, 2 * np.pi, k, endpoint=False)
    vals = np.column_stack(
        [
            0.1 * np.sin(ph), 0.98 + 0.01 * np.cos(ph), 0.05 * np.sin(2 * ph),
            20 * np.sin(ph), -5 * np.cos(ph), 3 * np.sin(3 * ph),
            28 + 2 * np.sin(ph), -40 + np.cos(ph), -42 + 0.5 * np.sin(ph),
        ]
    )  # fmt: skip
    tails = [",".join(f"{v:.6f}" for v in r) for r in vals]
    header = (
        "# omotion_format: 1\n# sample_rate_hz: 100\n# acc_unit: g\n# gyr_unit: dps\n# mag_unit: uT\n"
        "# start_time: 2026-03-14T10:22:05+03:00\n# session: LONG\n"
        "time_ms,acc_x,acc_y,acc_z,gyr_x,gyr_y,gyr_z,mag_x,mag_y,mag_z\n"
    )
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(header)
        period = 1000.0 / rate_hz
        for a in range(0, n, k):
            fh.write("".join(f"{(a + i) * period:.3f},{tails[i]}\n" for i in range(min(k, n - a))))
    return n


def ingest_beside_read_csv(raw: Path, repeat: int) -> dict[str, float]:
    """Best wall and CPU seconds of read_csv, read_raw, read_raw + write_session and the streamed
    ingest_raw on ``raw``, the jobs interleaved (one round of each, ``repeat`` rounds) so that the
    machine's load falls on all of them alike.
    """
    import pandas as pd

    from omotion.ingest.raw import read_raw
    from omotion.ingest.raw_session import ingest_raw
    from omotion.mcap import write_session

    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as d:
        jobs = {
            "read_csv": lambda: pd.read_csv(raw, comment="#"),
            "read_raw": lambda: read_raw(raw),
            "ingest": lambda: write_session(read_raw(raw), Path(d) / "s.mcap", overwrite=True),
            "stream": lambda: ingest_raw(raw, Path(d) / "t.mcap", overwrite=True, truth=False),
        }
        for _ in range(repeat):
            for label, fn in jobs.items():
                c0, m0, t0 = time.process_time(), time.thread_time(), time.perf_counter()
                fn()
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                out[f"{label}_s"] = min(out.get(f"{label}_s", float("inf")), wall)
                out[f"{label}_cpu"] = min(out.get(f"{label}_cpu", float("inf")), cpu)
                # the calling thread alone: the critical path when the other threads (sha256, chunk
                # compression) find an idle core, i.e. the wall time of an idle 2-core machine
                main = time.thread_time() - m0
                out[f"{label}_main_cpu"] = min(out.get(f"{label}_main_cpu", float("inf")), main)
    return out


_PEAK_PROBE = r"""
import json, sys, time
from click.testing import CliRunner
from omotion.cli.main import cli
t0 = time.perf_counter()
res = CliRunner().invoke(cli, ["ingest", sys.argv[1], "-o", sys.argv[2], "--overwrite"])
with open("/proc/self/status") as fh:
    peak = next(int(x.split()[1]) for x in fh if x.startswith("VmHWM:")) / 1024
print(json.dumps({"exit": res.exit_code, "peak_mb": peak, "wall": time.perf_counter() - t0}))
"""


def ingest_peak(raw: Path, out: Path) -> dict:
    """``omotion ingest raw -o out`` in a fresh process: exit code, peak RSS (VmHWM, MB), wall s. The
    export is read through a link of another name, so that a simulator's truth sidecar is not found:
    a device export has none (with one, ingest reads the file whole to match the truth's times).
    """
    import json

    link = CACHE / f"notruth_{raw.parent.name}_{raw.name}"
    link.unlink(missing_ok=True)
    link.symlink_to(raw.resolve())
    r = subprocess.run(
        [sys.executable, "-c", _PEAK_PROBE, str(link), str(out)], capture_output=True, text=True, env=_env()
    )
    return json.loads(r.stdout.strip().splitlines()[-1]) if r.returncode == 0 else {"exit": r.returncode}


def _size(p: Path, raw_mb: float) -> str:
    mb = p.stat().st_size / MB
    return f"{mb:.1f} ({mb / raw_mb:.2f}×)"


def sweep_export(cache: Path) -> Path:
    """A figure-8 sweep for the numpy exports (``omotion simulate --motion figure8 --seed 1``, cached in
    ``cache``) without its ``# serial`` line: the exports name no device, and a sweep of another
    device is refused. With it the run's calibration is fitted and applied (the calibrated path:
    the calibrated copies of the recording), as a user's session with a sweep.
    """
    path = cache / "scale_fig8.txt"
    if not path.is_file():
        with tempfile.TemporaryDirectory() as d:
            cmd = _omotion("simulate", "--motion", "figure8", "--seed", "1", "-o", d)
            subprocess.run(cmd, check=True, env=_env(), stdout=subprocess.DEVNULL)
            (raw,) = Path(d).glob("*.txt")
            lines = raw.read_text(encoding="utf-8").splitlines(keepends=True)
            tmp = path.with_suffix(".part")
            tmp.write_text("".join(x for x in lines if not x.startswith("# serial:")), encoding="utf-8")
            tmp.rename(path)
    return path


def run_table(hours: list[float], cache: Path, sweep: bool = False) -> None:
    """``omotion run RAW -o OUT --no-pdf`` on numpy exports of ``hours`` (cached in ``cache``), one
    subprocess each: wall, CPU (user + system of the child, every thread), peak RSS (the child's
    VmHWM), file sizes, and the long runs against the first (shortest) one: peak ratio (target
    <= 1.5x the 1 h run's at 24 h, and <= 2 GB) and CPU per hour ratio (target <= 1.1). With
    ``sweep``, every run is given :func:`sweep_export` (``--sweep``): the calibrated path. Each run
    has a calibration store of its own in a temporary folder (nothing filed under the user's home,
    no run reusing another's calibration).
    """
    cache.mkdir(parents=True, exist_ok=True)
    extra = ["--sweep", str(sweep_export(cache))] if sweep else []
    print(f"omotion run on numpy exports{' with a figure-8 sweep (calibrated)' if sweep else ''}")
    head = (
        f"{'session':>8s} {'samples':>10s} {'raw MB':>7s} {'wall s':>7s} {'CPU s':>7s} {'CPU s/h':>8s} "
        f"{'peak MB':>8s} {'peak/1st':>8s} {'CPU/h/1st':>9s} {'session.mcap':>15s} {'fused.mcap':>15s}"
    )
    print(head)
    print("-" * len(head))
    first: tuple[float, float] | None = None
    rows: list[tuple[float, float, float]] = []  # (hours, peak MB, CPU s per hour)
    for h in hours:
        raw = cache / f"scale_numpy_{h:g}h.txt"
        if not raw.is_file():
            print(f"writing a {h:g} h export with numpy (once; in {cache})", file=sys.stderr, flush=True)
            tmp = raw.with_suffix(".part")
            numpy_export(h, tmp)
            tmp.rename(raw)
        out = cache / f"scale_run_{h:g}h"
        shutil.rmtree(out, ignore_errors=True)
        with tempfile.TemporaryDirectory() as store:
            cmd = _omotion("run", str(raw), *extra, "-o", str(out), "--no-pdf")
            wall, peak, rc, err, cpu = _timed(cmd, {"OMOTION_CALIBRATION_STORE": store})
        raw_mb = raw.stat().st_size / MB
        if rc:
            print(f"{h:g} h: omotion run failed ({rc}): {err}", flush=True)
            continue
        per_h = cpu / h
        if first is None:
            first = (peak, per_h)
        samples = int(round(h * 3600 * 100))
        print(
            f"{f'{h:g} h':>8s} {samples:10d} {raw_mb:7.1f} {wall:7.1f} {cpu:7.1f} {per_h:8.1f} {peak:8.0f} "
            f"{peak / first[0]:7.2f}x {per_h / first[1]:8.2f}x {_size(out / 'session.mcap', raw_mb):>15s} "
            f"{_size(out / 'fused.mcap', raw_mb):>15s}",
            flush=True,
        )
        rows.append((h, peak, per_h))
        shutil.rmtree(out, ignore_errors=True)
    if len(rows) > 1:
        print(run_verdict(rows), flush=True)


def run_verdict(rows: list[tuple[float, float, float]]) -> str:
    """The targets of issue 15 item 1 on the longest row of ``rows`` ((hours, peak MB, CPU s per
    hour)) against the last of the shortest (``--run-table 1 1 24``: the second 1 h run, kernels
    compiled by the first): peak <= 2 GB and <= 1.5x the reference's, CPU per hour <= 1.1x.
    """
    shortest = min(r[0] for r in rows)
    h0, peak0, cpu0 = [r for r in rows if r[0] == shortest][-1]
    h, peak, cpu = max(rows, key=lambda r: r[0])

    def met(ok: bool) -> str:
        return "met" if ok else "NOT met"

    return (
        f"=> {h:g} h: peak {peak:.0f} MB (<= 2048 MB: {met(peak <= 2048)}; {peak / peak0:.2f}x the "
        f"{h0:g} h run's, <= 1.5x: {met(peak <= 1.5 * peak0)}); CPU per hour {cpu / cpu0:.2f}x the "
        f"{h0:g} h run's (<= 1.1x: {met(cpu <= 1.1 * cpu0)})"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hours", type=float, nargs="+", default=[1.0, 4.0])
    ap.add_argument("--long", action="store_true", help="add a 24 h export (ingest alone unless --run-long)")
    ap.add_argument("--run-long", action="store_true", help="with --long: the whole omotion run on it")
    ap.add_argument("--ingest-only", action="store_true", help="skip omotion run (ingest columns only)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--data", help="ignored (run_all.py passes it to every benchmark)")
    ap.add_argument(
        "--run-table",
        type=float,
        nargs="+",
        metavar="HOURS",
        help="only omotion run on numpy exports of these lengths (e.g. 1 4 24): wall, CPU, peak RSS, "
        "sizes, and each against the first",
    )
    ap.add_argument(
        "--sweep", action="store_true", help="with --run-table: every run with a figure-8 sweep (calibrated)"
    )
    ap.add_argument(
        "--no-day",
        action="store_true",
        help="skip the table that follows by default: --run-table 1 1 24 --sweep (a 24 h run, ~4 CPU-min)",
    )
    ap.add_argument("--cache", type=Path, default=CACHE, help="folder of the generated exports")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT / "src"))
    if args.run_table:
        run_table(args.run_table, args.cache, sweep=args.sweep)
        return 0
    CACHE.mkdir(exist_ok=True)

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    cases = [(f"{h:g} h", simulated(h, log), not args.ingest_only) for h in args.hours]
    if args.ingest_only:
        small = CACHE / "scale_small.txt"
        if not small.is_file():
            numpy_export(0.01, small)
        base = ingest_peak(small, CACHE / "scale_out_small")
        print(f"omotion ingest peak RSS baseline (a 36 s export): {base.get('peak_mb', float('nan')):.0f} MB")
    if args.long:
        raw = CACHE / "scale_numpy_24h.txt"
        if not raw.is_file():
            log("writing a 24 h export with numpy (once; cached)")
            numpy_export(24.0, raw)
        cases.append(("24 h", raw, args.run_long and not args.ingest_only))

    head = (
        f"{'session':>8s} {'raw MB':>7s} {'what':>7s} {'wall s':>7s} {'peak MB':>8s} {'session.mcap':>13s} "
        f"{'fused.mcap':>12s} | {'read_csv s':>10s} {'read_raw s':>10s} {'ingest s':>9s} {'ingest/csv':>10s}"
    )
    print(head)
    print("-" * len(head))
    for label, raw, whole_run in cases:
        raw_mb = raw.stat().st_size / MB
        out = CACHE / f"scale_out_{label.replace(' ', '')}"
        shutil.rmtree(out, ignore_errors=True)
        if whole_run:
            wall, peak, rc, err, cpu = _timed(_omotion("run", str(raw), "-o", str(out), "--no-pdf"))
            what = "run"
        else:
            wall, peak, rc, err, cpu = _timed(_omotion("ingest", str(raw), "-o", str(out)))
            what = "ingest"
        if rc:
            print(f"{label}: omotion {what} failed ({rc}): {err}")
            continue
        sess = next(iter(out.glob("*.mcap")), None) if what == "ingest" else out / "session.mcap"
        fused = out / "fused.mcap"
        s_txt = _size(sess, raw_mb) if sess is not None and sess.is_file() else "-"
        f_txt = _size(fused, raw_mb) if fused.is_file() else "-"
        if label == "24 h":  # the whole-recording path would hold ~1.4 GB here: the stream alone
            pk = ingest_peak(raw, out)
            wall, peak = pk.get("wall", float("nan")), pk.get("peak_mb", float("nan"))
            print(
                f"{label:>8s} {raw_mb:7.1f} omotion ingest (streamed): wall {wall:.1f} s, "
                f"peak RSS {peak:.0f} MB, session.mcap {s_txt}",
                flush=True,
            )
            continue
        t = ingest_beside_read_csv(raw, args.repeat)
        if what == "ingest":  # the peak of omotion ingest alone, VmHWM of a fresh process
            pk = ingest_peak(raw, out)
            peak = pk.get("peak_mb", float("nan"))
        print(
            f"{label:>8s} {raw_mb:7.1f} {what:>7s} {wall:7.1f} {peak:8.0f} {s_txt:>13s} {f_txt:>12s} | "
            f"{t['read_csv_s']:10.2f} {t['read_raw_s']:10.2f} {t['ingest_s']:9.2f} "
            f"{t['ingest_s'] / t['read_csv_s']:9.2f}×",
            flush=True,
        )
        print(f"{'':>8s} omotion {what}: CPU {cpu:.1f} s (all threads), wall {wall:.1f} s, {peak:.0f} MB")
        print(
            f"{'':>8s} CPU s: read_csv {t['read_csv_cpu']:.2f}, read_raw {t['read_raw_cpu']:.2f} "
            f"({t['read_raw_cpu'] / t['read_csv_cpu']:.2f}×), ingest {t['ingest_cpu']:.2f} "
            f"({t['ingest_cpu'] / t['read_csv_cpu']:.2f}×), streamed {t['stream_cpu']:.2f} "
            f"({t['stream_cpu'] / t['read_csv_cpu']:.2f}×), streamed main thread "
            f"{t['stream_main_cpu']:.2f} ({t['stream_main_cpu'] / t['read_csv_cpu']:.2f}×); "
            f"wall streamed {t['stream_s']:.2f} s ({t['stream_s'] / t['read_csv_s']:.2f}× read_csv)",
            flush=True,
        )
        print(ingest_verdict(t), flush=True)
    if not (args.ingest_only or args.no_day):
        # issue 15 item 1's targets, like for like: a day against an hour of the same generator,
        # calibrated with a sweep (a user's session); the first 1 h run compiles the kernels
        print()
        run_table([1.0, 1.0, 24.0], args.cache, sweep=True)
    return 0


def ingest_verdict(t: dict[str, float]) -> str:
    """The line that decides issue 15 item 3: the wall time of what ``omotion ingest`` does with a text
    export (the streamed ``ingest_raw``) against ``pandas.read_csv`` of the same file, best of each in
    the same run.
    """
    ratio = t["stream_s"] / t["read_csv_s"]
    verdict = "met" if ratio <= 3.0 else "NOT met"
    return (
        f"{'':>8s} => omotion ingest (streamed) wall {t['stream_s']:.2f} s = {ratio:.2f}× read_csv wall "
        f"{t['read_csv_s']:.2f} s (same run, best of each): target ≤ 3× {verdict}"
    )


if __name__ == "__main__":
    sys.exit(main())
