"""The session report as PDF: the same content as the HTML page.

Two engines, chosen by ``engine``:

* ``"chromium"``: the HTML page printed by headless Chromium (``--print-to-pdf``), so the PDF *is* the
  HTML page with its print CSS (A4, page breaks kept out of figures and tables). Chromium is a
  well-kept, widely packaged renderer (Debian's ``chromium``) and needs no Python dependency; the page
  has no scripts and no external requests, and the browser runs with networking features off and a
  throw-away profile.
* ``"matplotlib"``: a pure-Python fallback that works where only PyPI packages are installed:
  :class:`matplotlib.backends.backend_pdf.PdfPages` with the same tables as text pages (the same
  strings as the HTML) followed by the same figures, one per page.

``"auto"`` (the default) uses Chromium when it is found (``$OMOTION_CHROMIUM``, ``chromium``,
``chromium-browser``, ``google-chrome``) and matplotlib otherwise; :func:`write_pdf` returns the engine
used so callers can record it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import textwrap
from pathlib import Path
from typing import Any

from .._io import atomic_path
from ..errors import ReportError
from .html import Report, check_output, render_html

ENGINES = ("auto", "chromium", "matplotlib")
_A4_IN = (8.27, 11.69)
_LINES_PER_PAGE = 78
_CHARS_PER_LINE = 118


def find_chromium() -> str | None:
    """Path of a headless-capable Chromium/Chrome binary, or None."""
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
    """Environment of the Chromium subprocess: its home and XDG folders inside ``home`` (a temporary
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


def write_pdf(
    report: Report,
    path: str | os.PathLike[str],
    *,
    engine: str = "auto",
    overwrite: bool = False,
    html: str | None = None,
    timeout_s: float = 120.0,
) -> str:
    """Write the report as PDF; returns the engine used (``"chromium"`` or ``"matplotlib"``).

    Parameters
    ----------
    report : Report
        From :func:`omotion.reports.html.build_report`.
    path : path
        The PDF to write (via a temporary name and a rename).
    engine : {"auto", "chromium", "matplotlib"}
    overwrite : bool
        Replace an existing file.
    html : str, optional
        The already rendered HTML page (saves rendering it twice).
    timeout_s : float
        Longest time Chromium may take.
    """
    if engine not in ENGINES:
        raise ReportError("unknown PDF engine", expected=" | ".join(ENGINES), found=repr(engine))
    path = Path(path)
    _check_out(path, overwrite)
    binary = find_chromium() if engine in ("auto", "chromium") else None
    if engine == "chromium" and binary is None:
        raise ReportError(
            "Chromium not found for the PDF",
            expected="chromium on PATH or $OMOTION_CHROMIUM "
            "(Debian: apt-get install chromium), or engine='matplotlib'",
            found="none",
        )
    with atomic_path(path) as tmp:
        if binary is not None:
            _chromium_pdf(binary, html if html is not None else render_html(report), tmp, timeout_s)
            used = "chromium"
        else:
            _matplotlib_pdf(report, tmp)
            used = "matplotlib"
    return used


def _chromium_pdf(binary: str, html: str, out: Path, timeout_s: float) -> None:
    # Chromium's helper processes can still be writing to the profile for a moment after the browser
    # exits: a cleanup error must not fail a PDF that has been written
    with tempfile.TemporaryDirectory(prefix="omotion-pdf-", ignore_cleanup_errors=True) as d:
        page = Path(d) / "report.html"
        page.write_text(html, encoding="utf-8")
        pdf = Path(d) / "report.pdf"
        cmd = chromium_args(binary, str(Path(d) / "profile")) + [
            "--no-pdf-header-footer",
            f"--print-to-pdf={pdf}",
            page.as_uri(),
        ]
        try:
            proc = subprocess.run(
                cmd,
                capture_output=True,
                text=True,
                timeout=timeout_s,
                check=False,
                env=chromium_env(Path(d) / "home"),
            )
        except subprocess.TimeoutExpired as exc:
            raise ReportError(
                "Chromium did not finish the PDF",
                where=Path(binary).name,
                expected=f"done within {timeout_s:.0f} s",
                found="a timeout",
            ) from exc
        if proc.returncode != 0 or not pdf.is_file() or pdf.stat().st_size == 0:
            tail = (proc.stderr or "").strip().splitlines()[-3:]
            raise ReportError(
                "Chromium failed to print the PDF",
                where=Path(binary).name,
                expected="exit code 0 and a PDF",
                found=f"exit code {proc.returncode}: " + " | ".join(tail),
            )
        shutil.move(str(pdf), out)


def report_text(report: Report) -> list[str]:
    """The report's tables as plain text lines (the matplotlib engine's pages; same strings as the HTML)."""
    c: dict[str, Any] = report.context
    h = c["h"]
    cal = c["cal"]
    out = ["SESSION REPORT (omotion " + c["version"] + ")", ""]
    for a, b, x, y in (
        ("Subject (pseudonym)", h["subject"], "Date", h["date"]),
        ("Session", h["session"], "Duration", h["duration"]),
        ("Activity", h["activity"], "Sample rate", h["rate"]),
        ("Device", h["device"], "Samples", h["samples"]),
        ("Serial", h["serial"], "Source file", h["source"]),
    ):
        out.append(f"{a:<20} {b or '—':<36} {x:<12} {y or '—'}")
    out += [""] + [f"* {s}" for s in c["summary"]]
    out += ["", f"CALIBRATION QUALITY: {cal['verdict_text']}"]
    if cal.get("present"):
        out.append(
            f"  method {cal['method']}, B {cal['field']} µT, norm std {cal['norm_std_ut']} µT "
            f"({cal['norm_std_pct']} %), residual {cal['residual']} µT, coverage {cal['coverage']} %, "
            f"dip std {cal['dip_std']}°, excluded {cal['excluded']}, gyro bias {cal['bias']} °/s"
        )
        if cal.get("acc"):
            out.append(f"  accelerometer calibration: {cal['acc']}")
    out += [f"  ! {r}" for r in cal.get("reasons", [])]
    out += ["", "RANGE OF MOTION", f"  {'axis':<14}{'min (°)':>10}{'max (°)':>10}{'range (°)':>11}"]
    for r in c["rom"]:
        out.append(
            f"  {r['axis'] + (' (main)' if r['main'] else ''):<14}{r['min']:>10}{r['max']:>10}"
            f"{r['range']:>11}"
        )
    reps = c["reps"]
    if reps:
        out += [
            "",
            f"REPETITIONS on {reps['axis']}: {reps['count']} (mean amplitude {reps['mean_amp']}°, "
            f"highest peak rate {reps['max_rate']}°/s)",
        ]
        if reps["rows"]:
            out.append(
                f"  {'#':>3}{'start (s)':>11}{'peak (s)':>10}{'end (s)':>10}{'ampl. (°)':>11}"
                f"{'peak rate (°/s)':>17}"
            )
            for r in reps["rows"]:
                out.append(
                    f"  {r['index']:>3}{r['start']:>11}{r['peak']:>10}{r['end']:>10}{r['amp']:>11}"
                    f"{r['rate']:>17}"
                )
    head = (
        f"  {'filter':<14}{'roll':>7}{'pitch':>7}{'yaw':>7}{'total':>8}{'heading':>9}{'incl.':>7}"
        f"{'max tot':>9}{'max head':>9}{'max incl':>9}"
    )

    def table(rows: list[dict[str, Any]]) -> list[str]:
        o = [head]
        for e in rows:
            v = e["vals"]
            o.append(
                f"  {e['filter']:<14}{v[0]:>7}{v[1]:>7}{v[2]:>7}{v[3]:>8}{v[4]:>9}{v[5]:>7}"
                f"{v[6]:>9}{v[7]:>9}{v[8]:>9}"
            )
        return o

    if c["errors"]:
        out += ["", f"ERRORS AGAINST TRUTH ({c['truth_source']}), RMSE/max in degrees"] + table(c["errors"])
        if c["table_one"]:
            out += ["", "TABLE I: estimate vs truth per pitch level (mean ± 2σ)"]
            f = c["t1_filters"]
            out.append(
                f"  {'level':>6}{'true pitch':>11}{'true yaw':>9}  "
                + "  ".join(f"{n + ' pitch':>17}{n + ' yaw':>17}{'yaw err':>8}" for n in f)
            )
            for r in c["table_one"]:
                out.append(
                    f"  {r['level'] + '°':>6}{r['true_pitch']:>11}{r['true_yaw']:>9}  "
                    + "  ".join(f"{x['pitch']:>17}{x['yaw']:>17}{x['err']:>8}" for x in r["cells"])
                )
    elif c["diffs"]:
        out += ["", f"DIFFERENCES BETWEEN FILTERS (vs {c['main_filter']}), RMS/max in degrees"]
        out += table(c["diffs"])
    out += ["", "QUALITY FLAGS", f"  {'flag':<26}{'from':<12}{'% time':>8}{'count':>7}  where (s)"]
    for f in c["flags"]:
        out.append(f"  {f['label']:<26}{f['source']:<12}{f['pct']:>8}{f['count']:>7}  {f['spans']}")
    q = c["qc"]
    out.append(f"  rows read {q['rows_read']}, kept {q['rows_kept']}, skipped {q['rows_skipped']}")
    for f in c["findings"]:
        out.append(f"  [{f['severity']}] {f['kind']} ×{f['count']} (lines {f['lines']}): {f['message']}")
    out += [f"  note: {n}" for n in c["notes"]]
    out += ["", "APPENDIX: PROVENANCE"] + [f"  {k}: {v}" for k, v in c["provenance"]]
    wrapped: list[str] = []
    for line in out:
        wrapped += textwrap.wrap(line, _CHARS_PER_LINE, subsequent_indent="      ") or [""]
    return wrapped


def _matplotlib_pdf(report: Report, out: Path) -> None:
    from matplotlib.backends.backend_pdf import PdfPages
    from matplotlib.figure import Figure

    lines = report_text(report)
    with PdfPages(out, metadata={"Creator": "omotion", "Title": "omotion session report"}) as pdf:
        for start in range(0, len(lines), _LINES_PER_PAGE):
            fig = Figure(figsize=_A4_IN)
            chunk = lines[start : start + _LINES_PER_PAGE]
            fig.text(
                0.05,
                0.97,
                "\n".join(chunk),
                family="DejaVu Sans Mono",
                fontsize=6.6,
                va="top",
                ha="left",
                linespacing=1.25,
            )
            pdf.savefig(fig)
        for fig in report.figures.values():
            pdf.savefig(fig)
