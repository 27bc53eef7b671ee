"""Report and batch benchmarks (issue 6): prints tables, never asserts.

1. Report generation for a 1-hour 100 Hz session: analysis + figures + HTML, and the PDF by each
   engine (target: HTML and PDF together under 2 s).
2. Batch throughput: N short simulated sessions (default 50) at --jobs 1 and --jobs 2 (the ratio).
3. ``omotion run`` end to end on a 1-hour 100 Hz raw export: wall time and peak RSS of the process.

Inputs are simulated once and cached under ``.bench_cache/reports`` (delete it to regenerate).

Usage: ``python benchmarks/bench_reports.py [--sessions 50] [--hours 1] [--skip-batch] [--skip-run]``
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / ".bench_cache" / "reports"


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


def bench_report(hours: float) -> None:
    from omotion.batch import RunOptions
    from omotion.calibration import calibrate
    from omotion.fusion import fuse
    from omotion.reports.html import build_report, render_html
    from omotion.reports.pdf import find_chromium, write_pdf
    from omotion.simulation import simulate

    dur = 3600.0 * hours
    rec = simulate("arm-raise", duration_s=dur, sample_rate_hz=100.0, seed=11)
    sweep = simulate("figure8", seed=11)
    cal = calibrate(rec, sweep=sweep)
    filters = RunOptions().resolved_filters()
    oris = {f: fuse(rec, cal, filter=f) for f in filters}
    out = CACHE / "report_bench"
    out.mkdir(parents=True, exist_ok=True)
    print(
        f"\n## Report generation: {len(rec):,} samples ({dur / 60:.0f} min at 100 Hz), "
        f"filters {', '.join(filters)}"
    )
    print(f"{'step':<34}{'time (s)':>10}")
    rows = []
    t0 = time.perf_counter()
    rep = build_report(rec, oris, cal)
    t1 = time.perf_counter()
    html = render_html(rep)
    t2 = time.perf_counter()
    (out / "report.html").write_text(html, encoding="utf-8")
    rows += [("analysis + figures", t1 - t0), ("HTML (SVG figures inline)", t2 - t1)]
    engines = ["matplotlib"] + (["chromium"] if find_chromium() else [])
    pdf_t = {}
    for eng in engines:
        ta = time.perf_counter()
        write_pdf(rep, out / f"report_{eng}.pdf", engine=eng, overwrite=True, html=html)
        pdf_t[eng] = time.perf_counter() - ta
        rows.append((f"PDF ({eng})", pdf_t[eng]))
    for name, t in rows:
        print(f"{name:<34}{t:>10.2f}")
    for eng in engines:
        total = (t2 - t0) + pdf_t[eng]
        print(
            f"{'HTML + PDF (' + eng + ')':<34}{total:>10.2f}   "
            f"target < 2 s: {'met' if total < 2 else 'NOT met'}"
        )
    print(f"HTML size {len(html) / 1e6:.2f} MB; pages in {out.relative_to(ROOT)}")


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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=50, help="Sessions in the batch benchmark.")
    ap.add_argument("--hours", type=float, default=1.0, help="Length of the long session, hours.")
    ap.add_argument("--skip-report", action="store_true")
    ap.add_argument("--skip-batch", action="store_true")
    ap.add_argument("--skip-run", action="store_true")
    ap.add_argument("--data", help="(ignored: these benchmarks use simulated sessions)")
    a = ap.parse_args(argv)
    CACHE.mkdir(parents=True, exist_ok=True)
    print("# omotion reports and batch benchmarks")
    if not a.skip_report:
        bench_report(a.hours)
    if not a.skip_batch:
        bench_batch(a.sessions)
    if not a.skip_run:
        bench_run(a.hours)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
