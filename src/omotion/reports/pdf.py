"""The session report as PDF, typeset by Typst from the same model as the HTML page.

:func:`write_pdf` renders ``templates/session.typ`` with the Typst compiler the ``typst`` PyPI package
bundles (no browser, no system library): the report model (:attr:`Report.context`, the strings and
numbers the HTML template shows) goes in as JSON data and the figures as the same SVGs the HTML inlines,
so no number is computed twice and no input string is ever read as Typst markup. The PDF is tagged
(PDF/UA-1: every figure has its alternative text, the document has a title and a language), its fonts
are embedded, its tables repeat their header rows across pages and its footer names the session and the
page. Paper: A4 or US Letter.

Chromium stays a test tool for the HTML page (:func:`find_chromium`, :func:`chromium_args`,
:func:`chromium_env`, used by the browser tests); it no longer makes PDFs.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

from .._io import atomic_write
from ..errors import ReportError
from .html import Report, check_output

#: The engine names accepted. ``typst`` is the only engine; ``auto`` means it, and the former names
#: ``chromium`` and ``matplotlib`` (still spelled by older option values) are accepted and mean it too.
ENGINES = ("auto", "typst", "chromium", "matplotlib")
PAPERS = {"a4": "a4", "letter": "us-letter"}
_TEMPLATE = Path(__file__).resolve().parent / "templates" / "session.typ"
#: PDF standard the output claims (Typst checks it: a figure without alt text is an error).
PDF_STANDARD = "ua-1"


def find_chromium() -> str | None:
    """Path of a headless-capable Chromium/Chrome binary, or None (the HTML page's browser tests)."""
    env = os.environ.get("OMOTION_CHROMIUM")
    if env:
        return env if Path(env).is_file() else shutil.which(env)
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        p = shutil.which(name)
        if p:
            return p
    return None


def chromium_args(binary: str, user_data_dir: str) -> list[str]:
    """Command line of a headless Chromium that makes no background network requests."""
    return [
        binary,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-extensions",
        "--disable-default-apps",
        "--mute-audio",
        "--hide-scrollbars",
        "--disable-breakpad",
        f"--user-data-dir={user_data_dir}",
    ]


def chromium_env(home: str | os.PathLike[str]) -> dict[str, str]:
    """Environment of a Chromium subprocess: its home and XDG folders inside ``home`` (a temporary
    folder), so that nothing is written to the user's home: with only ``--user-data-dir``, Chromium
    still creates ``~/.config/chromium/Crash Reports`` and ``~/.cache/dconf``.
    """
    home = Path(home)
    env = dict(os.environ)
    env.update(
        HOME=str(home),
        XDG_CONFIG_HOME=str(home / ".config"),
        XDG_CACHE_HOME=str(home / ".cache"),
        XDG_DATA_HOME=str(home / ".local" / "share"),
        XDG_STATE_HOME=str(home / ".local" / "state"),
    )
    return env


def _check_out(path: Path, overwrite: bool) -> None:
    check_output(path, overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)


def typst_inputs(report: Report | Any, paper: str = "a4") -> dict[str, str]:
    """The Typst template's ``sys.inputs``: ``data`` (the report model as JSON, with the paper) and one
    ``fig-<name>`` SVG per figure. ``report`` is a :class:`Report` or any model with its ``context``
    and ``svgs()`` (the study report's).
    """
    if paper not in PAPERS:
        raise ReportError("unknown paper size", expected=" | ".join(PAPERS), found=repr(paper))
    data = dict(report.context)
    data["paper"] = PAPERS[paper]
    inputs = {"data": json.dumps(data, ensure_ascii=False)}
    for k, svg in report.svgs().items():
        inputs[f"fig-{k}"] = svg
    return inputs


def compile_typst(template: Path, inputs: dict[str, str], what: str) -> bytes:
    """Typeset ``template`` with ``inputs`` as tagged PDF/UA-1 (bytes); a template error is a
    :class:`ReportError` naming ``what`` failed and where in the template.
    """
    import typst

    try:
        out = typst.compile(
            template.read_bytes(),
            root=str(template.parent),
            format="pdf",
            sys_inputs=inputs,
            pdf_standards=[PDF_STANDARD],
        )
    except typst.TypstError as exc:  # a bug in the template, said clearly
        where = [ln.strip() for ln in (exc.diagnostic or "").splitlines() if ln.strip().startswith("┌─")]
        detail = " | ".join(x for x in (exc.message, *where[:1], *(exc.hints or ())) if x)
        raise ReportError(f"{what} template failed: {detail}", where=template.name) from exc
    if not isinstance(out, bytes):
        raise ReportError("Typst returned no PDF", expected="bytes", found=type(out).__name__)
    return out


def render_pdf(report: Report, *, paper: str = "a4") -> bytes:
    """The report typeset as PDF (bytes)."""
    return compile_typst(_TEMPLATE, typst_inputs(report, paper), "report")


def write_pdf(
    report: Report,
    path: str | os.PathLike[str],
    *,
    engine: str = "auto",
    overwrite: bool = False,
    html: str | None = None,
    paper: str = "a4",
) -> str:
    """Write the report as PDF; returns the engine used (``"typst"``).

    Parameters
    ----------
    report : Report
        From :func:`omotion.reports.html.build_report` (its language is the report's).
    path : path
        The PDF to write (via a temporary name and a rename).
    engine : str
        One of :data:`ENGINES` (all typeset with Typst).
    overwrite : bool
        Replace an existing file.
    html : str, optional
        Unused (kept for callers that pass the rendered page).
    paper : {"a4", "letter"}
    """
    del html
    if engine not in ENGINES:
        raise ReportError("unknown PDF engine", expected=" | ".join(ENGINES), found=repr(engine))
    if paper not in PAPERS:
        raise ReportError("unknown paper size", expected=" | ".join(PAPERS), found=repr(paper))
    path = Path(path)
    _check_out(path, overwrite)
    pdf = render_pdf(report, paper=paper)
    with atomic_write(path, "wb") as fh:
        fh.write(pdf)
    return "typst"
