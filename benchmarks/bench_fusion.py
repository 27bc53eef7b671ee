"""Fusion benchmarks: the paper's Table I, BROAD and speed, printed as tables (never assertions).

Run: ``python benchmarks/bench_fusion.py [--data ../shared/data] [--samples 1000000] [--filters a,b]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _table1_end_to_end(bench, filters, seeds: int) -> None:
    """The Table I protocol through the whole pipeline (typical sensor, every error left in)."""
    print(
        "Table I end to end: typical simulated sensor with every error left in (accelerometer bias, "
        "scale, cross-axis), calibrated by omotion from the protocol session and a figure-8 sweep of "
        "the same device; yaw error (deg) at each held pitch, one row per filter and device"
    )
    rows_out = []
    for seed in range(seeds):
        cal, rows = bench.table1_end_to_end(filters, seed=seed)
        levels = sorted({r.pitch_deg for r in rows})
        for f in filters:
            err = {r.pitch_deg: r.yaw_error_deg for r in rows if r.filter == f}
            rows_out.append((seed, f, [err[v] for v in levels]))
    print(f"{'device':>6} {'filter':<10}" + "".join(f"{v:>8.0f}°" for v in levels))
    for seed, f, errs in rows_out:
        print(f"{seed:>6} {f:<10}" + "".join(f"{e:>+9.2f}" for e in errs))
    print()


def main(argv: list[str] | None = None) -> int:
    from omotion import evaluation as bench
    from omotion.cli.bench import format_broad, format_speed, format_table1

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument(
        "--data", type=Path, default=Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
    )
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--filters", default=None)
    ap.add_argument("--skip", default="", help="comma-separated tables to skip: table1,broad,speed")
    a = ap.parse_args(argv)
    names = [f for f in a.filters.split(",") if f] if a.filters else None
    skip = set(a.skip.split(","))
    if "table1" not in skip:
        print(format_table1(*bench.table1(names)), end="\n\n")
        _table1_end_to_end(bench, ("smoother", "paper", "madgwick", "vqf"), seeds=3)
    if "broad" not in skip:
        folder = a.data / "broad"
        if folder.is_dir():
            print(format_broad(bench.broad(folder, names)), end="\n\n")
        else:
            print(f"BROAD not found at {folder}: table skipped\n")
    if "speed" not in skip:
        print(format_speed(bench.speed(names, samples=a.samples)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
