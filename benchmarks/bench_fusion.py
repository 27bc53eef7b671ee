"""Fusion benchmarks: the paper's Table I, BROAD and speed, printed as tables (never assertions).

Run: ``python benchmarks/bench_fusion.py [--data ../shared/data] [--samples 1000000] [--filters a,b]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    from omotion.cli.bench import format_broad, format_speed, format_table1
    from omotion.fusion import bench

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
