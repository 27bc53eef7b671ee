"""The session report as one self-contained HTML page (Jinja2, autoescape on).

No external requests: CSS inline, figures inline as SVG (text as paths, so no fonts are fetched),
no scripts. No file system path appears (only file names: :func:`scrub_paths`), and every string that
came from an input file is escaped by the template engine.

Typical use::

    report = build_report(recording, orientations, calibration, provenance=prov)
    html = render_html(report)
"""

from __future__ import annotations

import datetime as _dt
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jinja2
import numpy as np
from markupsafe import Markup

from .. import __version__
from .._io import atomic_write
from ..conventions import quat_to_euler
from ..errors import OutputExistsError, ReportError
from ..records import Calibration, Orientation, Recording
from . import figures as F
from ._text import display_safe_all
from .analysis import (
    AnalysisParams,
    SessionAnalysis,
    analyze_session,
    axis_angle_deg,
    error_series,
    load_analysis_params,
)

_TEMPLATES = Path(__file__).resolve().parent / "templates"

#: An absolute, home- or dot-relative path (POSIX or Windows) of at least two components inside a string
#: (one component alone, like ``/s`` in ``°/s`` or ``/script`` in ``</script>``, is not a path).
_PATH_RE = re.compile(r"(?<![\w.~\-<])(?:~|[A-Za-z]:|\.{1,2})?(?:[\\/][^\s\\/'\"<>|,;:()]+){2,}[\\/]?")


def scrub_paths(value: Any, *, mark: bool = False) -> Any:
    """Replace every file system path inside strings by its last component (recursively through
    dicts, lists and tuples). Relative names like ``fusion/omotion.toml`` are kept. With ``mark``, the
    cut is shown (``…/name``): for user strings (header fields), which are never shortened silently.
    """
    if isinstance(value, str):

        def base(m: re.Match) -> str:
            s = m.group(0).rstrip("/\\")
            parts = re.split(r"[\\/]", s)
            if not parts[-1]:
                return "…"
            return f"…/{parts[-1]}" if mark else parts[-1]

        return _PATH_RE.sub(base, value)
    if isinstance(value, Mapping):
        return {scrub_paths(k, mark=mark): scrub_paths(v, mark=mark) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(scrub_paths(v, mark=mark) for v in value)
    return value


def _basename(name: str) -> str:
    return re.split(r"[\\/]", name or "")[-1]


def fmt(x: Any, digits: int = 1) -> str:
    """A number for display: fixed decimals, '—' for NaN/None."""
    if x is None:
        return "—"
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not math.isfinite(v):
        return "—"
    return f"{v:.{digits}f}"


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "—"
    m, sec = divmod(s, 60.0)
    h, m = divmod(int(m), 60)
    if h:
        return f"{h} h {m:02d} min {sec:04.1f} s"
    if m:
        return f"{m} min {sec:04.1f} s"
    return f"{sec:.1f} s"


@dataclass(frozen=True)
class Report:
    """A computed report: the analysis, its figures (matplotlib) and the display context."""

    analysis: SessionAnalysis
    figures: dict[str, Any]
    context: dict[str, Any] = field(default_factory=dict)


def build_report(
    recording: Recording,
    orientations: Mapping[str, Orientation] | Sequence[Orientation],
    calibration: Calibration | None = None,
    *,
    provenance: Mapping[str, Any] | None = None,
    schedule: Sequence[tuple[float, float, float]] | None = None,
    calibration_error: str = "",
    params: AnalysisParams | None = None,
    generated: str | None = None,
    main_filter: str | None = None,
) -> Report:
    """Analyse one session and make its figures.

    Parameters
    ----------
    recording : Recording
        The session, N samples (raw magnetometer; truth used when present).
    orientations : mapping name → Orientation, or a sequence of Orientation
        Each filter's estimate on the N samples.
    calibration : Calibration, optional
        Validated by :func:`omotion.calibration.validate.validate_calibration` (a
        :class:`~omotion.errors.CalibrationError` when unusable; the device was checked by ``fuse``).
    provenance : mapping, optional
        omotion version, command, config hashes, source sha256 (the ``omotion.provenance`` record).
    schedule : sequence of (start_s, stop_s, pitch_deg), optional
        Holds of the paper's protocol for Table I.
    calibration_error : str
        Why there is no calibration, shown with a FAIL badge.
    generated : str, optional
        Generation time to print (default: now, UTC).
    main_filter : str, optional
        The filter shown with its ±2σ band (default: ``omotion`` when present, else the first).
    """
    if not isinstance(orientations, Mapping):
        orientations = {o.filter: o for o in orientations}
    if calibration is not None:  # an unusable calibration is refused, never drawn or reported as PASS
        from ..calibration.validate import limits_for, validate_calibration

        where = recording.info.session or "recording"
        validate_calibration(calibration, where=f"{where}: calibration", limits=limits_for(recording))
    params = params if params is not None else load_analysis_params()
    # per-sample errors against truth: computed once, used by the analysis and the error figure
    series = truth_deg = None
    if recording.truth is not None and np.asarray(recording.truth.quat).shape == (len(recording), 4):
        series = {k: error_series(o, recording.truth) for k, o in orientations.items()}
        truth_deg = np.rad2deg(quat_to_euler(np.asarray(recording.truth.quat, float)))
    a = analyze_session(
        recording,
        orientations,
        calibration,
        provenance=provenance,
        schedule=schedule,
        calibration_error=calibration_error,
        params=params,
        main_filter=main_filter,
        error_series_deg=series,
        truth_euler_deg=truth_deg,
    )
    figs = _make_figures(recording, orientations, calibration, a, series, truth_deg)
    ctx = _context(recording, a, calibration, params, generated)
    ctx["has_sigma"] = orientations[a.main_filter].sigma_deg is not None
    return Report(a, figs, ctx)


def _make_figures(
    rec: Recording,
    oris: Mapping[str, Orientation],
    cal: Calibration | None,
    a: SessionAnalysis,
    series: Mapping[str, Mapping[str, np.ndarray]] | None = None,
    truth_deg: np.ndarray | None = None,
) -> dict[str, Any]:
    """The report's figures; ``series`` and ``truth_deg`` are :func:`build_report`'s (None without
    truth).
    """
    t = rec.t_s
    main = oris[a.main_filter]
    figs: dict[str, Any] = {}
    if rec.mag is not None and np.isfinite(rec.mag).all(axis=1).any():
        m = cal.mag if cal is not None else None
        figs["mag"] = F.mag_cloud_figure(
            rec.mag,
            None,
            offset_ut=m.offset_ut if m else None,
            fitting=m.fitting if m else None,
            field_ut=m.field_ut if m else None,
            calibrate=m is not None,
        )
    masks = {k: np.asarray(v, bool) for k, v in main.flags.items() if k in ("mag_disturbed", "acc_rejected")}
    span_flags = [f for f in a.flags if f.source == "ingest" and f.spans_s]
    figs["orientation"] = F.orientation_figure(
        t,
        main.euler_deg,
        sigma_deg=main.sigma_deg,
        truth_deg=truth_deg,
        flag_masks=masks,
        flag_spans=span_flags,
        filter_name=a.main_filter,
        heading_available=main.heading_available,
    )
    if len(oris) > 1:
        figs["comparison"] = F.comparison_figure(
            t,
            {k: o.euler_deg for k, o in oris.items()},
            truth_deg=truth_deg,
            heading_available=main.heading_available,
        )
    if a.rom and a.repetitions is not None:
        figs["rom"] = F.rom_figure(t, axis_angle_deg(main, a.repetitions.axis), a.rom, a.repetitions)
    if a.errors and series is not None:
        figs["errors"] = F.error_figure(t, series)
    return figs


_MAX_REP_ROWS = 60
#: Table I levels from which the Euler yaw is ill-conditioned (near the ±90° pitch singularity).
_T1_SINGULAR_DEG = 85.0
_MAX_SPANS_SHOWN = 6


def _context(
    rec: Recording, a: SessionAnalysis, cal: Calibration | None, p: AnalysisParams, generated: str | None
) -> dict[str, Any]:
    info = a.info
    rate = f"{a.sample_rate_hz:.2f} Hz (measured)" if math.isfinite(a.sample_rate_hz) else "—"
    if getattr(info, "nominal_rate_hz", None):
        rate += f", nominal {float(info.nominal_rate_hz):g} Hz"
    h = {
        "subject": info.subject,
        "session": info.session,
        "activity": info.activity,
        "date": info.start_time,
        "device": info.device,
        "serial": info.serial,
        "firmware": info.firmware,
        "duration": _duration(a.duration_s),
        "rate": rate,
        "samples": f"{a.n_samples:,}",
        "source": _basename(info.source_name),
    }
    h = scrub_paths(h, mark=True)  # a path inside a header field: its cut shown, not silent
    c = a.calibration
    if c is None:
        calx = {
            "present": False,
            "badge": "none",
            "verdict_text": "NOT RUN",
            "reasons": ["no calibration given"],
        }
    else:
        calx = {
            "present": not c.error,
            "badge": c.verdict if c.verdict in ("pass", "warn", "fail") else "none",
            "verdict_text": c.verdict.upper(),
            "method": c.method,
            "field": fmt(c.field_ut),
            "norm_std_ut": fmt(c.norm_std_ut, 2),
            "norm_std_pct": fmt(c.norm_std_pct, 2),
            "residual": fmt(c.residual_ut, 2),
            "coverage": fmt(c.coverage_pct, 0),
            "dip_std": fmt(c.dip_std_deg, 2),
            "excluded": fmt(c.samples_excluded, 0),
            "bias": ", ".join(fmt(b, 3) for b in c.gyro_bias_dps),
            "acc": c.accelerometer,
            "reasons": list(c.reasons),
        }
    main_axis = a.repetitions.axis if a.repetitions else None
    rom = [
        {
            "axis": r.axis,
            "min": fmt(r.min_deg),
            "max": fmt(r.max_deg),
            "range": fmt(r.range_deg),
            "tmin": fmt(r.t_min_s),
            "tmax": fmt(r.t_max_s),
            "main": r.axis == main_axis,
        }
        for r in a.rom
    ]
    reps = None
    if a.repetitions is not None:
        rr = a.repetitions
        reps = {
            "axis": rr.axis,
            "count": rr.count,
            "mean_amp": fmt(rr.mean_amplitude_deg),
            "max_rate": fmt(rr.max_peak_rate_dps),
            "prominence": fmt(rr.prominence_deg),
            "rate_source": "gyroscope (norm, bias-corrected)"
            if rr.rate_source == "gyroscope"
            else "angle's derivative",
            "rows": [
                {
                    "index": r.index,
                    "start": fmt(r.start_s),
                    "peak": fmt(r.peak_s),
                    "end": fmt(r.end_s),
                    "amp": fmt(r.amplitude_deg),
                    "rate": fmt(r.peak_rate_dps),
                }
                for r in rr.repetitions[:_MAX_REP_ROWS]
            ],
            "more": max(0, rr.count - _MAX_REP_ROWS),
        }

    def vals(rows) -> list[str]:
        d = {r.quantity: r for r in rows}
        out = [fmt(d[q].rmse_deg, 2) for q in ("roll", "pitch", "yaw", "total", "heading", "inclination")]
        out += [fmt(d[q].max_deg, 2) for q in ("total", "heading", "inclination")]
        return out

    errors = [{"filter": e.filter, "vals": vals(e.rows), "main": e.filter == a.main_filter} for e in a.errors]
    diffs = [{"filter": d.other, "vals": vals(d.rows)} for d in a.differences]
    t1_filters = [e.filter for e in a.table_one[0].entries] if a.table_one else []
    t1 = []
    sources = set()
    for r in a.table_one:
        cells = []
        for e in r.entries:
            sources.add(e.two_sigma_source)
            cells.append(
                {
                    "pitch": f"{fmt(e.pitch_deg, 2)} ± {fmt(e.pitch_2sigma_deg, 2)}",
                    "yaw": f"{fmt(e.yaw_deg, 2)} ± {fmt(e.yaw_2sigma_deg, 2)}",
                    "err": fmt(e.yaw_error_deg, 2),
                }
            )
        t1.append(
            {
                "level": fmt(r.level_deg, 0),
                "singular": abs(r.level_deg) >= _T1_SINGULAR_DEG,
                "true_pitch": fmt(r.true_pitch_deg, 2),
                "true_yaw": fmt(r.true_yaw_deg, 2),
                "cells": cells,
            }
        )
    sigma_note = {
        "filter": "2σ from the filter's covariance",
        "spread": "2 × the spread of the estimate over the hold",
    }
    flags = []
    for f in a.flags:
        spans = ", ".join(f"{s0:.1f}–{s1:.1f}" for s0, s1 in f.spans_s[:_MAX_SPANS_SHOWN])
        if len(f.spans_s) > _MAX_SPANS_SHOWN:
            spans += f" … ({len(f.spans_s)} spans)"
        if f.detail:
            spans = f"{f.detail}; {spans}" if spans else f.detail
        flags.append(
            {
                "label": f.label,
                "source": f.source,
                "pct": fmt(f.percent_time, 2),
                "count": f.count,
                "spans": spans or "—",
                "flagged": f.percent_time > 0 or f.count > 0,
                "colour": F._FLAG_COLOURS.get(f.name, "#dddddd"),
            }
        )
    findings = []
    for f in a.qc.findings:
        lines = ", ".join(str(x) for x in f.lines[:8]) + (
            " …" if len(f.lines) > 8 or f.count > len(f.lines) > 0 else ""
        )
        findings.append(
            {
                "kind": f.kind,
                "severity": f.severity,
                "count": f.count,
                "lines": lines or "—",
                "message": f.message,
            }
        )
    prov = dict(a.provenance)
    items: list[tuple[str, str]] = []
    for k, v in prov.items():
        if isinstance(v, Mapping):
            for k2, v2 in v.items():
                items.append((f"{k}: {k2}", str(v2)))
        elif isinstance(v, list | tuple):
            items.append((str(k), " ".join(str(x) for x in v)))
        elif k == "command":
            # a command line names files by relative paths too: keep only their names
            items.append((str(k), " ".join(_basename(tok) for tok in str(v).split())))
        else:
            items.append((str(k), str(v)))
    items.append(("source file", _basename(info.source_name) or "—"))
    if "source_sha256" not in prov:
        items.append(("source sha256", info.source_sha256 or "—"))
    items.append(("report", f"omotion {__version__}"))
    summary = []
    if a.repetitions is not None and a.rom:
        r = next(x for x in a.rom if x.axis == a.repetitions.axis)
        summary.append(
            f"Main movement on {r.axis}: range {fmt(r.range_deg)}° ({fmt(r.min_deg)}° to "
            f"{fmt(r.max_deg)}°), {a.repetitions.count} repetition(s)."
        )
    for e in a.errors:
        if e.filter == a.main_filter:
            q = "total" if math.isfinite(e.row("total").rmse_deg) else "inclination"
            summary.append(f"{e.filter} vs truth: {q} RMSE {fmt(e.row(q).rmse_deg, 2)}°.")
    flagged = [f"{f.label} {fmt(f.percent_time, 1)}%" for f in a.flags if f.percent_time >= 0.05]
    if flagged:
        summary.append("Flags: " + ", ".join(flagged) + ".")
    gen = generated or _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    ctx = {
        "version": __version__,
        "h": h,
        "cal": calx,
        "rom": rom,
        "reps": reps,
        "errors": errors,
        "diffs": diffs,
        "table_one": t1,
        "t1_filters": t1_filters,
        "settle": fmt(p.plateau_settle_s, 1),
        "t1_singular": fmt(_T1_SINGULAR_DEG, 0),
        "sigma_note": "; ".join(sigma_note[s] for s in sorted(sources)),
        "flags": flags,
        "findings": findings,
        "qc": {"rows_read": a.qc.rows_read, "rows_kept": a.qc.rows_kept, "rows_skipped": a.qc.rows_skipped},
        "provenance": items,
        "main_filter": a.main_filter,
        "others": [x for x in a.filters if x != a.main_filter],
        "truth_source": rec.truth.source if rec.truth is not None else "",
        "error_samples": f"{a.errors[0].n_samples:,}" if a.errors else "0",
        "has_sigma": False,
        "has_truth": rec.truth is not None,
        "notes": list(a.notes),
        "summary": summary,
        "generated": gen,
    }
    # every string of the page through the one display helper (bidi and invisible characters shown
    # as <U+XXXX>); HTML escaping stays the template engine's
    return display_safe_all(scrub_paths(ctx))


def _env() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(_TEMPLATES)),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )


def render_html(report: Report) -> str:
    """The self-contained HTML page of a report (str)."""
    figs = {k: Markup(F.figure_svg(v)) for k, v in report.figures.items()}
    for k in ("mag", "orientation", "comparison", "rom", "errors"):
        figs.setdefault(k, "")
    ctx = dict(report.context)
    try:
        return _env().get_template("session.html.j2").render(figs=figs, **ctx)
    except jinja2.TemplateError as exc:  # a bug in the template, said clearly
        raise ReportError(f"report template failed: {exc}", where="session.html.j2") from exc


def render_template(name: str, **ctx: Any) -> str:
    """Render another template of this package (e.g. ``study.html.j2``) with autoescape on; every
    string of ``ctx`` goes through :func:`~omotion.reports._text.display_safe` first.
    """
    return _env().get_template(name).render(**display_safe_all(ctx))


def check_output(path: str | Path, overwrite: bool) -> None:
    """Raise :class:`OutputExistsError` when ``path`` exists and ``overwrite`` is False."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise OutputExistsError(
            "output exists", where=path.name, expected="a new file or --overwrite", found="an existing file"
        )


def write_text_atomic(path: str | Path, text: str, *, overwrite: bool = False) -> Path:
    """Write ``text`` to ``path`` via a temporary name and a rename; refuse to replace without
    ``overwrite``.
    """
    path = Path(path)
    check_output(path, overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "w", encoding="utf-8") as fh:
        fh.write(text)
    return path


def write_html(report: Report, path: str | Path, *, overwrite: bool = False) -> Path:
    """Render and write the report's HTML page."""
    return write_text_atomic(path, render_html(report), overwrite=overwrite)
