"""The study report: one model of a study's sessions, rendered as ``study.html`` and ``study.pdf``.

:func:`build_study` turns the sessions' results (:class:`omotion.batch.SessionResult`, what ``omotion
batch`` recorded for each session) into a :class:`StudyModel` of typed rows: the sessions table (status,
calibration verdict, main axis, its range, repetitions, peak rate, or the reason of a failure) and, per
subject, the range of motion of every angle across its successful sessions in date order. The numbers
are the ones ``study.csv`` has (the same ``rom_<angle>_range`` metrics; nothing is recomputed).

:func:`build_study_report` formats that model once for a language (:mod:`.i18n`: labels, decimal comma
and dates in Turkish) into the context both templates render, and draws each subject's trend figure once
(:mod:`.study_figures`); :func:`render_study_html` (``templates/study.html.j2``, Jinja2 with autoescape)
and :func:`render_study_pdf` (``templates/study.typ``, Typst, tagged PDF/UA-1 like the session PDF: every
string arrives as JSON data, never as markup) show the same sections with the same numbers.

Typical use (what :func:`omotion.batch.run_study` does)::

    rep = build_study_report(results, study_name="knee-2026", out_dir=out, lang="tr")
    write_study_html(rep, out / "study.html")
    write_study_pdf(rep, out / "study.pdf", paper="a4")
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .. import __version__
from .._io import atomic_write
from ..errors import ReportError
from . import i18n as I
from ._text import display_safe_all

if TYPE_CHECKING:
    from ..batch import SessionResult
    from .svgplot import Figure

_TEMPLATE_TYP = Path(__file__).resolve().parent / "templates" / "study.typ"
_ROM_METRIC = re.compile(r"^rom_(.+)_range$")
_VERDICTS = ("pass", "warn", "fail")


# --------------------------------------------------------------------------------------------------
# The model (numbers, no language)
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StudyRow:
    """One session of the study table.

    ``verdict``: the calibration's (``pass`` | ``warn`` | ``fail``, ``none`` when there was none; ``""``
    for a failed session). ``range_deg``: the main axis's range of motion (degrees); ``rom_deg``: every
    angle's range, in the order of the session's metrics. ``start``: ``start_time`` parsed (None when it
    is empty or not ISO 8601). ``report_href``: the session report relative to the study folder.
    """

    input_name: str
    subject: str
    session: str
    activity: str
    start_time: str
    start: _dt.datetime | None
    status: str
    skipped: bool
    error: str
    verdict: str
    main_axis: str | None
    range_deg: float | None
    repetitions: int | None
    peak_rate_dps: float | None
    rom_deg: tuple[tuple[str, float], ...]
    report_href: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def rom(self, angle: str) -> float:
        """The range of ``angle`` in degrees (NaN when the session does not have it)."""
        return next((v for a, v in self.rom_deg if a == angle), math.nan)


@dataclass(frozen=True)
class SubjectTrend:
    """One subject's successful sessions in date order (undated ones last, by session name), with the
    angles any of them has; ``dated``: every session has a date (the figure then has a time axis).
    """

    subject: str
    rows: tuple[StudyRow, ...]
    angles: tuple[str, ...]
    dated: bool


@dataclass(frozen=True)
class StudyModel:
    """The study: every session's row (in the study's order) and one trend per subject (by name)."""

    study: str
    rows: tuple[StudyRow, ...]
    trends: tuple[SubjectTrend, ...]
    generated: str
    version: str = __version__

    @property
    def n_ok(self) -> int:
        return sum(1 for r in self.rows if r.ok)

    @property
    def n_failed(self) -> int:
        return sum(1 for r in self.rows if not r.ok)


def _finite(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    return float(v) if math.isfinite(v) else None


def _parse_time(s: str) -> _dt.datetime | None:
    if not s:
        return None
    try:
        return _dt.datetime.fromisoformat(s)
    except ValueError:
        return None


def _sort_key(r: StudyRow) -> tuple:
    """Date order across offsets (aware times compared in UTC; a naive one taken as UTC), undated last."""
    if r.start is None:
        return (1, 0.0, r.session, r.input_name)
    d = r.start if r.start.utcoffset() is not None else r.start.replace(tzinfo=_dt.UTC)
    return (0, d.timestamp(), r.session, r.input_name)


def _href(result: SessionResult, out_dir: Path | None) -> str:
    if out_dir is None or not result.ok:
        return ""
    try:
        rel = Path(result.out_dir).resolve().relative_to(Path(out_dir).resolve())
    except ValueError:
        return ""
    return rel.as_posix() + "/report.html"


def study_row(result: SessionResult, out_dir: Path | None = None) -> StudyRow:
    """The study-table row of one session's result (its metrics as ``study.csv`` has them)."""
    metrics = {m: v for m, v, _ in result.metrics}
    axis = metrics.get("main_axis")
    axis = axis if isinstance(axis, str) and axis else None
    reps = metrics.get("repetitions")
    rom = []
    for m, v, _ in result.metrics:
        hit = _ROM_METRIC.match(m)
        if hit:
            x = _finite(v)
            rom.append((hit.group(1), math.nan if x is None else x))
    return StudyRow(
        input_name=result.input_name,
        subject=result.subject,
        session=result.session,
        activity=result.activity,
        start_time=result.start_time,
        start=_parse_time(result.start_time),
        status=result.status,
        skipped=result.skipped,
        error=result.error,
        verdict=(result.verdict if result.verdict in (*_VERDICTS, "none") else "none") if result.ok else "",
        main_axis=axis,
        range_deg=_finite(metrics.get(f"rom_{axis}_range")) if axis else None,
        repetitions=int(reps) if _finite(reps) is not None else None,
        peak_rate_dps=_finite(metrics.get("repetition_peak_rate_max")),
        rom_deg=tuple(rom),
        report_href=_href(result, out_dir),
    )


def build_study(
    results: Sequence[SessionResult],
    *,
    study_name: str = "",
    out_dir: str | os.PathLike[str] | None = None,
    generated: str | None = None,
) -> StudyModel:
    """The study model of the sessions' results (in the order given: the table's order).

    Parameters
    ----------
    results : sequence of SessionResult
        Every session of the study, failed ones included (they are rows with their reason).
    study_name : str
        Shown in the title and the footer.
    out_dir : path, optional
        The study's output folder: each row then links its session report relative to it.
    generated : str, optional
        ISO 8601 time of generation (default: now, UTC).
    """
    rows = tuple(study_row(r, Path(out_dir) if out_dir is not None else None) for r in results)
    by_subject: dict[str, list[StudyRow]] = {}
    for r in rows:
        if r.ok:
            by_subject.setdefault(r.subject, []).append(r)
    trends = []
    for subject in sorted(by_subject):
        rs = tuple(sorted(by_subject[subject], key=_sort_key))
        angles = tuple(dict.fromkeys(a for r in rs for a, _ in r.rom_deg))
        trends.append(SubjectTrend(subject, rs, angles, all(r.start is not None for r in rs)))
    gen = generated or _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M+00:00")
    return StudyModel(study=study_name, rows=rows, trends=tuple(trends), generated=gen)


# --------------------------------------------------------------------------------------------------
# The report: the model in one language, its figures drawn once
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StudyReport:
    """A study model formatted for ``lang`` (:attr:`context`: every string and number both templates
    show) and its figures (``trend-<i>`` per subject, :mod:`.svgplot` figures; :meth:`svgs` draws each once).
    """

    model: StudyModel
    lang: str
    context: dict[str, Any]
    figures: dict[str, Figure]
    _svg: dict[str, str] = field(default_factory=dict, repr=False, compare=False)

    def svgs(self) -> dict[str, str]:
        from .figures import figure_svg

        for k, v in self.figures.items():
            if k not in self._svg:
                self._svg[k] = figure_svg(v)
        return dict(self._svg)


def _day(d: _dt.datetime, L: dict[str, str]) -> str:
    return d.strftime(L["study_day_fmt"])


def _sessions(n: int, L: dict[str, str]) -> str:
    return L["study_sessions_one" if n == 1 else "study_sessions_many"].format(n=n)


def _angle_label(angle: str, L: dict[str, str]) -> str:
    return L.get(angle, angle) if angle in ("roll", "pitch", "yaw") else L.get(f"angle_{angle}", angle)


def study_context(model: StudyModel, lang: str = "en") -> dict[str, Any]:
    """The display context of ``model`` in ``lang`` (strings only: numbers formatted here, once)."""
    from .html import scrub_paths

    L = I.messages(lang)

    def num(x: float | None, digits: int = 1) -> str:
        return I.number(x, digits, lang)

    rows = []
    for r in model.rows:
        user = scrub_paths(
            {"input": r.input_name, "subject": r.subject, "session": r.session, "activity": r.activity},
            mark=True,
        )
        error = scrub_paths(r.error)
        rows.append(
            {
                **user,
                "date": I.date(r.start_time, lang) or L["dash"],
                "ok": r.ok,
                "status": L["study_status_ok"] if r.ok else L["study_status_failed"],
                "up_to_date": r.skipped,
                "badge": r.verdict if r.verdict in _VERDICTS else "none",
                "verdict": L[f"v_{r.verdict}"] if r.ok else L["dash"],
                "axis": _angle_label(r.main_axis, L) if r.main_axis else L["dash"],
                "range": num(r.range_deg),
                "reps": str(r.repetitions) if r.repetitions is not None else L["dash"],
                "rate": num(r.peak_rate_dps),
                "error": error,
                "reason": L["study_reason"].format(error=error) if not r.ok else "",
                "href": r.report_href,
            }
        )
    trends = []
    for i, t in enumerate(model.trends):
        subject = scrub_paths(t.subject, mark=True) or L["study_no_subject"]
        labels = [_angle_label(a, L) for a in t.angles]
        dates = [_day(r.start, L) if r.start is not None else L["study_no_date"] for r in t.rows]
        details = []
        for a, lab in zip(t.angles, labels, strict=True):
            vals = [r.rom(a) for r in t.rows]
            fin = [v for v in vals if math.isfinite(v)]
            if fin:
                details.append(
                    L["study_alt_angle"].format(
                        angle=lab, v0=num(fin[0]), v1=num(fin[-1]), lo=num(min(fin)), hi=num(max(fin))
                    )
                )
        sessions = _sessions(len(t.rows), L)
        trends.append(
            {
                "key": f"trend-{i}",
                "subject": subject,
                "head": L["study_subject_head"].format(subject=subject, sessions=sessions),
                "caption": L["study_cap_trend" if t.dated else "study_cap_trend_nodate"],
                "alt": L["study_alt_trend"].format(
                    angles=L["list_sep"].join(labels) or L["dash"],
                    sessions=sessions,
                    subject=subject,
                    first=dates[0],
                    last=dates[-1],
                    details=L["list_sep"].join(details) or L["dash"],
                ),
                "head_cells": [L["study_col_date"], L["study_col_session"]]
                + [L["study_rom_col"].format(angle=lab) for lab in labels],
                "rows": [
                    [
                        I.date(r.start_time, lang) or L["dash"],
                        scrub_paths(r.session or r.input_name, mark=True),
                        *[num(r.rom(a)) for a in t.angles],
                    ]
                    for r in t.rows
                ],
            }
        )
    n, n_failed = len(model.rows), model.n_failed
    study = scrub_paths(model.study, mark=True)
    text = {
        "doc_title": f"{L['study_title']}: {study}" if study else L["study_title"],
        "sub": L["study_sub"].format(study=study, sessions=_sessions(n, L), ok=model.n_ok, failed=n_failed),
        "badge": L["study_n_failed"].format(n=n_failed) if n_failed else L["study_all_ok"],
        "generated": L["generated"].format(when=I.date(model.generated, lang)),
    }
    ctx = {
        "version": model.version,
        "lang": lang,
        "study": study,
        "n": n,
        "n_ok": model.n_ok,
        "n_failed": n_failed,
        "text": text,
        "rows": rows,
        "trends": trends,
    }
    # every string through the one display helper (bidi and invisible characters shown as <U+XXXX>);
    # HTML escaping stays the template engine's, Typst gets the strings as data
    ctx = display_safe_all(ctx)
    ctx["L"] = L
    return ctx


def study_figures(model: StudyModel, lang: str = "en") -> dict[str, Figure]:
    """Each subject's trend figure (key ``trend-<i>``, the order of :attr:`StudyModel.trends`)."""
    from .study_figures import rom_trend_figure

    L = I.messages(lang)
    figs: dict[str, Figure] = {}
    for i, t in enumerate(model.trends):
        if t.dated:
            ticks = [_day(r.start, L) for r in t.rows if r.start is not None]
            dates: list[_dt.datetime] | None = [r.start for r in t.rows if r.start is not None]
            xlabel = L["study_trend_xlabel"]
        else:
            ticks = [_day(r.start, L) if r.start else (r.session or r.input_name) for r in t.rows]
            dates, xlabel = None, L["study_trend_xlabel_nodate"]
        figs[f"trend-{i}"] = rom_trend_figure(
            ticks,
            {_angle_label(a, L): [r.rom(a) for r in t.rows] for a in t.angles},
            dates=dates,
            xlabel=xlabel,
            ylabel=L["study_trend_ylabel"],
            decimal_comma=lang == "tr",
            name=f"trend-{i}",
        )
    return figs


def build_study_report(
    results: Sequence[SessionResult] | StudyModel,
    *,
    study_name: str = "",
    out_dir: str | os.PathLike[str] | None = None,
    lang: str = "en",
    generated: str | None = None,
) -> StudyReport:
    """The study report in ``lang`` (see :func:`build_study`; a :class:`StudyModel` is used as it is)."""
    I.check_lang(lang)
    model = (
        results
        if isinstance(results, StudyModel)
        else build_study(results, study_name=study_name, out_dir=out_dir, generated=generated)
    )
    try:
        return StudyReport(model, lang, study_context(model, lang), study_figures(model, lang))
    except KeyError as exc:  # a catalog without one of the study's keys: said, not a bare KeyError
        raise ReportError(
            "message catalog incomplete",
            where=f"i18n {lang}",
            expected=f"the key {exc.args[0]}",
            found="none",
        ) from exc


# --------------------------------------------------------------------------------------------------
# Rendering
# --------------------------------------------------------------------------------------------------


def render_study_html(report: StudyReport) -> str:
    """``study.html``: self-contained (CSS and SVG figures inline, no script, no external request)."""
    import jinja2
    from markupsafe import Markup

    from .html import _env

    figs = {k: Markup(v) for k, v in report.svgs().items()}
    try:
        return _env().get_template("study.html.j2").render(figs=figs, **report.context)
    except jinja2.TemplateError as exc:  # a bug in the template, said clearly
        raise ReportError(f"study template failed: {exc}", where="study.html.j2") from exc


def study_typst_inputs(report: StudyReport, paper: str = "a4") -> dict[str, str]:
    """The Typst template's ``sys.inputs``: ``data`` (the context as JSON, with the paper) and one
    ``fig-trend-<i>`` SVG per subject (:func:`omotion.reports.pdf.typst_inputs`).
    """
    from .pdf import typst_inputs

    return typst_inputs(report, paper)


def render_study_pdf(report: StudyReport, *, paper: str = "a4") -> bytes:
    """``study.pdf`` (bytes): Typst, tagged PDF/UA-1, fonts embedded, A4 or US Letter."""
    from .pdf import compile_typst

    return compile_typst(_TEMPLATE_TYP, study_typst_inputs(report, paper), "study")


def write_study_html(report: StudyReport, path: str | os.PathLike[str], *, overwrite: bool = True) -> Path:
    """Write ``study.html`` (via a temporary name and a rename)."""
    from .html import write_text_atomic

    return write_text_atomic(path, render_study_html(report), overwrite=overwrite)


def write_study_pdf(
    report: StudyReport, path: str | os.PathLike[str], *, paper: str = "a4", overwrite: bool = True
) -> Path:
    """Write ``study.pdf`` (via a temporary name and a rename)."""
    from .html import check_output

    path = Path(path)
    check_output(path, overwrite)
    pdf = render_study_pdf(report, paper=paper)  # before touching the file: a failure leaves none
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "wb") as fh:
        fh.write(pdf)
    return path


__all__ = [
    "StudyModel",
    "StudyReport",
    "StudyRow",
    "SubjectTrend",
    "build_study",
    "build_study_report",
    "render_study_html",
    "render_study_pdf",
    "study_context",
    "study_figures",
    "study_row",
    "study_typst_inputs",
    "write_study_html",
    "write_study_pdf",
]
