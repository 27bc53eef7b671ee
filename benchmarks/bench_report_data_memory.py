"""The report data's memory per filter (``ReportData.add``, issue 15 item 1), on the records of a real run.

Run: ``python benchmarks/bench_report_data_memory.py save RAW --save DIR [omotion run options]`` once:
``omotion run RAW -o DIR/run --no-pdf`` with a hook that writes what each ``ReportData.add`` is
given (the recording's arrays and each filter's record as gathered, ``.npy``, and the rest pickled)
into ``DIR``; then ``python benchmarks/bench_report_data_memory.py measure --save DIR [--trace]``
(as often as wanted, with any code): a fresh process copies them into spilled stores
(:class:`omotion._spill._Store`, as the run holds them at 24 h), feeds them through
``ReportData.add`` filter by filter and ``record``, and prints for each step the RSS before, its own
peak (VmHWM reset through ``/proc/self/clear_refs``) and process CPU, and the record's sha256 (the
same bytes before and after a change that keeps the numbers). ``--trace``: a thread reads VmRSS
every 5 ms with the main thread's stack and prints the highest lines by where they were. A
measurement aid, not a test: ~25 s a day's records instead of a 2-minute run.
"""

from __future__ import annotations

import argparse
import dataclasses
import pickle
import sys
import threading
import time
import traceback
from pathlib import Path

#: a measurement aid run by hand (its own arguments): ``make bench`` (run_all.py) skips it
RUN_ALL = False
BLOCK = 1 << 16


def status_mb() -> dict[str, int]:
    """VmRSS, VmHWM, RssAnon and RssFile of this process, MB."""
    out = {}
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(("VmRSS", "VmHWM", "RssAnon", "RssFile")):
                key, value = line.split(":")
                out[key] = int(value.split()[0]) // 1024
    return out


def _save_array(path: Path, a) -> None:  # noqa: ANN001 - any array
    import numpy as np

    out = np.lib.format.open_memmap(path, mode="w+", dtype=a.dtype, shape=a.shape)
    for lo in range(0, len(a), BLOCK):
        out[lo : lo + BLOCK] = a[lo : lo + BLOCK]
    out.flush()
    del out


def save(raw: str, folder: Path, extra: list[str]) -> None:
    """``omotion run`` of ``raw`` with every ``ReportData.add``'s input written into ``folder``."""
    import numpy as np

    import omotion.mcap.report_cache as rc
    from omotion.cli.main import cli

    folder.mkdir(parents=True, exist_ok=True)
    add, count = rc.ReportData.add, [0]

    def saving(self, name, o):  # noqa: ANN001, ANN202
        i = count[0]
        count[0] += 1
        if i == 0:
            rec = self.recording
            for k in ("time_ns", "acc", "gyr", "mag"):
                if getattr(rec, k) is not None:
                    _save_array(folder / f"rec_{k}.npy", getattr(rec, k))
            for k, v in (rec.extra or {}).items():
                _save_array(folder / f"rec_extra_{k}.npy", v)
            empty = np.zeros((0, 3))
            meta = dataclasses.replace(rec, time_ns=np.zeros(0, np.int64), acc=empty, gyr=empty,
                                       mag=None if rec.mag is None else empty, extra={})  # fmt: skip
            with open(folder / "rec.pkl", "wb") as fh:
                pickle.dump({"rec": meta, "extra": list(rec.extra or {}), "cal": self.calibration}, fh)
        parts = [k for k in ("quat", "euler_deg", "sigma_deg") if getattr(o, k) is not None]
        for k in parts:
            _save_array(folder / f"o{i}_{k}.npy", getattr(o, k))
        for k, v in o.flags.items():
            _save_array(folder / f"o{i}_flag_{k}.npy", v)
        same = o.time_ns is self.recording.time_ns
        if not same:
            _save_array(folder / f"o{i}_time_ns.npy", o.time_ns)
        meta = dataclasses.replace(o, time_ns=None, quat=None, euler_deg=None, sigma_deg=None, flags={})
        with open(folder / f"o{i}.pkl", "wb") as fh:
            pickle.dump({"name": name, "o": meta, "parts": parts, "flags": list(o.flags), "same_t": same}, fh)
        print(f"saved filter {i} {name}", file=sys.stderr, flush=True)
        return add(self, name, o)

    rc.ReportData.add = saving
    cli(["run", raw, "-o", str(folder / "run"), "--no-pdf", "--overwrite", *extra],
        prog_name="omotion", standalone_mode=False)  # fmt: skip


def measure(folder: Path, trace: bool) -> None:
    """The saved inputs through ``ReportData.add`` and ``record``, each step's memory printed."""
    import numpy as np

    import omotion.mcap.report_cache as rc
    from omotion import _spill
    from omotion._memory import trim

    def spilled(path: Path) -> np.ndarray:
        src = np.load(path, mmap_mode="r")
        store = _spill._Store({"a": (src.shape, src.dtype)})
        a = store.arrays["a"]
        for lo in range(0, len(src), BLOCK):
            a[lo : lo + BLOCK] = src[lo : lo + BLOCK]
            store.release(lo, lo + BLOCK)
        return _spill.rest(a)

    with open(folder / "rec.pkl", "rb") as fh:
        m = pickle.load(fh)
    kw = {k: spilled(folder / f"rec_{k}.npy") for k in ("time_ns", "acc", "gyr", "mag")
          if (folder / f"rec_{k}.npy").exists()}  # fmt: skip
    rec = dataclasses.replace(
        m["rec"], extra={k: spilled(folder / f"rec_extra_{k}.npy") for k in m["extra"]}, **kw
    )

    def orientation(i: int):  # noqa: ANN202
        with open(folder / f"o{i}.pkl", "rb") as fh:
            d = pickle.load(fh)
        arrays = {k: spilled(folder / f"o{i}_{k}.npy") for k in d["parts"]}
        arrays["time_ns"] = rec.time_ns if d["same_t"] else spilled(folder / f"o{i}_time_ns.npy")
        flags = {k: spilled(folder / f"o{i}_flag_{k}.npy") for k in d["flags"]}
        return d["name"], dataclasses.replace(d["o"], flags=flags, **arrays)

    where: dict[str, int] = {}
    stop, main = threading.Event(), threading.get_ident()

    def sampler() -> None:
        while not stop.wait(0.005):
            frame = sys._current_frames().get(main)
            if frame is None:
                continue
            rss = status_mb()["VmRSS"]
            key = " < ".join(f"{f.name}:{f.lineno}" for f in traceback.extract_stack(frame)[-1:-5:-1])
            where[key] = max(where.get(key, 0), rss)

    def step(label: str, f) -> object:  # noqa: ANN001
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        before, cpu = status_mb(), time.process_time()
        helper = threading.Thread(target=sampler, daemon=True) if trace else None
        if helper is not None:
            stop.clear()
            helper.start()
        out = f()
        if helper is not None:
            stop.set()
            helper.join()
        after = status_mb()
        rss, peak = f"{before['VmRSS']:5d} -> {after['VmRSS']:5d} MB", after["VmHWM"]
        cpu = time.process_time() - cpu
        print(f"{label:20s} RSS {rss}, own peak {peak:5d} MB (+{peak - before['VmRSS']}), cpu {cpu:5.1f} s")
        for key, rss in sorted(where.items(), key=lambda kv: -kv[1])[:6]:
            print(f"    {rss - before['VmRSS']:+5d} MB  {key}")
        where.clear()
        return out

    trim()
    data = rc.ReportData(rec, m["cal"])
    for i in range(len(list(folder.glob("o*.pkl")))):
        name, o = orientation(i)
        trim()
        step(f"add {name}", lambda o=o, name=name: data.add(name, o))
        del o
    rec_out = step("record", lambda: data.record(source={"sha256": "-", "samples": len(rec)}))
    print("record sha256", rec_out["sha256"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["save", "measure"])
    ap.add_argument("raw", nargs="?", help="save: the raw export to run")
    ap.add_argument("--save", required=True, type=Path, help="the folder of the saved inputs")
    ap.add_argument("--trace", action="store_true", help="measure: where the peaks are (5 ms sampling)")
    args, extra = ap.parse_known_args()
    if args.what == "save":
        if not args.raw:
            ap.error("save needs RAW")
        save(args.raw, args.save, extra)
    else:
        measure(args.save, args.trace)


if __name__ == "__main__":
    main()
