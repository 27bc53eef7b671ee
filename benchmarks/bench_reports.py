"""Report benchmarks (issue 14 item 4): `omotion report` as a process beside ``pandas.read_csv``; prints
tables, never asserts.

1. ``omotion report`` of simulated 10-minute, 1-hour and 4-hour 100 Hz sessions (knee flexion, fused with
   the default filters of ``omotion run``, a calibration from a figure-8 sweep), as processes including
   their imports: wall time, CPU time (user + system: on a shared machine the steadier number) and peak
   RSS, HTML alone and HTML + PDF; beside a process running ``pandas.read_csv`` of the same session's raw
   export, in the same run. The figure is the ratio report(1 h) / read_csv(1 h) (target ≤ 6×; the
   absolute target is HTML + PDF < 2 s).
2. ``--batch``: batch throughput, N short sessions at --jobs 1 and --jobs 2 (``bench_batch.py`` has the
   full one). ``--run``: ``omotion run`` end to end on a 1-hour raw export.

Sessions are generated in a temporary folder (removed at the end; ``--keep DIR`` keeps them there).
``--quick`` (or ``OMOTION_BENCH_QUICK=1`` in the environment, e.g. for ``run_all``):
10 minutes and 1 hour only, one repeat.

3. ``--compare A.html B.html``: the numbers of two reports of the same fused file (every table cell,
   the summary sentences, the figures' alt texts) compared; prints the differences, exit 1 if any
   (how "numbers must not change" was checked between two versions of the code).

Usage: ``python benchmarks/bench_reports.py [--quick] [--minutes 10,60,240] [--repeat 3] [--batch] [--run]``
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from html.parser import HTMLParser
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / ".bench_cache" / "reports"
#: A process's wall time, CPU time and peak RSS: a fresh wrapper per command, so that the peak RSS is the
#: command's alone (RUSAGE_CHILDREN of a wrapper that ran nothing else).
_WRAPPER = (
    "import json, resource, subprocess, sys, time; t0 = time.perf_counter(); "
    "p = subprocess.run(sys.argv[1:], capture_output=True, text=True); "
    "w = time.perf_counter() - t0; r = resource.getrusage(resource.RUSAGE_CHILDREN); "
    "print(json.dumps({'wall': w, 'cpu': r.ru_utime + r.ru_stime, 'rss_kib': r.ru_maxrss, "
    "'rc': p.returncode, 'err': p.stderr[-2000:]}))"
)


def _raw(motion: str, duration_s: float, seed: int, path: Path, **kw) -> Path:
    from omotion.ingest.rawwrite import write_raw
    from omotion.simulation import save_truth, simulate

    if path.is_file():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = simulate(motion, duration_s=duration_s, sample_rate_hz=100.0, seed=seed, **kw)
    p = write_raw(rec, path, overwrite=True)
    save_truth(rec, p, overwrite=True)
    return p


def _measure(cmd: list[str], env: dict[str, str] | None = None) -> dict:
    res = subprocess.run(
        [sys.executable, "-c", _WRAPPER, *cmd], capture_output=True, text=True, check=True, env=env
    )
    d = json.loads(res.stdout)
    if d["rc"]:
        raise RuntimeError(f"{' '.join(cmd[:3])} … failed (exit {d['rc']}): {d['err'].strip()[-600:]}")
    return d


def _best(cmd: list[str], repeat: int, env: dict[str, str] | None = None) -> dict:
    """The run with the least wall time of ``repeat`` (CPU and RSS of that run)."""
    runs = [_measure(cmd, env) for _ in range(repeat)]
    return min(runs, key=lambda d: d["wall"])


def make_fused(minutes: float, folder: Path, seed: int = 11) -> tuple[Path, Path]:
    """A simulated knee-flexion session of ``minutes`` (raw export with its truth, a figure-8 sweep of
    the same device) run through ``omotion run --no-pdf`` as a user would: session.mcap, fused.mcap
    by reference with the default filters and its fuse-time report data; returns the raw export and
    the fused file.
    """
    from omotion.ingest.rawwrite import write_raw
    from omotion.simulation import save_truth, simulate

    folder.mkdir(parents=True, exist_ok=True)
    raw = folder / f"knee_{minutes:g}min.txt"
    run = folder / f"run_{minutes:g}min"
    fused = run / "fused.mcap"
    if raw.is_file() and fused.is_file():
        return raw, fused
    rec = simulate("knee-flexion", duration_s=60.0 * minutes, sample_rate_hz=100.0, seed=seed)
    write_raw(rec, raw, overwrite=True)
    save_truth(rec, raw, overwrite=True)
    sweep = simulate("figure8", duration_s=60.0, sample_rate_hz=100.0, seed=seed)
    sweep = write_raw(sweep, folder / "sweep.txt", overwrite=True)
    exe = Path(sys.executable).with_name("omotion")
    cmd = [str(exe) if exe.is_file() else "omotion", "-q", "run", str(raw), "--sweep", str(sweep)]
    subprocess.run([*cmd, "-o", str(run), "--no-pdf", "--overwrite"], check=True, capture_output=True)
    return raw, fused


def has_report_data(fused: Path) -> bool:
    """Whether ``fused`` holds fuse-time report data that ``omotion report`` will use."""
    from omotion.mcap import report_cache
    from omotion.mcap.reader import read_fused_header

    head = read_fused_header(fused, data_section_crc=False)
    return report_cache.load(head.meta, head.summary, str(fused))[0] is not None


def bench_report(minutes: list[float], repeat: int, keep: Path | None) -> None:
    exe = Path(sys.executable).with_name("omotion")
    omotion = str(exe) if exe.is_file() else "omotion"
    tmp = Path(tempfile.mkdtemp(prefix="omotion-bench-reports-")) if keep is None else keep
    env = dict(os.environ, LANG="en_US.UTF-8")
    try:
        print(
            f"\n## omotion report as a process (best of {repeat}; load average now "
            f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)"
        )
        print(
            f"{'session':<9}{'fused MB':>9}{'':>3}{'HTML wall':>10}{'cpu':>7}{'RSS MB':>8}"
            f"{'':>3}{'+PDF wall':>10}{'cpu':>7}{'RSS MB':>8}{'':>3}{'read_csv wall':>14}{'cpu':>7}"
            f"{'':>3}{'ratio':>6}{'cpu':>6}{'< 2 s':>7}{'cpu':>5}"
        )
        for m in minutes:
            t0 = time.perf_counter()
            raw, fused = make_fused(m, tmp)
            gen = time.perf_counter() - t0
            html = tmp / f"r{m:g}.html"
            pdf = tmp / f"r{m:g}.pdf"
            rep = [omotion, "-q", "report", str(fused), "-o", str(html), "--overwrite"]
            h = _best(rep, repeat, env)
            hp = _best([*rep, "--pdf", str(pdf)], repeat, env)
            code = f"import pandas; pandas.read_csv({str(raw)!r}, comment='#')"
            csv = _best([sys.executable, "-c", code], repeat, env)
            ratio = hp["wall"] / csv["wall"]
            ratio_cpu = hp["cpu"] / csv["cpu"]
            print(
                f"{m:>5g} min{fused.stat().st_size / 1e6:>9.0f}{'':>3}"
                f"{h['wall']:>9.2f}s{h['cpu']:>6.2f}s{h['rss_kib'] / 1024:>8.0f}{'':>3}"
                f"{hp['wall']:>9.2f}s{hp['cpu']:>6.2f}s{hp['rss_kib'] / 1024:>8.0f}{'':>3}"
                f"{csv['wall']:>13.2f}s{csv['cpu']:>6.2f}s{'':>3}{ratio:>5.1f}x{ratio_cpu:>5.1f}x"
                f"{'met' if hp['wall'] < 2 else 'no':>7}{'met' if hp['cpu'] < 2 else 'no':>5}",
                flush=True,
            )
            print(
                f"  (session generated in {gen:.0f} s; HTML {html.stat().st_size / 1e6:.2f} MB, "
                f"PDF {pdf.stat().st_size / 1e6:.2f} MB; fuse-time report data used: "
                f"{'yes' if has_report_data(fused) else 'no'})",
                flush=True,
            )
        print(
            "ratio = (HTML + PDF) / read_csv, wall and CPU (user + system; the steadier one on a shared "
            "machine), both processes with their imports (target report(1 h) <= 6x read_csv(1 h))"
        )
    finally:
        if keep is None:
            shutil.rmtree(tmp, ignore_errors=True)


def bench_batch(n: int) -> None:
    from omotion.batch import RunOptions, run_study

    study = CACHE / f"study_{n}"
    for i in range(n):
        _raw(
            "arm-raise",
            20.0,
            100 + i,
            study / f"S{i % 5:02d}" / f"s{i:03d}.txt",
            subject=f"S{i % 5:02d}",
            session=f"S{i % 5:02d}-{i:03d}",
            start_time=f"2026-03-{1 + i // 5:02d}T10:00:00+03:00",
        )
    print(f"\n## Batch throughput: {n} sessions of 20 s at 100 Hz (ingest, calibrate, fuse, HTML+PDF report)")
    print(f"{'jobs':<6}{'wall (s)':>10}{'sessions/s':>12}{'ok':>5}{'failed':>8}")
    times = {}
    for jobs in (1, 2):
        out = CACHE / f"study_{n}_out_j{jobs}"
        shutil.rmtree(out, ignore_errors=True)
        t0 = time.perf_counter()
        res = run_study(study, out, jobs=jobs, executor="process", options=RunOptions())
        times[jobs] = time.perf_counter() - t0
        print(f"{jobs:<6}{times[jobs]:>10.1f}{n / times[jobs]:>12.2f}{res.n_ok:>5}{res.n_failed:>8}")
    print(
        f"speed-up jobs 2 / jobs 1: {times[1] / times[2]:.2f}x (machine has {os.cpu_count()} cores; "
        "other load on it counts)"
    )


def bench_run(hours: float) -> None:
    raw = _raw("arm-raise", 3600.0 * hours, 21, CACHE / f"run_{hours:g}h" / "long.txt")
    sweep = _raw("figure8", 60.0, 21, CACHE / f"run_{hours:g}h" / "sweep.txt")
    out = CACHE / f"run_{hours:g}h_out"
    shutil.rmtree(out, ignore_errors=True)
    exe = Path(sys.executable).with_name("omotion")
    cmd = [
        str(exe) if exe.is_file() else "omotion",
        "-q",
        "run",
        str(raw),
        "--sweep",
        str(sweep),
        "-o",
        str(out),
    ]
    # a fresh wrapper process, so that the peak RSS is that of `omotion run` (and its children) alone,
    # not of the batch benchmark's workers
    wrapper = (
        "import json, resource, subprocess, sys, time; t0 = time.perf_counter(); "
        "p = subprocess.run(sys.argv[1:], capture_output=True, text=True); "
        "print(json.dumps({'wall': time.perf_counter() - t0, 'rc': p.returncode, 'out': p.stdout, "
        "'err': p.stderr, 'rss_kib': resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}))"
    )
    res = subprocess.run([sys.executable, "-c", wrapper, *cmd], capture_output=True, text=True, check=True)
    d = json.loads(res.stdout)
    print(
        f"\n## omotion run end to end: {3600 * hours:.0f} s at 100 Hz ({raw.stat().st_size / 1e6:.1f} MB raw)"
    )
    print(f"{'wall (s)':>10}{'peak RSS (MiB)':>16}{'exit':>6}")
    print(f"{d['wall']:>10.1f}{d['rss_kib'] / 1024.0:>16.0f}{d['rc']:>6}")
    print((d["err"].strip()[-800:]) if d["rc"] else d["out"].strip())


class _PageText(HTMLParser):
    """Every table cell (with its table and row), list item and figure alt text of a report page."""

    def __init__(self) -> None:
        super().__init__()
        self.items: list[str] = []
        self._buf: list[str] | None = None
        self._where = ""
        self._table = self._row = 0

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self._table += 1
            self._row = 0
        elif tag == "tr":
            self._row += 1
        elif tag in ("td", "li"):
            self._buf, self._where = [], f"{tag} t{self._table} r{self._row}" if tag == "td" else "li"
        elif tag == "div" and a.get("role") == "img":
            self.items.append(f"alt: {a.get('aria-label')}")

    def handle_endtag(self, tag):
        if tag in ("td", "li") and self._buf is not None:
            self.items.append(f"{self._where}: {' '.join(''.join(self._buf).split())}")
            self._buf = None

    def handle_data(self, data):
        if self._buf is not None:
            self._buf.append(data)


def page_numbers(html: str) -> list[str]:
    """The numbers a report page shows (see :class:`_PageText`), minus the generation time."""
    p = _PageText()
    p.feed(html)
    return [x for x in p.items if not x.startswith("li") or "generated" not in x]


def compare(a: Path, b: Path) -> int:
    na, nb = page_numbers(a.read_text(encoding="utf-8")), page_numbers(b.read_text(encoding="utf-8"))
    diff = [(x, y) for x, y in zip(na, nb, strict=False) if x != y]
    print(f"{a.name}: {len(na)} items, {b.name}: {len(nb)} items, {len(diff)} differ")
    for x, y in diff[:40]:
        print(f"  - {x}\n  + {y}")
    return 1 if diff or len(na) != len(nb) else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10 min and 1 h only, one repeat.")
    ap.add_argument("--minutes", help="Session lengths, comma separated [default: 10,60,240].")
    ap.add_argument("--repeat", type=int, help="Runs per command, best kept [default: 3, quick 1].")
    ap.add_argument("--keep", help="Keep the generated sessions in this folder (reused when present).")
    ap.add_argument("--batch", action="store_true", help="Also the batch throughput benchmark.")
    ap.add_argument("--sessions", type=int, default=50, help="Sessions in the batch benchmark.")
    ap.add_argument("--run", action="store_true", help="Also `omotion run` end to end (1 hour).")
    ap.add_argument("--data", help="(ignored: these benchmarks use simulated sessions)")
    ap.add_argument("--compare", nargs=2, metavar="HTML", help="Compare the numbers of two report pages.")
    a = ap.parse_args(argv)
    if a.compare:
        return compare(Path(a.compare[0]), Path(a.compare[1]))
    quick = a.quick or os.environ.get("OMOTION_BENCH_QUICK", "") not in ("", "0")
    minutes = (
        [float(x) for x in a.minutes.split(",")] if a.minutes else ([10, 60] if quick else [10, 60, 240])
    )
    repeat = a.repeat or (1 if quick else 3)
    print("# omotion report benchmarks")
    bench_report(minutes, repeat, Path(a.keep) if a.keep else None)
    if a.batch:
        CACHE.mkdir(parents=True, exist_ok=True)
        bench_batch(a.sessions)
    if a.run:
        CACHE.mkdir(parents=True, exist_ok=True)
        bench_run(1.0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
