"""Where ``omotion run``'s memory goes: the run in this process, VmRSS and VmHWM (MB) printed on stderr
around each stage (read, session write, calibration, each filter, each fused write, the report data:
each filter's part and its record, the report): RSS before and after, the stage's own peak (VmHWM
reset at its start through ``/proc/self/clear_refs``, where the kernel allows it; a stage inside
another resets its peak, so the outer one's own peak is then the larger of what it prints and its
inner stages') and the peak of the run so far.

``PYTHONPATH=src python benchmarks/run_memory_stages.py RAW -o OUT --no-pdf`` (the arguments of
``omotion run``). A measurement aid (it wraps library functions to print around them), not a test;
a stage missing from the code measured (an older checkout) is skipped.
"""

from __future__ import annotations

import functools
import sys
import time
from typing import Any

T0 = time.perf_counter()


def rss_mb() -> dict[str, int]:
    """VmRSS and VmHWM of this process, MB."""
    out = {}
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(("VmRSS", "VmHWM")):
                key, value = line.split(":")
                out[key] = int(value.split()[0]) // 1024
    return out


#: The run's peak so far (VmHWM is reset at each stage's start to measure the stage's own).
PEAK = [0]


def reset_peak() -> bool:
    """Reset this process's VmHWM to its VmRSS (``clear_refs`` 5); False where not allowed."""
    PEAK[0] = max(PEAK[0], rss_mb()["VmHWM"])
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def wrap(owner: Any, name: str) -> None:
    """Print RSS before/after every call of ``owner.name`` (when it exists) and its own peak."""
    f = getattr(owner, name, None)
    if f is None:
        return

    @functools.wraps(f)
    def logged(*args: Any, **kwargs: Any) -> Any:
        own = reset_peak()
        before = rss_mb()
        try:
            return f(*args, **kwargs)
        finally:
            after = rss_mb()
            PEAK[0] = max(PEAK[0], after["VmHWM"])
            print(
                f"{time.perf_counter() - T0:7.1f} s {name:24s} RSS {before['VmRSS']:6d} -> "
                f"{after['VmRSS']:6d} MB, own peak {after['VmHWM'] if own else -1:6d} MB, "
                f"peak so far {PEAK[0]:6d} MB",
                file=sys.stderr,
                flush=True,
            )

    setattr(owner, name, logged)


def main() -> None:
    import omotion.batch as batch
    import omotion.calibration.core as cal_core
    import omotion.calibration.store as store
    import omotion.fusion as fusion
    import omotion.fusion.api as api
    import omotion.ingest.raw_session as raw_session
    import omotion.mcap as mcap
    import omotion.mcap.report_cache as report_cache
    import omotion.mcap.session as session
    import omotion.reports.html as html
    import omotion.runinput as runinput
    from omotion.cli.main import cli

    wrap(batch, "_read_input")
    wrap(runinput, "open_for_run")  # the streamed read (ingest_raw, then read_session)
    wrap(raw_session, "ingest_raw")
    wrap(mcap, "read_session")
    wrap(session.SessionWriter, "add_orientation_blocks")
    wrap(mcap, "write_session")
    wrap(store, "calibrate_with_store")
    wrap(cal_core, "detect_rest")  # the calibration's rest detector
    wrap(fusion, "fuse")  # the code before fuse_to_file
    wrap(api, "run_filter")
    wrap(api, "fuse_to_file")
    wrap(session.SessionWriter, "add_orientation")
    wrap(report_cache, "build")  # the report data at fuse time (all filters at once: older code)
    data = getattr(report_cache, "ReportData", None)  # the report data one filter at a time
    if data is not None:
        wrap(data, "add")  # each filter's part, right after its write
        wrap(data, "record")  # the parts put together and encoded
    wrap(report_cache, "session_report")  # the run's report (from that data)
    wrap(html, "build_report")
    wrap(html, "render_html")
    try:
        cli(["run", *sys.argv[1:]], prog_name="omotion", standalone_mode=False)
    finally:
        PEAK[0] = max(PEAK[0], rss_mb()["VmHWM"])
        print(f"end: {rss_mb()}, peak of the run {PEAK[0]} MB", file=sys.stderr)


if __name__ == "__main__":
    main()
