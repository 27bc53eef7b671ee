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
import functools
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
from . import i18n as I
from ._text import display_safe_all
from .analysis import (
    AnalysisParams,
    SessionAnalysis,
    analyze_session,
    error_series,
    load_analysis_params,
)

_TEMPLATES = Path(__file__).resolve().parent / "templates"

#: The topics of a fused.mcap a session report reads (``read_fused(..., topics=REPORT_TOPICS)``): the
#: raw IMU (time base, gyroscope rate), the raw field (its cloud; the calibrated cloud is drawn from it
#: with the fit), the truth and every filter with its state. Not the calibrated field nor the extra
#: columns (in a 1-hour session, ~10 % of the file).
REPORT_TOPICS = ("/imu/data_raw", "/imu/mag", "/truth/orientation", "/orientation/")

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


@dataclass(frozen=True)
class Report:
    """A computed report: the analysis, its figures (:class:`~omotion.reports.svgplot.Figure`) and the
    display context.
    """

    analysis: SessionAnalysis
    figures: dict[str, Any]
    context: dict[str, Any] = field(default_factory=dict)
    _svg: dict[str, str] = field(default_factory=dict, repr=False, compare=False)

    def svgs(self) -> dict[str, str]:
        """Each figure as SVG (drawn once, then shared by the HTML page and the PDF)."""
        for k, v in self.figures.items():
            if k not in self._svg:
                self._svg[k] = F.figure_svg(v)
        return dict(self._svg)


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
    lang: str = "en",
    segment: Any = None,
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
    lang : {"en", "tr"}
        The language of every label and the locale of the numbers and dates (:mod:`.i18n`).
    segment : SegmentTrack or SegmentResult, optional
        The sensor's segment angles (``--location``): their section first (:mod:`.segment`).
    """
    I.check_lang(lang)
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
    figs = _make_figures(recording, orientations, calibration, a, series, truth_deg, lang)
    has_sigma = orientations[a.main_filter].sigma_deg is not None
    truth_source = recording.truth.source if recording.truth is not None else None
    ctx = _context(truth_source, a, calibration, params, generated, lang, has_sigma)
    if segment is not None:  # the segment section first (omotion.reports.segment)
        from .segment import add_segment_section

        return add_segment_section(Report(a, figs, ctx), segment, lang=lang)
    return Report(a, figs, ctx)


def build_report_from_cache(
    cache: Any,
    info: Any,
    qc: Any,
    calibration: Calibration | None = None,
    *,
    provenance: Mapping[str, Any] | None = None,
    generated: str | None = None,
    lang: str = "en",
    segment: Any = None,
    calibration_error: str = "",
) -> Report:
    """:func:`build_report` of a fused file from its fuse-time report data
    (:class:`~omotion.mcap.report_cache.ReportCache`, checked valid by
    :func:`~omotion.mcap.report_cache.load`) and its metadata (``info``: SessionInfo, ``qc``:
    QCReport, ``calibration``, ``provenance``): the same numbers and figures, no sample read.
    ``calibration_error``: as for :func:`build_report` (why there is no calibration).
    """
    from types import SimpleNamespace

    from ..mcap.report_cache import figure_data_of
    from .analysis import summarize_calibration
    from .analysis_types import computed_from_dict
    from .reduced import draw

    I.check_lang(lang)
    if calibration is not None:  # as build_report: an unusable calibration is refused
        from ..calibration.validate import limits_for, validate_calibration

        where = info.session or "recording"
        limits = limits_for(SimpleNamespace(info=info))  # the device profile named by the session
        validate_calibration(calibration, where=f"{where}: calibration", limits=limits)
    params = load_analysis_params()
    a = SessionAnalysis(
        info=info,
        calibration=summarize_calibration(calibration, calibration_error),
        qc=qc,
        provenance=dict(provenance or {}),
        **computed_from_dict(cache.header["computed"]),
    )
    figs = draw(figure_data_of(cache), calibration, a, lang)
    truth_source = cache.header.get("truth_source")
    ctx = _context(truth_source, a, calibration, params, generated, lang, bool(cache.header["has_sigma"]))
    if segment is not None:
        from .segment import add_segment_section

        return add_segment_section(Report(a, figs, ctx), segment, lang=lang)
    return Report(a, figs, ctx)


def _make_figures(
    rec: Recording,
    oris: Mapping[str, Orientation],
    cal: Calibration | None,
    a: SessionAnalysis,
    series: Mapping[str, Mapping[str, np.ndarray]] | None = None,
    truth_deg: np.ndarray | None = None,
    lang: str = "en",
) -> dict[str, Any]:
    """The report's figures; ``series`` and ``truth_deg`` are :func:`build_report`'s (None without
    truth); every word in ``lang`` (:mod:`.reduced`: the same figures from fuse-time envelopes).
    """
    from .reduced import draw, figure_data

    return draw(figure_data(rec, oris, a, series, truth_deg), cal, a, lang)


_MAX_REP_ROWS = 60
#: Table I levels from which the Euler yaw is ill-conditioned (near the ±90° pitch singularity).
_T1_SINGULAR_DEG = 85.0
_MAX_SPANS_SHOWN = 6


#: Share of the time with a disturbed magnetometer from which the verdict says "use with care" (%).
CARE_MAG_DISTURBED_PCT = 5.0


def _verdict(a: SessionAnalysis, L: Mapping[str, str], num) -> dict[str, str]:
    """The one data-quality verdict of page 1: a traffic light and a sentence."""
    c = a.calibration
    dist = next((f.percent_time for f in a.flags if f.name == "mag_disturbed"), 0.0)
    reasons = L["list_sep"].join(c.reasons) if c is not None and c.reasons else ""
    if c is None:
        light, text = "care", L["verdict_care_nocal"]
    elif c.error or c.verdict == "fail":
        light, text = "poor", L["verdict_poor"].format(reasons=reasons or c.error or L["v_fail"])
    elif c.verdict == "warn":
        light, text = "care", L["verdict_care_cal"].format(reasons=reasons or L["v_warn"])
    elif dist >= CARE_MAG_DISTURBED_PCT:
        light, text = "care", L["verdict_care_mag"].format(pct=num(dist, 1))
    else:
        light, text = "good", L["verdict_good"].format(pct=num(dist, 1))
    return {"light": light, "colour": L[f"light_{light}"], "text": text}


def _context(
    truth_source: str | None,
    a: SessionAnalysis,
    cal: Calibration | None,
    p: AnalysisParams,
    generated: str | None,
    lang: str = "en",
    has_sigma: bool = False,
) -> dict[str, Any]:
    L = I.messages(lang)

    def fmt(x: Any, digits: int = 1) -> str:  # noqa: F811 - the locale's numbers inside the model
        return I.number(x, digits, lang)

    def dur(s: float) -> str:
        if not math.isfinite(s):
            return "—"
        m, sec = divmod(s, 60.0)
        h, m = divmod(int(m), 60)
        if h:
            return L["dur_h"].format(h=h, m=f"{m:02d}", s=I.number(sec, 1, lang).zfill(4))
        if m:
            return L["dur_m"].format(m=m, s=I.number(sec, 1, lang).zfill(4))
        return L["dur_s"].format(s=fmt(sec))

    info = a.info
    rate = L["rate_measured"].format(hz=fmt(a.sample_rate_hz, 2)) if math.isfinite(a.sample_rate_hz) else "—"
    if getattr(info, "nominal_rate_hz", None):
        rate += L["rate_nominal"].format(hz=I.number(float(info.nominal_rate_hz), 0, lang))
    h = {
        "subject": info.subject,
        "session": info.session,
        "activity": info.activity,
        "date": I.date(info.start_time, lang),
        "device": info.device,
        "serial": info.serial,
        "firmware": info.firmware,
        "duration": dur(a.duration_s),
        "rate": rate,
        "samples": I.number(a.n_samples, 0, lang, group=True),
        "source": _basename(info.source_name),
    }
    h = scrub_paths(h, mark=True)  # a path inside a header field: its cut shown, not silent
    c = a.calibration
    sep = L["list_sep"]
    if c is None:
        calx = {
            "present": False,
            "badge": "none",
            "verdict_text": L["v_none"],
            "reasons": [L["no_cal"]],
        }
    else:
        badge = c.verdict if c.verdict in ("pass", "warn", "fail") else "none"
        calx = {
            "present": not c.error,
            "badge": badge,
            "verdict_text": L[f"v_{badge}"],
            "method": c.method,
            "field": fmt(c.field_ut),
            "norm_std_ut": fmt(c.norm_std_ut, 2),
            "norm_std_pct": fmt(c.norm_std_pct, 2),
            "residual": fmt(c.residual_ut, 2),
            "coverage": fmt(c.coverage_pct, 0),
            "dip_std": fmt(c.dip_std_deg, 2),
            "excluded": fmt(c.samples_excluded, 0),
            "bias": sep.join(fmt(b, 3) for b in c.gyro_bias_dps),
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
            "rate_source": L["rate_gyro"] if rr.rate_source == "gyroscope" else L["rate_deriv"],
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
        reps["title"] = L["reps_title"].format(axis=rr.axis, count=rr.count)
        reps["note"] = L["reps_note"].format(
            amp=reps["mean_amp"], rate=reps["max_rate"], source=reps["rate_source"], prom=reps["prominence"]
        )
        reps["more_text"] = L["reps_more"].format(n=reps["more"])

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
    sigma_note = "; ".join(L[f"sigma_{s}"] for s in sorted(sources) if f"sigma_{s}" in L)
    flags = []
    label = {f.name: L.get(f"flag_{f.name}", f.label) for f in a.flags}  # a new flag: its own label
    for f in a.flags:
        spans = sep.join(f"{fmt(s0)}–{fmt(s1)}" for s0, s1 in f.spans_s[:_MAX_SPANS_SHOWN])
        if len(f.spans_s) > _MAX_SPANS_SHOWN:
            spans += " " + L["spans_more"].format(n=len(f.spans_s))
        if f.detail:
            spans = f"{f.detail}; {spans}" if spans else f.detail
        flags.append(
            {
                "label": label[f.name],
                "source": f.source,
                "pct": fmt(f.percent_time, 2),
                "count": f.count,
                "spans": spans or "—",
                "flagged": f.percent_time > 0 or f.count > 0,
                "colour": F.FLAG_COLOURS.get(f.name, "#dddddd"),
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
    main_rom = None
    if a.repetitions is not None and a.rom:
        r = next(x for x in a.rom if x.axis == a.repetitions.axis)
        main_rom = r
        summary.append(
            L["main_movement"].format(
                axis=r.axis,
                range=fmt(r.range_deg),
                min=fmt(r.min_deg),
                max=fmt(r.max_deg),
                count=a.repetitions.count,
                rate=fmt(a.repetitions.max_peak_rate_dps),
            )
        )
    else:
        summary.append(L["no_reps"])
    main_err = ""
    for e in a.errors:
        if e.filter == a.main_filter:
            q = "total" if math.isfinite(e.row("total").rmse_deg) else "inclination"
            main_err = fmt(e.row(q).rmse_deg, 2)
            summary.append(L["err_summary"].format(filter=e.filter, q=L[q], v=main_err))
    flagged = [f"{label[f.name]} {fmt(f.percent_time, 1)} %" for f in a.flags if f.percent_time >= 0.05]
    if flagged:
        summary.append(L["flags_summary"].format(items=sep.join(flagged)))
    gen = generated or _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M+00:00")
    gen = I.date(gen, lang)
    others = [x for x in a.filters if x != a.main_filter]
    has_truth = truth_source is not None
    cap = {
        "orientation": L["cap_orientation"].format(
            filter=a.main_filter,
            sigma=L["cap_sigma"] if has_sigma else "",
            truth=L["cap_truth"] if has_truth else "",
        ),
        "rom": L["cap_rom"],
        "comparison": L["cap_comparison"].format(filter=a.main_filter, others=sep.join(others)),
        "mag": L["cap_mag"],
        "errors": L["cap_errors"],
    }
    finite = [x for x in a.rom if math.isfinite(x.range_deg)]
    ax_rom = main_rom or (max(finite, key=lambda x: x.range_deg) if finite else None)
    alt = {
        "orientation": L["alt_orientation"].format(
            dur=h["duration"],
            filter=a.main_filter,
            sigma=L["alt_sigma"] if has_sigma else "",
            axis=ax_rom.axis if ax_rom else "—",
            range=fmt(ax_rom.range_deg) if ax_rom else "—",
        ),
        "rom": L["alt_rom"].format(
            axis=a.repetitions.axis if a.repetitions else "—",
            count=a.repetitions.count if a.repetitions else 0,
        ),
        "comparison": L["alt_comparison"].format(names=sep.join(a.filters)),
        "mag": L["alt_mag"].format(field=calx.get("field", "—"), verdict=calx["verdict_text"]),
        "errors": L["alt_errors"].format(filter=a.main_filter, v=main_err or "—"),
    }
    truth_source = truth_source or ""
    error_samples = I.number(a.errors[0].n_samples, 0, lang, group=True) if a.errors else "0"
    # the sentences with fields, formatted once for both templates
    text = {
        "cal_badge": L["cal_badge"].format(v=calx["verdict_text"]),
        "cal_acc": L["cal_acc"].format(acc=calx.get("acc") or ""),
        "err_title": L["err_title"].format(src=truth_source),
        "err_note": L["err_note"].format(n=error_samples),
        "t1_note": L["t1_note"].format(
            settle=fmt(p.plateau_settle_s, 1), src=f" ({sigma_note})" if sigma_note else ""
        ),
        "t1_singular": L["t1_singular"].format(deg=fmt(_T1_SINGULAR_DEG, 0)),
        "diff_note": L["diff_note"].format(main=a.main_filter),
        "diff_vs": L["diff_vs"].format(main=a.main_filter),
        "generated": L["generated"].format(when=gen),
    }
    ctx = {
        "version": __version__,
        "lang": lang,
        "text": text,
        "L": L,
        "h": h,
        "cal": calx,
        "verdict": _verdict(a, L, fmt),
        "rom": rom,
        "reps": reps,
        "errors": errors,
        "diffs": diffs,
        "table_one": t1,
        "t1_filters": t1_filters,
        "settle": fmt(p.plateau_settle_s, 1),
        "t1_singular": fmt(_T1_SINGULAR_DEG, 0),
        "sigma_note": sigma_note,
        "flags": flags,
        "findings": findings,
        "qc": {"rows_read": a.qc.rows_read, "rows_kept": a.qc.rows_kept, "rows_skipped": a.qc.rows_skipped},
        "rows_note": L["rows_note"].format(
            read=a.qc.rows_read, kept=a.qc.rows_kept, skipped=a.qc.rows_skipped
        ),
        "provenance": items,
        "main_filter": a.main_filter,
        "others": others,
        "truth_source": truth_source,
        "error_samples": error_samples,
        "has_sigma": has_sigma,
        "has_truth": has_truth,
        "notes": list(a.notes),
        "summary": summary,
        "generated": gen,
        "captions": cap,
        "alt": alt,
    }
    # every string of the page through the one display helper (bidi and invisible characters shown
    # as <U+XXXX>); HTML escaping stays the template engine's, Typst gets the strings as data
    return display_safe_all(scrub_paths(ctx))


@functools.cache
def _env() -> jinja2.Environment:
    """The package's template environment, built once per process: Jinja compiles each template once
    per environment (a new one per call recompiled session.html.j2 for every session of a study:
    108 ms CPU each, 12 ms with the environment kept). Templates are package files, not user input.
    """
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(_TEMPLATES)),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )


def render_html(report: Report) -> str:
    """The self-contained HTML page of a report (str)."""
    figs = {k: Markup(v) for k, v in report.svgs().items()}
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
