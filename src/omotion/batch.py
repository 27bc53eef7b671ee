"""The per-session pipeline driver and the study runner.

:func:`run_session` runs every stage for one recording (ingest → calibrate → fuse → report) and writes
every artifact in one folder::

    session.mcap  calibration.json  fused.mcap  report.html  report.pdf  run.json

``run.json`` is the run's manifest: the key (sha256 of the input file, the sweep, the configs' hashes,
the options and the omotion version), the status, the metrics of the study table, and the sha256 of
every output written. A rerun with the same key skips the session when every output is still the one
recorded; a missing, truncated or edited output makes it run again (the log says which).

Runs cannot mix: a run holds its folder's lock (:func:`omotion._io.folder_lock`) from the first look
at the folder to the last write, and a second run into it is refused with the holder's pid (or waits,
``wait``). Before writing, a run removes what the previous run of the folder wrote (as listed in its
``run.json``, never anything else) and the temporary files of killed omotion processes, so the folder
never holds the outputs of two runs. ``run.json`` says ``running`` until the run is done (``failed`` or
``interrupted`` when it stopped on an error or Ctrl-C); a run of the same inputs after one that did not
finish simply runs again, a run of other inputs needs ``overwrite`` as over any finished run.

:func:`run_study` applies :func:`run_session` to every session of a study folder (raw exports or
session MCAPs) on a local process pool (:class:`concurrent.futures.ProcessPoolExecutor`) or a
``dask.distributed`` cluster (a :class:`~dask.distributed.LocalCluster` when no scheduler address is
given), then writes ``study.csv`` (one row per session × metric, provenance as ``#`` lines) and
``study.html`` and ``study.pdf`` (:mod:`omotion.reports.study`). A failing session is recorded, never
raised, and does not stop the others.

How the sessions are sent to workers (the tasks, the process pool and Dask, retries after a worker
died) is :mod:`omotion.executors`; which files are sessions and in what order they run (one device's
sessions in start order) is :mod:`omotion.studyplan`; the study table is :mod:`omotion.studytable`.
This module keeps one session's driver (key, manifest, lock, stages) and the study runner, which share
the manifest and result records.

Length (~1,040 lines, kept whole for now): the driver and the runner share the private manifest,
lock and result records; the next split is the session driver (``run_session`` and its stages,
``_pipeline``) into its own module, with the records it shares public. Not done in the sessions that
grew it past 1,000 (the run's stages were being changed by the memory work at the same time).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import os
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import __version__
from ._io import LOCK_NAME, deferred_sync, folder_lock, read_json, refuse_input_overwrite, remove_stale_temps
from .config import config_hashes, file_sha256, json_sha256
from .errors import BatchError, CalibrationError, OmotionError, OutputExistsError
from .segmentrun import SEGMENT_OUTPUTS, SegmentStep, plan_segment, segment_manifest
from .studyplan import (  # the study's inputs and their order (public from here too)
    RAW_SUFFIXES,
    SESSION_SUFFIXES,
    SessionOrder,
    _input_bytes,
    _read_input,
    discover_sessions,
    order_sessions,
    same_recordings,
    session_identity,
)
from .studytable import study_csv_text, write_study_csv

log = logging.getLogger(__name__)

MANIFEST = "run.json"
#: (+ ``segment_<segment>.csv`` of a run with a location: :mod:`omotion.segmentrun`)
ARTIFACTS = ("session.mcap", "calibration.json", "fused.mcap", "report.html", "report.pdf") + SEGMENT_OUTPUTS
EXECUTORS = ("process", "dask")
#: The paper's method, always shown beside the main filter when that is another one.
PAPER_FILTER = "paper"
#: The reference filter shown beside ours by default: the first of these that is registered.
REFERENCE_FILTERS = ("madgwick", "vqf", "imufusion", "mahony", "complementary", "ecompass")


@dataclass(frozen=True)
class RunOptions:
    """Options of one pipeline run.

    Attributes
    ----------
    filters : tuple of str
        Filters to run; the first is the main one (the report's ±2σ plots), the others are shown
        beside it. A reference filter that fails is noted in the report; the main one failing fails
        the session. Empty (the default): the default filter (``smoother``), the paper's method
        (``paper``; its old name ``omotion`` is accepted with a warning) and the first registered
        reference filter of :data:`REFERENCE_FILTERS`.
    sweep : str, optional
        A magnetometer sweep recording (any format ``omotion ingest`` reads) to fit the calibration from.
    method : str
        Calibration method (``auto`` | ``minmax`` | ``sphere`` | ``ellipsoid``).
    profile : str, optional
        Device profile for the raw reader.
    pdf : bool
        Also write ``report.pdf``.
    pdf_engine : str
        ``auto`` | ``chromium`` | ``matplotlib`` (see :mod:`omotion.reports.pdf`).
    overwrite : bool
        Replace existing outputs of a changed session (unchanged ones are skipped regardless).
    command : str
        The command line, for provenance.
    wait : bool
        When another process holds the output folder's lock, wait for it (default: refuse at once).
    lang : {"en", "tr"}
        Language of the session reports and of ``study.html`` / ``study.pdf`` (:mod:`omotion.reports.i18n`).
    paper : {"a4", "letter"}
        Paper of the PDFs (session reports and ``study.pdf``).
    location : str, optional
        The sensor's segment (``--location``; default: the session's stored one): its calibration
        from the session's first seconds, ``segment_<segment>.csv``, ``/segment/<segment>/angles`` in
        ``fused.mcap`` and the segment first in the report (:mod:`omotion.segmentrun`).
    standalone : bool
        Write a self-contained ``fused.mcap`` (default: it references ``session.mcap`` for the raw topics).
    full_state : bool
        Write every filter's ``/state`` topic in ``fused.mcap`` (default: the main filter's only).
    store : str, optional
        The device calibration store folder (default: :func:`omotion.calibration.store.store_root`).
        A study resolves it once in the batch process, so that every worker uses the same store.
        Not part of the rerun key: which stored calibration a session used is (``run.json`` ``store``).
    """

    filters: tuple[str, ...] = ()
    sweep: str | None = None
    method: str = "auto"
    profile: str | None = None
    pdf: bool = True
    pdf_engine: str = "auto"
    overwrite: bool = False
    command: str = ""
    wait: bool = False
    lang: str = "en"
    paper: str = "a4"
    location: str | None = None
    standalone: bool = False
    full_state: bool = False
    store: str | None = None

    def __post_init__(self) -> None:
        from .reports.i18n import LANGS
        from .reports.pdf import PAPERS

        if self.lang not in LANGS:
            raise BatchError("invalid lang option", expected=" | ".join(LANGS), found=repr(self.lang))
        if self.paper not in PAPERS:
            raise BatchError("invalid paper option", expected=" | ".join(PAPERS), found=repr(self.paper))
        if not all(isinstance(f, str) and f for f in self.filters):
            raise BatchError(
                "invalid filters option", expected="one or more filter names", found=repr(self.filters)
            )
        if self.pdf_engine not in ("auto", "chromium", "matplotlib"):
            raise BatchError(
                "invalid pdf_engine option",
                expected="auto | chromium | matplotlib",
                found=repr(self.pdf_engine),
            )

    def resolved_filters(self) -> tuple[str, ...]:
        """The filters run: as given, or the default main filter and reference."""
        from .fusion.api import default_filter
        from .fusion.base import canonical_names, registry

        if self.filters:
            return tuple(canonical_names(self.filters))

        reg = registry()
        main = default_filter()
        paper = (PAPER_FILTER,) if PAPER_FILTER in reg and PAPER_FILTER != main else ()
        ref = next((f for f in REFERENCE_FILTERS if f in reg), None)
        return (main,) + paper + ((ref,) if ref else ())

    def key_dict(self) -> dict[str, Any]:
        """What of the options changes the outputs (part of the rerun key)."""
        return {
            "filters": list(self.resolved_filters()),
            "method": self.method,
            "profile": self.profile,
            "pdf": self.pdf,
            "pdf_engine": self.pdf_engine,
            "lang": self.lang,
            "paper": self.paper,
            **({"location": self.location} if self.location else {}),
            # the fused file's layout, in the key only when not the default (keys of older runs unchanged)
            **({"standalone": True} if self.standalone else {}),
            **({"full_state": True} if self.full_state else {}),
        }


@dataclass(frozen=True)
class SessionResult:
    """Outcome of one session (picklable: plain values only).

    ``status``: ``"ok"`` or ``"failed"``; ``skipped``: the outputs were up to date; ``metrics``:
    (metric, value, unit) rows of the study table (value a float or a string).
    """

    input_name: str
    out_dir: str
    status: str
    skipped: bool = False
    error: str = ""
    subject: str = ""
    session: str = ""
    activity: str = ""
    start_time: str = ""
    verdict: str = ""
    metrics: tuple[tuple[str, Any, str], ...] = ()
    notes: tuple[str, ...] = ()
    pdf_engine: str = ""
    elapsed_s: float = 0.0
    cpu_s: float = 0.0
    #: when the worker started and ended the task (``time.monotonic()``, one clock for every process
    #: of the machine on Linux and macOS) and its pid: where a parallel study's wall went (0 when not run)
    started_s: float = 0.0
    ended_s: float = 0.0
    worker_pid: int = 0

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def metric(self, name: str) -> Any:
        for m, v, _ in self.metrics:
            if m == name:
                return v
        raise KeyError(name)

    @property
    def report_html(self) -> Path:
        return Path(self.out_dir) / "report.html"


@dataclass(frozen=True)
class StudyResult:
    """Outcome of a study run: every session's result, and the study files written (``study_pdf``:
    None when the run wrote no PDFs).
    """

    sessions: tuple[SessionResult, ...]
    study_csv: Path
    study_html: Path
    executor: str
    jobs: int
    elapsed_s: float = 0.0
    study_pdf: Path | None = None
    #: wall time before the first session was handed out (discovery, the sessions' serials and start
    #: times, the executor's start) and after the last one finished (the study files): the study's
    #: serial parts, which no number of workers shortens
    setup_s: float = 0.0
    report_s: float = 0.0
    #: when the study started (``time.monotonic()``, the clock of :attr:`SessionResult.started_s`)
    started_s: float = 0.0

    @property
    def cpu_s(self) -> float:
        """CPU time of the sessions that ran (each worker's, every thread), s."""
        return sum(s.cpu_s for s in self.sessions if not s.skipped)

    @property
    def n_ok(self) -> int:
        return sum(1 for s in self.sessions if s.ok)

    @property
    def n_failed(self) -> int:
        return sum(1 for s in self.sessions if not s.ok)

    @property
    def n_skipped(self) -> int:
        return sum(1 for s in self.sessions if s.skipped)


# --------------------------------------------------------------------------------------------------
# One session
# --------------------------------------------------------------------------------------------------


def run_key(input_path: Path, options: RunOptions) -> dict[str, Any]:
    """The inputs of a run that decide whether its outputs are up to date."""
    d = {
        "input_sha256": _input_sha256(input_path),
        "omotion_version": __version__,
        "config_sha256": json_sha256(config_hashes()),
        "options": options.key_dict(),
    }
    sidecar = _truth_sidecar(input_path)
    if sidecar is not None:
        d["truth_sha256"] = file_sha256(sidecar)
    if options.sweep:
        d["sweep_sha256"] = _input_sha256(Path(options.sweep))
    d["key"] = json_sha256(d)
    return d


def _input_sha256(path: Path) -> str:
    """sha256 of an input file, or of a folder input (a Tyrex sweep): over its files' names and hashes."""
    if not path.is_dir():
        return file_sha256(path)
    files = sorted(p for p in path.rglob("*") if p.is_file())
    return json_sha256([[p.relative_to(path).as_posix(), file_sha256(p)] for p in files])


def _truth_sidecar(path: Path) -> Path | None:
    """The truth sidecar open_recording attaches to ``path``, when there is one."""
    from .ingest.truth import truth_path

    p = truth_path(path)
    return p if path.is_file() and p.is_file() else None


def _planned(opts: RunOptions) -> tuple[str, ...]:
    """The outputs a run with these options writes (``run.json`` aside)."""
    return tuple(a for a in ARTIFACTS if a != "report.pdf" or opts.pdf)


def _read_manifest(out_dir: Path) -> dict[str, Any] | None:
    """The folder's ``run.json``, or None (absent, unreadable or not a JSON object)."""
    try:  # too large or too deep: refused unread (omotion._io.read_json), so taken as unreadable
        d = read_json(out_dir / MANIFEST, what="run manifest")
    except OmotionError:
        return None
    return d if isinstance(d, dict) else None


def _owned(manifest: dict[str, Any] | None) -> list[str]:
    """The outputs the run of ``manifest`` wrote or was writing: only names omotion run writes (so a
    hand-edited run.json cannot make a run remove anything else).
    """
    if manifest is None:
        return []
    names: list[Any] = []
    for field in ("outputs", "planned", "artifacts"):
        v = manifest.get(field)
        names += list(v) if isinstance(v, (dict, list)) else []
    return [a for a in ARTIFACTS if a in names]


def _changed_outputs(out_dir: Path, manifest: dict[str, Any]) -> list[str]:
    """Why the outputs recorded in ``manifest`` are not those in the folder (empty: they are)."""
    outputs = manifest.get("outputs")
    if not isinstance(outputs, dict) or not outputs:
        return ["run.json records no output hashes (written by an older omotion)"]
    why = []
    for a in _owned(manifest):
        expected = outputs.get(a)
        p = out_dir / a
        if not p.is_file():
            why.append(f"{a} is missing")
        elif expected is None:
            why.append(f"{a} has no recorded hash")
        else:
            got = file_sha256(p)
            if got != expected:
                why.append(
                    f"{a} changed since the run wrote it ({p.stat().st_size} bytes, sha256 {got[:12]}…, "
                    f"recorded {expected[:12]}…)"
                )
    return why


def _output_hashes(out_dir: Path, names: Sequence[str]) -> dict[str, str]:
    return {a: file_sha256(out_dir / a) for a in names if (out_dir / a).is_file()}


def _result_from_manifest(
    d: dict[str, Any], input_name: str, out_dir: Path, *, skipped: bool
) -> SessionResult:
    return SessionResult(
        input_name=input_name,
        out_dir=str(out_dir),
        status=d.get("status", "failed"),
        skipped=skipped,
        error=d.get("error", ""),
        subject=d.get("subject", ""),
        session=d.get("session", ""),
        activity=d.get("activity", ""),
        start_time=d.get("start_time", ""),
        verdict=d.get("verdict", ""),
        metrics=tuple(tuple(m) for m in d.get("metrics", [])),
        notes=tuple(d.get("notes", [])),
        pdf_engine=d.get("pdf_engine", ""),
        elapsed_s=float(d.get("elapsed_s", 0.0)),
        cpu_s=float(d.get("cpu_s", 0.0)),
    )


def _write_json(path: Path, obj: Any) -> None:
    from .reports.html import write_text_atomic

    write_text_atomic(path, json.dumps(obj, indent=2, ensure_ascii=False, default=str), overwrite=True)


def _session_metrics(analysis) -> list[tuple[str, Any, str]]:
    """The study table's metrics of one analysed session."""
    m: list[tuple[str, Any, str]] = [
        ("duration", round(analysis.duration_s, 3), "s"),
        ("sample_rate", round(analysis.sample_rate_hz, 3), "Hz"),
    ]
    c = analysis.calibration
    if c is not None:
        m.append(("calibration_verdict", c.verdict, ""))
        for name, v, unit in (
            ("mag_field", c.field_ut, "uT"),
            ("mag_norm_std", c.norm_std_pct, "%"),
            ("mag_residual", c.residual_ut, "uT"),
            ("mag_coverage", c.coverage_pct, "%"),
        ):
            if math.isfinite(v):
                m.append((name, round(v, 4), unit))
    for r in analysis.rom:
        m += [
            (f"rom_{r.axis}_min", round(r.min_deg, 3), "deg"),
            (f"rom_{r.axis}_max", round(r.max_deg, 3), "deg"),
            (f"rom_{r.axis}_range", round(r.range_deg, 3), "deg"),
        ]
    reps = analysis.repetitions
    if reps is not None:
        m.append(("main_axis", reps.axis, ""))
        m.append(("repetitions", reps.count, "count"))
        if reps.count:
            m.append(("repetition_amplitude_mean", round(reps.mean_amplitude_deg, 3), "deg"))
            m.append(("repetition_peak_rate_max", round(reps.max_peak_rate_dps, 3), "deg/s"))
    for e in analysis.errors:
        for row in e.rows:
            if math.isfinite(row.rmse_deg):
                m.append((f"error_{e.filter}_{row.quantity}_rmse", round(row.rmse_deg, 4), "deg"))
    for f in analysis.flags:
        m.append((f"flag_{f.name}", round(f.percent_time, 4), "%time"))
    return m


def run_session(
    input_path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    options: RunOptions | None = None,
    raise_errors: bool = True,
    input_name: str | None = None,
) -> SessionResult:
    """Run ingest → calibrate → fuse → report for one recording; every artifact in ``out_dir``.

    Parameters
    ----------
    input_path : path
        A raw export (a ``<stem>.truth.npz`` sidecar beside it is used as truth) or a session MCAP.
    out_dir : path
        Folder of the outputs (created).
    options : RunOptions, optional
    raise_errors : bool
        True (``omotion run``): errors propagate. False (batch): a failure is recorded in the result
        and in ``run.json``, never raised.
    input_name : str, optional
        Name shown for the input (default: the file name).

    Returns
    -------
    SessionResult
    """
    opts = options or RunOptions()
    src = Path(input_path)
    out = Path(out_dir)
    name = input_name or src.name
    t0 = time.perf_counter()
    try:
        if not src.exists():
            raise BatchError(
                "input not found",
                where=src.name,
                expected="a recording omotion ingest reads (raw export, MCAP, BROAD HDF5, Tyrex folder)",
                found="no such file",
            )
        refuse_input_overwrite(
            [src, opts.sweep, _truth_sidecar(src)],
            [out / a for a in (*ARTIFACTS, MANIFEST, LOCK_NAME)],
        )
        created = not out.exists()
        out.mkdir(parents=True, exist_ok=True)
        try:
            with folder_lock(out, command=opts.command or f"omotion run {src.name}", wait=opts.wait):
                return _run_locked(src, out, opts, name, t0)
        finally:
            if created:  # a run refused or failed before writing anything leaves no empty folder
                with contextlib.suppress(OSError):
                    out.rmdir()
    except Exception as exc:  # noqa: BLE001 - batch mode records every failure, a bug included
        if raise_errors:
            raise
        return SessionResult(
            input_name=name,
            out_dir=str(out),
            status="failed",
            error=_error_text(exc, name),
            elapsed_s=time.perf_counter() - t0,
        )


def _error_text(exc: BaseException, name: str) -> str:
    """The message recorded for a failed session (no local paths)."""
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted (Ctrl-C)"
    msg = str(exc) if isinstance(exc, OmotionError) else f"{type(exc).__name__}: {exc}"
    if not isinstance(exc, OmotionError):
        log.debug("session %s failed with an unexpected error:\n%s", name, traceback.format_exc())
    from .reports.html import scrub_paths

    return scrub_paths(msg)


def _run_locked(src: Path, out: Path, opts: RunOptions, name: str, t0: float) -> SessionResult:
    """:func:`run_session` once the folder's lock is held: decide, clean, run, record."""
    cpu0 = time.process_time()
    # no live omotion writer can be in this folder now: what killed ones left is garbage
    remove_stale_temps(out)
    key = run_key(src, opts)
    prev = _read_manifest(out)
    same = prev is not None and prev.get("key") == key["key"]
    if same and prev.get("status") == "ok":
        changed = _changed_outputs(out, prev) or _store_changed(prev, opts)
        if not changed:
            return _result_from_manifest(prev, name, out, skipped=True)
        log.warning("%s: rerunning the same inputs: %s", out.name, "; ".join(changed))
    elif same:
        log.warning(
            "%s: the previous run of the same inputs did not finish (run.json says %s): cleaning up and "
            "rerunning",
            out.name,
            prev.get("status"),
        )
    elif not opts.overwrite:
        existing = [a for a in ARTIFACTS if (out / a).exists()]
        if existing:
            raise OutputExistsError(
                "outputs exist from a different run",
                where=f"{out.name}/{existing[0]}",
                expected="an empty output folder or --overwrite",
                found=", ".join(existing),
            )
    # nothing of another run stays beside the new outputs: the previous run's outputs go first (as its
    # run.json lists them, nothing else)
    for a in _owned(prev):
        if (out / a).is_file():
            (out / a).unlink()
            log.info("%s: removed %s of the previous run", out.name, a)
    planned = _planned(opts)
    for a in ARTIFACTS:
        if a not in planned and (out / a).exists():
            log.warning("%s: %s was not written by omotion run; left as it is", out.name, a)
    _write_json(
        out / MANIFEST,
        {
            **key,
            "status": "running",
            "input": src.name,
            "pid": os.getpid(),
            "command": opts.command,
            "planned": list(planned),
            "omotion_version": __version__,
        },
    )
    try:
        # session.mcap and fused.mcap are fsynced on a thread of this process while the session goes
        # on (the next stage, the hashes below); run.json says ok only once they are on disk
        with deferred_sync() as durable:
            manifest = _pipeline(src, out, opts, key)
            if run_key(src, opts)["key"] != key["key"]:
                raise BatchError(
                    "an input changed while the session ran",
                    where=src.name,
                    expected="the input, sweep and configs unchanged until the run ends",
                    found="another sha256 at the end of the run (run it again)",
                )
            manifest["outputs"] = _output_hashes(out, planned)
            durable.wait()
        manifest["elapsed_s"] = round(time.perf_counter() - t0, 3)
        # CPU time of the session (every thread of the process), for a study's parallel efficiency
        manifest["cpu_s"] = round(time.process_time() - cpu0, 3)
        _write_json(out / MANIFEST, manifest)
    except BaseException as exc:
        with contextlib.suppress(Exception):
            _write_json(
                out / MANIFEST,
                {
                    **key,
                    "status": "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed",
                    "error": _error_text(exc, name),
                    "input": name,
                    "omotion_version": __version__,
                    "outputs": _output_hashes(out, planned),
                },
            )
        raise
    return _result_from_manifest(manifest, name, out, skipped=False)


def _store_ref(serial: str, start_time: str, source_sha256: str, opts: RunOptions) -> dict[str, Any]:
    """What of the device calibration store a session depends on (``run.json`` ``store``): its serial,
    start time and source sha256 (which decide the calibration it may use) and that calibration's id
    and file sha256 (``entry``, None when there is none).
    """
    from .calibration.store import entry_ref, usable_for

    entry = usable_for(serial, start_time, source_sha256, opts.store)
    return {
        "serial": serial,
        "start_time": start_time,
        "source_sha256": source_sha256,
        "entry": entry_ref(entry),
        "_entry": entry,  # the entry itself, for the run (not written)
    }


def _store_changed(prev: dict[str, Any], opts: RunOptions) -> list[str]:
    """Why the store calibration a finished run used is not the one it would use now (empty: it is).

    The rerun key cannot hold it (the serial and start time are known only once the input is read):
    the run records it in ``run.json`` (``store``) and an otherwise up-to-date session is run again
    when a calibration was filed for its device from before it, or the one it used was edited or
    removed.
    """
    st = prev.get("store")
    if not isinstance(st, dict) or not st.get("serial"):
        return []
    try:
        now = _store_ref(
            str(st.get("serial", "")), str(st.get("start_time", "")), str(st.get("source_sha256", "")), opts
        )["entry"]
    except OmotionError as exc:  # an unreadable store: run again, the run says what is wrong
        return [f"the calibration store cannot be read ({exc})"]
    was = st.get("entry")
    if now == was:
        return []
    serial = st["serial"]
    if was is None:
        return [f"the calibration store now has calibration {now['id']} of {serial} from before this session"]
    if now is None:
        return [f"stored calibration {was.get('id')} of {serial} that the run used is gone from the store"]
    if now.get("id") == was.get("id"):
        return [f"stored calibration {was.get('id')} of {serial} that the run used has changed"]
    return [
        f"the calibration store has a newer calibration {now['id']} of {serial} from before this session "
        f"(the run used {was.get('id')})"
    ]


def _pipeline(src: Path, out: Path, opts: RunOptions, key: dict[str, Any]) -> dict[str, Any]:
    from .calibration.store import calibrate_with_store
    from .calibration.validate import check_sweep_device, limits_for, validate_calibration
    from .fusion.api import fuse_to_file
    from .mcap import provenance as mcap_provenance
    from .mcap.report_cache import session_report
    from .reports.html import build_report, render_html, write_text_atomic
    from .reports.pdf import write_pdf
    from .runinput import open_for_run

    filters = opts.resolved_filters()

    def provenance(planned: Any) -> dict[str, Any]:
        segment = planned[0] if planned else None
        return {
            "omotion_version": __version__,
            "command": opts.command or f"omotion run {src.name}",
            "pipeline": "ingest > calibrate > fuse > report",
            "filters": ",".join(filters),
            "config_sha256": config_hashes(),
            "source_sha256": key["input_sha256"],
            **({"location": segment.segment} if segment else {}),
        }

    # a raw export streamed into session.mcap and read back (bounded memory: omotion.runinput); the
    # segment refused before any output is left
    rec, (segment, segment_note) = open_for_run(
        src,
        out / "session.mcap",
        profile=opts.profile,
        plan=lambda r: plan_segment(r, opts.location),
        provenance=lambda planned: mcap_provenance(provenance(planned)),
    )
    prov = provenance((segment, segment_note))
    notes: list[str] = [segment_note] if segment_note else []
    cal = None
    cal_error = ""
    sweep = _read_input(Path(opts.sweep), opts.profile) if opts.sweep else None
    info = rec.info
    # the stored calibration it may use (the device's latest passing one from before it), recorded:
    # a later change of it makes this session run again (_store_changed)
    store = _store_ref(str(info.serial or "").strip(), info.start_time, info.source_sha256, opts)
    entry = store.pop("_entry")
    try:
        if sweep is not None:  # a sweep of another device is refused (omotion calibrate --allow-other-device)
            check_sweep_device(rec, sweep)
        # device store: reuse, file
        cal = calibrate_with_store(rec, root=opts.store, entry=entry, sweep=sweep, method=opts.method)[0]
        cal = validate_calibration(cal, limits=limits_for(rec))
    except CalibrationError as exc:
        cal_error = f"calibration failed: {exc}"
        notes.append(cal_error + " (orientation uses the magnetometer as recorded)")
    if cal is not None:
        write_text_atomic(out / "calibration.json", cal.to_json(), overwrite=True)
    else:
        write_text_atomic(
            out / "calibration.json", json.dumps({"schema_version": 1, "error": cal_error}), overwrite=True
        )
    # each filter written to fused.mcap as it finishes, then kept only as the report needs it
    segment_step = SegmentStep(segment, out)  # the segment's angles from the main filter (--location)
    fused = fuse_to_file(
        rec,
        out / "fused.mcap",
        calibration=cal,
        filters=filters,
        source_session=None if opts.standalone else out / "session.mcap",
        full_state=opts.full_state,
        provenance=mcap_provenance(prov),
        overwrite=True,
        keep_going=True,
        on_main=segment_step if segment is not None else None,  # else the main filter in blocks too
        keep_estimates=opts.standalone,  # by reference the report comes from the file's report data
    )
    notes.extend(f"reference filter {n} not run: {exc}" for n, exc in fused.failed.items())
    seg = segment_step.result  # None without a location
    # the report as `omotion report` makes it (report_cache.session_report): from the report data
    # written at fuse time, so no filter's per-sample estimate is kept for it (fuse_to_file keeps none
    # past that data's use of it); a self-contained file (--standalone) has none: from the estimates
    # fuse_to_file returned
    kept = fused.orientations
    del fused

    def from_samples() -> Any:
        return build_report(
            rec, kept, cal, provenance=prov, calibration_error=cal_error, main_filter=filters[0],
            lang=opts.lang, segment=seg,
        )  # fmt: skip

    report = session_report(
        out / "fused.mcap", main_filter=filters[0], lang=opts.lang, segment=seg, provenance=prov,
        calibration_error=cal_error, from_samples=from_samples if opts.standalone else None,
    )  # fmt: skip
    html = render_html(report)
    write_text_atomic(out / "report.html", html, overwrite=True)
    engine = ""
    if opts.pdf:
        engine = write_pdf(
            report, out / "report.pdf", engine=opts.pdf_engine, overwrite=True, html=html, paper=opts.paper
        )
    a = report.analysis
    verdict = a.calibration.verdict if a.calibration is not None else "none"
    return {
        **key,
        "status": "ok",
        "input": src.name,
        "subject": info.subject,
        "session": info.session,
        "activity": info.activity,
        "start_time": info.start_time,
        "verdict": verdict,
        "metrics": _session_metrics(a),
        "notes": notes + list(a.notes),
        "pdf_engine": engine,
        "artifacts": [x for x in ARTIFACTS if (out / x).is_file()],
        **({"segment": segment_manifest(seg)} if seg is not None else {}),
        "store": store,
    }


# --------------------------------------------------------------------------------------------------
# A study
# --------------------------------------------------------------------------------------------------


@dataclass
class StudyProgress:
    """Progress across a study: sessions done, failed, up to date, and an ETA.

    Feed it every :class:`SessionResult` as it arrives (:meth:`add`); :meth:`line` says where the
    study is. The ETA is the wall time per session that ran (up-to-date ones take no time) times the
    sessions left, so it is the study's own pace, parallel workers included.
    """

    total: int
    started: float = dataclasses.field(default_factory=time.monotonic)
    done: int = 0
    failed: int = 0
    skipped: int = 0

    def add(self, result: SessionResult) -> None:
        self.done += 1
        self.failed += not result.ok
        self.skipped += result.skipped

    @property
    def elapsed_s(self) -> float:
        return time.monotonic() - self.started

    @property
    def eta_s(self) -> float | None:
        """Seconds left at the pace so far (None before a session has run; 0 when all are done)."""
        left = self.total - self.done
        ran = self.done - self.skipped
        if left <= 0:
            return 0.0
        return None if ran <= 0 else self.elapsed_s / ran * left

    def line(self) -> str:
        eta = self.eta_s
        return (
            f"sessions {self.done}/{self.total} done ({self.done - self.failed} ok, {self.failed} failed, "
            f"{self.skipped} up to date), {_duration(self.elapsed_s)} elapsed, "
            + ("ETA unknown" if eta is None else f"ETA {_duration(eta)}")
        )


def _duration(s: float) -> str:
    s = max(0, round(s))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h} h {m:02d} min" if h else (f"{m} min {sec:02d} s" if m else f"{sec} s")


#: What writing the study files imports in the batch process, beyond the filter registry of study.csv's
#: options line (study.html's trend figures are :mod:`omotion.reports.svgplot`'s: no matplotlib).
STUDY_FILES_PRELOAD = (
    "omotion.reports.study",
    "omotion.reports.study_figures",
    "omotion.reports.html",
)


def prepare_study_files(opts: RunOptions) -> None:
    """Import what the study files need (:data:`STUDY_FILES_PRELOAD`, the filter registry; the PDF
    writer with ``opts.pdf``), read the figures' font and compile study.html's template now rather
    than after the last session.

    A parallel study's batch process runs no session, so it has imported none of it when the last
    session ends, and the study files then waited for ~1.8 CPU-s of imports (measured: study.csv 0.72
    CPU-s the first time, 0.04 after; the study report's modules and matplotlib 1.1, before its
    figures were svgplot's) with every worker idle. Called while the forkserver imports the pipeline
    (:func:`omotion.executors.pool_context`), it runs on the core that the workers do not use yet.
    Changes nothing in what the files contain (each of these is a per-process cache).
    """
    import importlib

    try:
        opts.key_dict()  # resolves the filters: imports every registered one
    except OmotionError as exc:  # said where it always was (each session's key, study.csv), not here
        log.debug("the filters not resolved ahead of the study files: %s", exc)
    for name in STUDY_FILES_PRELOAD + (("omotion.reports.pdf",) if opts.pdf else ()):
        try:
            importlib.import_module(name)
        except ImportError:  # an optional dependency absent: the study files say so when written
            log.debug("%s not imported ahead of the study files", name)
    try:
        from .reports._font import load_font
        from .reports.html import _env

        load_font()
        _env().get_template("study.html.j2")
    except (ImportError, OmotionError) as exc:  # said when the files are written
        log.debug("the study page's font and template not prepared ahead: %s", exc)


def run_study(
    study_dir: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    jobs: int = 1,
    executor: str = "process",
    scheduler: str | None = None,
    options: RunOptions | None = None,
    progress: Callable[[int, int, SessionResult], None] | None = None,
) -> StudyResult:
    """Run every session of a study and write ``study.csv``, ``study.html`` and ``study.pdf`` (unless
    ``options.pdf`` is False) in ``out_dir``.

    A session whose worker process dies while running it (``kill -9``, the OOM killer, a lost Dask
    worker) is run again elsewhere, up to :data:`omotion.executors.WORKER_DEATH_RETRIES` times, then
    recorded as failed.
    A study stopped half-way (the batch killed) finishes on a rerun: the sessions already done are
    up to date (their ``run.json``) and skipped.

    Parameters
    ----------
    study_dir : path
        A folder of raw exports and/or session MCAPs (subfolders allowed, mirrored in ``out_dir``).
    out_dir : path
        Output folder: one subfolder per session, plus the study files. With a Dask scheduler, a folder
        every worker sees at the same path (as ``study_dir``).
    jobs : int
        Parallel workers (process pool size, or Dask workers of a LocalCluster; an external
        scheduler's cluster has the workers it has).
    executor : {"process", "dask"}
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); a LocalCluster when absent.
    options : RunOptions, optional
        Applied to every session; a changed session's outputs are replaced.
    progress : callable (done, total, result), optional
        Called as each session finishes.
    """
    if executor not in EXECUTORS:
        raise BatchError("unknown executor", expected=" | ".join(EXECUTORS), found=repr(executor))
    if jobs < 1:
        raise BatchError("invalid jobs", expected="an integer ≥ 1", found=str(jobs))
    t0 = time.perf_counter()
    t0_mono = time.monotonic()
    from .executors import start_forkserver

    start_forkserver(jobs, executor, scheduler)  # first: its preload runs beside all that follows
    root = Path(study_dir)
    out = Path(out_dir)
    files = discover_sessions(root, exclude=[out])
    if not files:
        raise BatchError(
            "no sessions in the study folder",
            where=root.name,
            expected=f"files ending in {', '.join(SESSION_SUFFIXES)}",
            found="none",
        )
    opts = dataclasses.replace(options or RunOptions(), overwrite=True)
    refuse_input_overwrite([*files, opts.sweep], [out / n for n in ("study.csv", "study.html", "study.pdf")])
    out.mkdir(parents=True, exist_ok=True)
    # one study at a time in this folder (each session also locks its own subfolder)
    with folder_lock(out, command=opts.command or f"omotion batch {root.name}", wait=opts.wait):
        result = _run_study_locked(root, out, files, opts, jobs, executor, scheduler, progress, t0)
    return dataclasses.replace(result, started_s=t0_mono)


def _run_study_locked(
    root: Path,
    out: Path,
    files: list[Path],
    opts: RunOptions,
    jobs: int,
    executor: str,
    scheduler: str | None,
    progress: Callable[[int, int, SessionResult], None] | None,
    t0: float,
) -> StudyResult:
    from .calibration.store import store_root
    from .executors import Schedule, Task, identity, run_dask, run_process_pool, run_serial

    # the sessions run in other processes (the forkserver started by run_study imports the pipeline
    # meanwhile): this one prepares the study and its files
    parallel = jobs > 1 or executor == "dask"

    # one store for the whole study, whichever process or machine runs a session
    opts = dataclasses.replace(opts, store=str(store_root(opts.store).absolute()))
    tasks: list[Task] = []
    used: set[str] = set()
    expect = identity()
    one_thread = jobs > 1 or executor == "dask"
    for f in files:
        rel = f.relative_to(root)
        sub = rel.with_suffix("").as_posix()
        if sub in used:
            sub = rel.as_posix().replace(".", "_")
        used.add(sub)
        tasks.append(Task(str(f), str(out / sub), opts, rel.as_posix(), expect, one_thread))
    # the sessions of one device in start order (each may reuse an earlier one's calibration), the
    # longest work first
    identities = [session_identity(f, opts.profile) for f in files]
    twice = same_recordings(identities, [t.name for t in tasks])
    if twice:
        raise BatchError(
            "the same recording is in the study more than once (same device serial and start time): "
            "every study statistic would count it twice; keep one file of each",
            where=str(root),
            expected="one file per recording",
            found="; ".join(" = ".join(g) for g in twice),
        )
    order = order_sessions(identities, [_input_bytes(f) for f in files], [t.name for t in tasks])
    schedule = Schedule(len(tasks), order.after, order.priority)
    # the study files' imports, ahead (nothing of them is left for the end): while the local workers'
    # forkserver preloads; on an external cluster (warm, waiting) once the sessions are handed out
    prepare_late = executor == "dask" and bool(scheduler)
    if parallel and not prepare_late:
        prepare_study_files(opts)
    results: list[SessionResult] = []
    t_first: list[float] = []

    def done(r: SessionResult) -> None:
        if not t_first:
            # about when the first session started (its run's own wall time before now)
            t_first.append(time.perf_counter() - (0.0 if r.skipped else r.elapsed_s))
        results.append(r)
        if progress is not None:
            progress(len(results), len(tasks), r)
        if prepare_late and len(results) == 1:
            prepare_study_files(opts)

    if executor == "process":
        if jobs == 1:
            run_serial(tasks, done, schedule)
        else:
            run_process_pool(tasks, jobs, done, schedule)
    else:
        run_dask(tasks, jobs, scheduler, done, schedule)
    t_last = time.perf_counter()
    rank = {t.name: i for i, t in enumerate(tasks)}
    results.sort(key=lambda r: rank.get(r.input_name, 0))
    csv_path = write_study_csv(results, out / "study.csv", study_name=root.name, options=opts)
    from .reports import study as S

    rep = S.build_study_report(results, study_name=root.name, out_dir=out, lang=opts.lang)
    html_path = S.write_study_html(rep, out / "study.html")
    pdf_path = S.write_study_pdf(rep, out / "study.pdf", paper=opts.paper) if opts.pdf else None
    t_end = time.perf_counter()
    return StudyResult(
        tuple(results),
        csv_path,
        html_path,
        executor,
        jobs,
        t_end - t0,
        study_pdf=pdf_path,
        setup_s=(t_first[0] if t_first else t_last) - t0,
        report_s=t_end - t_last,
    )


__all__ = [
    "RunOptions",
    "SessionResult",
    "StudyResult",
    "run_session",
    "run_study",
    "discover_sessions",
    "order_sessions",
    "session_identity",
    "prepare_study_files",
    "SessionOrder",
    "RAW_SUFFIXES",
    "SESSION_SUFFIXES",
    "study_csv_text",
]
