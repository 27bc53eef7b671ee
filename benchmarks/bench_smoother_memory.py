"""Peak memory of the smoother on long simulated 100 Hz sessions (issue 15 item 1), printed as a table.

Run: ``python benchmarks/bench_smoother_memory.py [--hours 1 4] [--work DIR]``.

Each session (knee flexion, 100 Hz, magnetometer at the same rate) is simulated once and its prepared
:class:`~omotion.fusion.base.FusionInputs` saved as ``.npy`` files in ``--work`` (a temp dir by
default); then a fresh subprocess loads them, runs :func:`~omotion.fusion.smoother.run_smoother` and
reports its peak RSS (``VmHWM`` of ``/proc/self/status``; ``ru_maxrss`` would include the parent's
peak, it survives ``exec``), the RSS just before the run (inputs, interpreter, numpy, numba and the
kernels loaded on a short warm-up slice), what the run adds to it, the size of the returned arrays
and the wall time. Run it twice after a source change: the first run also compiles the kernels. Only a
table, never an assertion: the numbers depend on the machine.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

_CHILD = r"""
import json, sys, time
from pathlib import Path
import numpy as np
from omotion.fusion.base import FusionInputs
from omotion.fusion import smoother

d = Path(sys.argv[1])
if len(sys.argv) > 2:  # --spill-bytes: the smoother's per-epoch spill threshold for this run
    from omotion.fusion.smoother import passes

    passes.SPILL_BYTES = float(sys.argv[2])
meta = json.loads((d / "meta.json").read_text())
arr = {k: np.load(d / f"{k}.npy") for k in ("time_ns", "acc", "gyr", "mag", "dt_s")}
inp = FusionInputs(sample_rate_hz=meta["sample_rate_hz"], **arr)
# warm the numba cache on a short slice so that compilation is not in the measured part
smoother.run_smoother(FusionInputs(sample_rate_hz=meta["sample_rate_hz"],
                      **{k: np.array(v[:3000]) for k, v in arr.items()}))
def status_mb(key):  # VmHWM: this process's peak RSS (unlike ru_maxrss, not inherited from the parent)
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no {key} in /proc/self/status")


base = status_mb("VmHWM")
rss0 = status_mb("VmRSS")
t0 = time.perf_counter()
o = smoother.run_smoother(inp)
wall = time.perf_counter() - t0
peak = status_mb("VmHWM")
out_mb = sum(v.nbytes for v in (o.quat, o.euler_deg, o.sigma_deg, o.cov_rad2, o.gyro_bias_rad_s)) / 2**20
out_mb += sum(v.nbytes for v in [*o.flags.values(), *o.diagnostics.values()]) / 2**20
print(json.dumps({"n": len(o), "peak_mb": peak, "base_mb": base, "rss0_mb": rss0, "wall_s": wall,
                  "output_mb": out_mb}))
"""


def _make(hours: float, work: Path) -> Path:
    import numpy as np

    from omotion.fusion.api import prepare_inputs
    from omotion.simulation import simulate

    d = work / f"knee_{hours:g}h"
    if (d / "meta.json").exists():
        return d
    d.mkdir(parents=True, exist_ok=True)
    rec = simulate("knee-flexion", duration_s=hours * 3600.0, sample_rate_hz=100.0, seed=1)
    inp = prepare_inputs(rec)
    for k in ("time_ns", "acc", "gyr", "mag", "dt_s"):
        np.save(d / f"{k}.npy", np.asarray(getattr(inp, k)))
    (d / "meta.json").write_text(json.dumps({"sample_rate_hz": inp.sample_rate_hz}))
    return d


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--hours", type=float, nargs="+", default=[1.0, 4.0])
    ap.add_argument("--work", type=Path, default=None, help="where the simulated inputs are kept")
    ap.add_argument(
        "--spill-bytes",
        type=float,
        default=None,
        help="smoother.passes.SPILL_BYTES for the run (inf: never spill)",
    )
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="omotion-smoother-mem-") as tmp:
        work = args.work or Path(tmp)
        print(
            f"{'hours':>5} {'samples':>9} {'peak RSS MB':>12} {'RSS before MB':>14} {'run adds MB':>12}"
            f" {'output MB':>10} {'wall s':>7}"
        )
        for h in args.hours:
            d = _make(h, work)
            extra = [] if args.spill_bytes is None else [str(args.spill_bytes)]
            r = subprocess.run(
                [sys.executable, "-c", _CHILD, str(d), *extra], capture_output=True, text=True, check=False
            )
            if r.returncode != 0:
                print(r.stderr, file=sys.stderr)
                return 1
            m = json.loads(r.stdout.strip().splitlines()[-1])
            print(
                f"{h:>5g} {m['n']:>9} {m['peak_mb']:>12.0f} {m['rss0_mb']:>14.0f}"
                f" {m['peak_mb'] - m['rss0_mb']:>12.0f} {m['output_mb']:>10.0f} {m['wall_s']:>7.1f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
