"""Run every omotion benchmark in one go and print their tables (``make bench``).

Each ``benchmarks/bench_*.py`` exposes ``main(argv=None)``. Numbers are printed, never asserted: the
machines are shared and noisy, so read ratios and medians. ``--only NAME`` runs one (e.g. ``fusion``).
A module with ``RUN_ALL = False`` is a measurement aid run by hand (``bench_calibration_memory``,
``bench_smoother_memory``, ``bench_machine_ceiling``: their own arguments, no ``--data``): skipped here.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ORDER = ["cli", "ingest", "calibration", "fusion", "broad_path", "sigma", "reports", "record", "mcap_crc"]
ORDER += ["anatomy"]
ORDER += ["batch"]  # a line of its own: merges beside other benchmarks added to ORDER
ORDER += ["scale"]


def _load(name: str):
    path = HERE / f"bench_{name}.py"
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument(
        "--data",
        default=str(HERE.parent.parent / "shared" / "data"),
        help="folder holding broad/ and tyrex_magcal/ (default ../shared/data)",
    )
    ap.add_argument("--only", action="append", help="run only these benchmarks (repeatable)")
    args = ap.parse_args(argv)
    names = [n for n in ORDER if (HERE / f"bench_{n}.py").is_file()]
    names += sorted(p.stem[6:] for p in HERE.glob("bench_*.py") if p.stem[6:] not in names)
    if args.only:
        names = [n for n in names if n in args.only]
    else:  # measurement aids run by hand (their own required arguments) say RUN_ALL = False
        names = [n for n in names if getattr(_load(n), "RUN_ALL", True)]
    failed = []
    for name in names:
        print(f"\n{'=' * 100}\n== benchmark: {name}\n{'=' * 100}", flush=True)
        t0 = time.perf_counter()
        try:
            rc = _load(name).main(["--data", args.data])
        except (Exception, SystemExit) as exc:  # a broken benchmark must not hide the others' tables
            print(f"benchmark {name} failed: {type(exc).__name__}: {exc}", flush=True)
            rc = 1
        print(f"-- {name}: {time.perf_counter() - t0:.1f} s", flush=True)
        if rc:
            failed.append(name)
    if failed:
        print("failed benchmarks: " + ", ".join(failed))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
