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

``--blocks 65536`` runs :func:`~omotion.fusion.smoother.run_smoother_blocks` instead, each block
dropped as it comes (what ``omotion run``'s fused write does with the smoother, but for the slim
record it gathers); ``--export`` takes ``bench_scale.numpy_export`` (the ``--run-table``
sessions) instead of the simulator; ``--spill-bytes`` sets ``omotion._spill.SPILL_BYTES`` (e.g.
8e6 at 4 h: every store spills, as at 24 h with the default).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

#: a measurement aid run by hand (its own arguments): ``make bench`` (run_all.py) skips it
RUN_ALL = False

_CHILD = r"""
import json, sys, time
from pathlib import Path
import numpy as np
from omotion.fusion.base import FusionInputs
from omotion.fusion import smoother

d = Path(sys.argv[1])
blocks = int(sys.argv[2])  # --blocks: 0 = run_smoother (the whole record), else run_smoother_blocks
if sys.argv[3] != "none":  # --spill-bytes: the smoother's spill threshold for this run
    from omotion import _spill as spill

    spill.SPILL_BYTES = float(sys.argv[3])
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
t0 = time.process_time()
w0 = time.perf_counter()
def nbytes(o):
    arrays = [o.quat, o.euler_deg, o.sigma_deg, o.cov_rad2, o.gyro_bias_rad_s]
    return sum(v.nbytes for v in [*arrays, *o.flags.values(), *o.diagnostics.values()] if v is not None)
if blocks:  # what fuse_to_file does with the smoother: each block written (here: dropped) as it comes
    n_out = out = 0
    for o in smoother.run_smoother_blocks(inp, None, blocks):
        n_out += len(o)
        out = max(out, nbytes(o))
        del o
else:
    o = smoother.run_smoother(inp)
    n_out, out = len(o), nbytes(o)
cpu = time.process_time() - t0
wall = time.perf_counter() - w0
peak = status_mb("VmHWM")
print(json.dumps({"n": n_out, "peak_mb": peak, "base_mb": base, "rss0_mb": rss0, "wall_s": wall,
                  "cpu_s": cpu, "output_mb": out / 2**20}))
"""


def _make(hours: float, work: Path, export: bool = False) -> Path:
    """The prepared inputs of a ``hours`` session saved in ``work``: simulated knee flexion, or with
    ``export`` the run's numpy export (``bench_scale.numpy_export``: a slow swing, what the 24 h
    ``--run-table`` rows run; read as ``omotion run`` reads it, no calibration).
    """
    import numpy as np

    from omotion.fusion.api import prepare_inputs

    d = work / (f"export_{hours:g}h" if export else f"knee_{hours:g}h")
    if (d / "meta.json").exists():
        return d
    d.mkdir(parents=True, exist_ok=True)
    if export:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from bench_scale import numpy_export
        from omotion.ingest import open_recording

        raw = d / "export.txt"
        numpy_export(hours, raw)
        rec = open_recording(raw)
        raw.unlink()
    else:
        from omotion.simulation import simulate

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
        help="omotion._spill.SPILL_BYTES for the run (inf: never spill)",
    )
    ap.add_argument(
        "--blocks",
        type=int,
        default=0,
        help="run_smoother_blocks with blocks of this many samples, each dropped as it comes (what "
        "omotion run's fused write does with the smoother), instead of the whole record",
    )
    ap.add_argument("--export", action="store_true", help="bench_scale's numpy export, not the simulator")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="omotion-smoother-mem-") as tmp:
        work = args.work or Path(tmp)
        print(
            f"{'hours':>5} {'samples':>9} {'peak RSS MB':>12} {'RSS before MB':>14} {'run adds MB':>12}"
            f" {'B/sample':>9} {'output MB':>10} {'wall s':>7} {'CPU s':>7}"
        )
        for h in args.hours:
            d = _make(h, work, args.export)
            spill = "none" if args.spill_bytes is None else str(args.spill_bytes)
            r = subprocess.run(
                [sys.executable, "-c", _CHILD, str(d), str(args.blocks), spill],
                capture_output=True,
                text=True,
                check=False,
            )
            if r.returncode != 0:
                print(r.stderr, file=sys.stderr)
                return 1
            m = json.loads(r.stdout.strip().splitlines()[-1])
            added = m["peak_mb"] - m["rss0_mb"]
            print(
                f"{h:>5g} {m['n']:>9} {m['peak_mb']:>12.0f} {m['rss0_mb']:>14.0f} {added:>12.0f}"
                f" {added * 2**20 / m['n']:>9.0f} {m['output_mb']:>10.0f} {m['wall_s']:>7.1f}"
                f" {m['cpu_s']:>7.1f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
