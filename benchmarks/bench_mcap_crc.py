"""Cost of the chunk CRC check on reading: ``read_session`` of a 1-hour 100 Hz session with and
without it, in one process, alternating (``python benchmarks/bench_mcap_crc.py [--rounds 12]``).

The session is random numbers (the check's cost depends on the decompressed size, 208 MB for one
hour of IMU + magnetometer records, not on the values). Prints the min and median CPU and wall time
of each variant; nothing is asserted (machines are shared and noisy).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from omotion.mcap import read_session, write_session
from omotion.mcap import reader as mcap_reader
from omotion.records import Recording, SessionInfo


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--data", help="unused (run_all passes it to every benchmark)")
    args = ap.parse_args(argv)
    n = int(args.hours * 3600 * 100)
    rng = np.random.default_rng(7)
    t = 1_773_480_125_000_000_000 + np.arange(n, dtype=np.int64) * 10_000_000
    rec = Recording(
        time_ns=t,
        acc=rng.normal(size=(n, 3)),
        gyr=rng.normal(size=(n, 3)),
        mag=rng.normal(size=(n, 3)),
        info=SessionInfo(session="bench"),
    )
    check = mcap_reader.verify_chunk
    times: dict[str, list[tuple[float, float]]] = {"with CRC check": [], "without": []}
    with tempfile.TemporaryDirectory() as d:
        p = write_session(rec, Path(d) / "s.mcap")
        for _ in range(args.rounds):
            for label in times:
                mcap_reader.verify_chunk = check if label == "with CRC check" else (lambda *a, **k: None)
                c0, t0 = time.process_time(), time.perf_counter()
                read_session(p)
                times[label].append((time.process_time() - c0, time.perf_counter() - t0))
        mcap_reader.verify_chunk = check
    for label, v in times.items():
        cpu, wall = [x[0] * 1e3 for x in v], [x[1] * 1e3 for x in v]
        print(
            f"{label:15s} cpu min {min(cpu):6.0f} median {statistics.median(cpu):6.0f} ms   "
            f"wall min {min(wall):6.0f} median {statistics.median(wall):6.0f} ms   ({n} samples)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
