"""Memory of the calibration stage of ``omotion run`` on a long session (issue 15 item 1).

Run: ``python benchmarks/bench_calibration_memory.py RAW [--sweep SWEEP] [--stored CAL] [--json OUT]``.

The session is read as the run reads it (:func:`omotion.runinput.open_for_run`: a raw export
streamed, its arrays spilled above ``omotion._spill.SPILL_BYTES`` and released after the read),
then :func:`omotion.calibration.store.calibrate_with_store` runs on it, in a temporary store, as in
``omotion run``'s pipeline. Printed: VmRSS at the stage's start, its own peak (VmHWM reset through
``/proc/self/clear_refs`` at its start, where the kernel allows it: -1 otherwise), VmRSS after it
(what it holds), its process CPU, and what the recording's arrays still have resident after it
(smaps ``Rss`` of their mappings: the spilled file's pages, or the arrays in memory). ``--json``
writes the calibration record (``calibration.json``'s bytes) to compare two checkouts. A
measurement, never an assertion: the numbers depend on the machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

from run_memory_stages import rss_mb as _status  # VmRSS and VmHWM, MB: one reader

#: a measurement aid run by hand (its own arguments): ``make bench`` (run_all.py) skips it
RUN_ALL = False


def _resident_mb(*arrays: object) -> int:
    """Resident MB (smaps ``Rss``) of the mappings that hold ``arrays``' data: the spilled recording's
    file (an unlinked temporary, nameless in smaps), or the arrays in memory (numpy's large
    allocations are split into several mappings, hence every mapping the data overlaps).
    """
    import numpy as np

    spans = [
        (p, p + a.nbytes)
        for a in arrays
        if isinstance(a, np.ndarray) and a.size and (p := a.__array_interface__["data"][0])
    ]
    total, inside = 0, False
    with open("/proc/self/smaps") as fh:
        for line in fh:
            head = line.split()[0]
            if "-" in head and not head.endswith(":"):
                lo, hi = (int(x, 16) for x in head.split("-"))
                inside = any(lo < y and x < hi for x, y in spans)
            elif inside and head == "Rss:":
                total += int(line.split()[1])
    return total // 1024


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("raw", type=Path, help="the session (a raw export: streamed and spilled as in the run)")
    ap.add_argument("--sweep", type=Path, help="a sweep of the same sensor (--sweep)")
    ap.add_argument("--json", type=Path, help="write the calibration record here")
    ap.add_argument(
        "--stored",
        type=Path,
        help="a calibration.json used as the device's stored calibration (the store's limits off, so "
        "that it is used when the session cannot be calibrated on its own: the home-recording path)",
    )
    args = ap.parse_args(argv)

    from omotion._memory import trim
    from omotion.calibration import calibrate, load_calibration
    from omotion.calibration.params import load_params
    from omotion.calibration.store import calibrate_with_store
    from omotion.calibration.validate import limits_for, validate_calibration
    from omotion.runinput import open_for_run
    from omotion.studyplan import _read_input

    with tempfile.TemporaryDirectory(prefix="omotion-calmem-") as tmp:
        rec, _ = open_for_run(
            args.raw, Path(tmp) / "session.mcap", profile=None, plan=lambda r: None, provenance=lambda p: {}
        )
        sweep = _read_input(args.sweep, None) if args.sweep else None
        stored = params = None
        if args.stored is not None:
            stored = load_calibration(args.stored, require_device=False)
            params = load_params()
            off = dataclasses.replace(
                params.store, max_field_dev_pct=1e9, max_norm_std_pct=1e9, max_dip_dev_deg=1e9
            )
            params = dataclasses.replace(params, store=off)
        trim()  # as the run does between its stages
        start = _status()
        try:
            with open("/proc/self/clear_refs", "w") as fh:
                fh.write("5")
            own = True
        except OSError:
            own = False
        cpu = time.process_time()
        if args.stored is None:
            cal = calibrate_with_store(rec, root=Path(tmp) / "store", sweep=sweep)[0]
        else:
            cal = calibrate(rec, sweep=sweep, stored=stored, stored_info={"id": "bench"}, params=params)
        cpu = time.process_time() - cpu
        end = _status()
        cal = validate_calibration(cal, limits=limits_for(rec))
        print(
            f"{len(rec):,} samples: calibration start {start['VmRSS']} MB, own peak "
            f"{end['VmHWM'] if own else -1} MB, after {end['VmRSS']} MB "
            f"({end['VmRSS'] - start['VmRSS']:+d} held), {cpu:.1f} CPU-s (process), "
            f"the recording's arrays resident {_resident_mb(rec.acc, rec.gyr, rec.mag)} MB; "
            f"verdict {cal.gate.verdict}",
            file=sys.stderr,
        )
        if args.json:
            args.json.write_text(cal.to_json())


if __name__ == "__main__":
    main()
