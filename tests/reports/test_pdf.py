"""The Typst PDF read back with poppler: made by `omotion report` with no browser on PATH, the HTML's
tables with the same numbers, fonts embedded, tagged, pages not blank, alternative text for every figure
in both outputs, the same sections in the same order, hostile subject strings shown as text, English and
Turkish (decimal commas) from one complete catalog.
"""

from __future__ import annotations

import os
import re
import shutil
import string
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from report_helpers import PDFTOPPM, PDFTOTEXT, make_session, pdf_alts

from omotion.errors import ReportError
from omotion.reports import i18n
from omotion.reports.html import build_report, render_html
from omotion.reports.pdf import render_pdf, write_pdf

PDFINFO = shutil.which("pdfinfo")
PDFFONTS = shutil.which("pdffonts")
needs_poppler = pytest.mark.skipif(
    None in (PDFTOTEXT, PDFTOPPM, PDFINFO, PDFFONTS),
    reason="poppler-utils (pdftotext, pdftoppm, pdfinfo, pdffonts) not installed: PDF read-back skipped",
)
#: Typst markup metacharacters, a would-be Typst command and a bidi override in the subject.
TYPST_HOSTILE = "S#1 $x^2$ *b* _u_ @ref <lab> \\ ] } ~ `c` // #set page(height: 2cm)"
BIDI_HOSTILE = "fw\u202egnp.exe"
SECTION_IDS = ["summary", "results", "appendix", "calibration", "filters", "quality", "provenance"]

omcap = pytest.importorskip("omotion.mcap", reason="MCAP layer not in the tree yet")


def _run(*cmd: str | Path) -> str:
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, check=True).stdout


def _omotion_bin() -> Path:
    exe = Path(sys.executable).with_name("omotion")
    if not exe.is_file():
        pytest.skip(f"no omotion entry point beside {sys.executable}")
    return exe


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """`omotion report --pdf` as a process whose PATH has no browser (an empty folder)."""
    d = tmp_path_factory.mktemp("pdf")
    rec, oris, cal = make_session(duration_s=20.0, subject=TYPST_HOSTILE, activity=BIDI_HOSTILE)
    fused = omcap.write_session(rec, d / "fused.mcap", calibration=cal, orientations=list(oris.values()))
    empty = d / "empty-bin"
    empty.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("OMOTION_CHROMIUM")}
    env.update(PATH=str(empty), HOME=str(d / "home"), PYTHONPATH=os.pathsep.join(sys.path))
    (d / "home").mkdir()
    proc = subprocess.run(
        [_omotion_bin(), "report", fused, "-o", d / "r.html", "--pdf", d / "r.pdf", "--lang", "en", "--json"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert '"pdf_engine": "typst"' in proc.stdout
    return d / "r.html", d / "r.pdf"


class _Tables(HTMLParser):
    """The HTML page's tables: rows of (cell text, class) for td cells; the figures' aria-labels;
    the sections' ids and first headings.
    """

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[list[list[tuple[str, str]]]] = []
        self.classes: list[str] = []
        self.alts: list[str] = []
        self.figures = 0
        self.sections: list[tuple[str, str]] = []
        self._cell: list[str] | None = None
        self._cls = ""
        self._sec: str | None = None
        self._head: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self.tables.append([])
            self.classes.append(a.get("class") or "")
        elif tag == "tr" and self.tables:
            self.tables[-1].append([])
        elif tag == "td":
            self._cell, self._cls = [], a.get("class") or ""
        elif tag == "figure":
            self.figures += 1
        elif tag == "div" and a.get("role") == "img":
            self.alts.append(a.get("aria-label") or "")
        elif tag == "section":
            self._sec = a.get("id")
        elif tag in ("h2", "h3") and self._sec:
            self._head = []
        elif tag == "span" and self._head is not None:
            self._head.append("\0")  # the badge after a heading: not part of the title

    def handle_endtag(self, tag):
        if tag == "td" and self._cell is not None:
            self.tables[-1][-1].append((" ".join("".join(self._cell).split()), self._cls))
            self._cell = None
        elif tag in ("h2", "h3") and self._head is not None:
            self.sections.append((self._sec, " ".join("".join(self._head).split())))
            self._sec = self._head = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)
        if self._head is not None and "\0" not in self._head:
            self._head.append(data)


def _parse(html: str) -> _Tables:
    p = _Tables()
    p.feed(html)
    p.sections = [(s, t.split("\0")[0].strip()) for s, t in p.sections]
    return p


def _flat(text: str) -> str:
    return " ".join(text.split())


@needs_poppler
def test_pdf_without_a_browser_has_the_html_tables(made):
    html_path, pdf_path = made
    html = html_path.read_text(encoding="utf-8")
    layout = _run(PDFTOTEXT, "-layout", pdf_path, "-")
    flat = _flat(_run(PDFTOTEXT, pdf_path, "-"))
    p = _parse(html)
    checked = 0
    for table, cls in zip(p.tables, p.classes, strict=True):
        for row in table:
            short = [t for t, cls in row if "spans" not in cls and len(t) <= 40]
            if not short:
                continue
            numeric = all(re.fullmatch(r"[-−\d.,±* °]+|—", t) for t in short[1:])
            if "num" in cls.split() and numeric and len(short) > 1:  # cells in order on one line
                # (a cell may wrap inside its column: its words then continue on the next line)
                pat = r"\s+".join(r"\s+".join(map(re.escape, t.split())) for t in short)
                assert re.search(pat, layout), f"row {short} not found in the PDF"
            else:
                for t in short:
                    assert t in flat, f"cell {t!r} not found in the PDF"
            checked += 1
    assert checked >= 25  # header, ROM, repetitions, calibration, errors, flags, findings, provenance


@needs_poppler
def test_pdf_is_tagged_with_embedded_fonts_and_inked_pages(made, tmp_path):
    _, pdf_path = made
    info = _run(PDFINFO, pdf_path)
    assert re.search(r"^Tagged:\s+yes", info, re.M), info
    assert re.search(r"^Page size:.*\(A4\)", info, re.M), info
    assert "/Lang(en)" in pdf_path.read_bytes().decode("latin-1")
    fonts = _run(PDFFONTS, pdf_path).splitlines()[2:]
    assert fonts, "no fonts"
    for line in fonts:  # name type encoding emb sub uni ...
        assert line.split()[-5] == "yes", f"font not embedded: {line}"
    pages = int(re.search(r"^Pages:\s+(\d+)", info, re.M).group(1))
    assert pages >= 3  # summary, movement, appendix
    subprocess.run([PDFTOPPM, "-r", "30", "-png", pdf_path, tmp_path / "p"], check=True, capture_output=True)
    from PIL import Image

    pngs = sorted(tmp_path.glob("p*.png"))
    assert len(pngs) == pages
    for png in pngs:  # ink above the footer: a page holding only the footer is blank
        im = np.asarray(Image.open(png).convert("L"), dtype=float)
        body = im[: int(im.shape[0] * 0.92)]
        assert (body < 128).mean() > 0.0002, f"{png.name} is blank"


@needs_poppler
def test_every_figure_has_alt_text_in_both_outputs(made):
    html_path, pdf_path = made
    p = _parse(html_path.read_text(encoding="utf-8"))
    assert p.figures == 5 and len(p.alts) == 5  # orientation, ROM, mag clouds, comparison, errors
    assert all(len(a) > 30 for a in p.alts), p.alts
    assert set(p.alts) <= pdf_alts(pdf_path.read_bytes())


@needs_poppler
def test_html_and_pdf_sections_in_the_same_order(made):
    html_path, pdf_path = made
    p = _parse(html_path.read_text(encoding="utf-8"))
    assert [s for s, _ in p.sections] == SECTION_IDS
    lines = [ln.strip() for ln in _run(PDFTOTEXT, pdf_path, "-").splitlines()]
    at = []
    for _, title in p.sections:
        idx = [i for i, ln in enumerate(lines) if ln == title or ln.startswith(title + " ")]
        assert idx, f"heading {title!r} not in the PDF"
        at.append(idx[0])
    assert at == sorted(at), list(zip(p.sections, at, strict=True))
    # results first: the range of motion and the verdict on page 1, the calibration clouds after
    page1 = _run(PDFTOTEXT, "-f", "1", "-l", "1", pdf_path, "-")
    assert "Range of motion" in page1 and "Data quality" in page1 and "Calibration quality" not in page1


@needs_poppler
def test_hostile_subject_strings_come_out_as_text(made):
    html_path, pdf_path = made
    flat = _flat(_run(PDFTOTEXT, pdf_path, "-"))
    assert _flat(TYPST_HOSTILE) in flat  # not read as markup: the words are all there, '#set' too
    assert "fw<U+202E>gnp.exe" in flat and "\u202e" not in flat
    assert re.search(r"^Page size:.*\(A4\)", _run(PDFINFO, pdf_path), re.M)  # '#set page' did nothing
    html = html_path.read_text(encoding="utf-8")
    assert "fw&lt;U+202E&gt;gnp.exe" in html and "\u202e" not in html


@needs_poppler
def test_us_letter_and_turkish_with_decimal_commas(tmp_path):
    rec, oris, cal = make_session(duration_s=12.0)
    rep = build_report(rec, oris, cal, lang="tr")
    html = render_html(rep)
    pitch = next(r for r in rep.analysis.rom if r.axis == "pitch")
    tr = f"{pitch.range_deg:.1f}".replace(".", ",")
    assert '<html lang="tr">' in html and f"<td>{tr}</td>" in html and "Özet" in html
    assert "Teknik ek" in html and "Veri kalitesi" in html
    p = tmp_path / "r.pdf"
    write_pdf(rep, p, paper="letter")
    info = _run(PDFINFO, p)
    assert re.search(r"^Page size:\s+612 x 792 pts \(letter\)", info, re.M), info
    text = _run(PDFTOTEXT, "-layout", p, "-")
    assert re.search(rf"pitch \(ana\)\s+[-\d,]+\s+[-\d,]+\s+{re.escape(tr)}\s", text), text[:2000]
    assert "Hareket açıklığı" in text and "sayfa 1 / " in text
    assert "/Lang(tr)" in p.read_bytes().decode("latin-1")
    # the English report of the same session: decimal points
    en = render_html(build_report(rec, oris, cal, lang="en"))
    assert f"<td>{pitch.range_deg:.1f}</td>" in en


def test_catalogs_are_complete_and_agree_on_fields():
    en, tr = i18n.CATALOG["en"], i18n.CATALOG["tr"]
    assert set(en) == set(tr), f"missing in tr: {set(en) - set(tr)}; missing in en: {set(tr) - set(en)}"

    def fields(s: str) -> set[str]:
        return {f for _, f, _, _ in string.Formatter().parse(s) if f}

    for k in en:
        assert fields(en[k]) == fields(tr[k]), k
    # every label the templates use is in the catalog
    tdir = Path(i18n.__file__).with_name("templates")
    used = set()
    for name in ("session.html.j2", "session.typ"):
        used |= set(re.findall(r"\bL\.([a-z_0-9]+)", (tdir / name).read_text(encoding="utf-8")))
    assert used and used <= set(en), used - set(en)
    # every word the figures draw is in the catalog too (figures.py reads them as L["key"])
    figures_py = Path(i18n.__file__).with_name("figures.py").read_text(encoding="utf-8")
    fig_keys = set(re.findall(r"\bL\[\"([a-z_0-9]+)\"\]", figures_py))
    assert {"fig_time_s", "fig_truth", "fig_rom_title"} <= fig_keys <= set(en), fig_keys - set(en)


def test_a_missing_catalog_key_fails(monkeypatch):
    rec, oris, cal = make_session(duration_s=6.0)
    broken = dict(i18n.CATALOG["tr"])
    del broken["sec_summary"]
    monkeypatch.setitem(i18n.CATALOG, "tr", broken)
    with pytest.raises(ReportError, match="sec_summary"):
        render_html(build_report(rec, oris, cal, lang="tr"))


def test_numbers_dates_and_language_choice():
    assert i18n.number(1234.56, 1, "tr", group=True) == "1.234,6"
    assert i18n.number(1234.56, 1, "en", group=True) == "1,234.6"
    assert i18n.number(-0.25, 2, "tr") == "-0,25" and i18n.number(float("nan"), 1, "tr") == "—"
    assert i18n.date("2026-03-14T10:22:05.120+03:00", "tr") == "14.03.2026 10:22:05 +03:00"
    assert i18n.date("2026-03-14T10:22:05+00:00", "en") == "2026-03-14 10:22:05 UTC"
    assert i18n.date("yesterday", "tr") == "yesterday"
    assert i18n.default_lang({"LANG": "tr_TR.UTF-8"}) == "tr"
    assert i18n.default_lang({"LC_ALL": "de_DE.UTF-8", "LANG": "tr_TR"}) == "en"
    assert i18n.default_lang({}) == "en"
    with pytest.raises(ReportError, match="unknown report language; expected en | tr; found 'fr'"):
        build_report(*make_session(duration_s=4.0), lang="fr")


def test_pdf_bytes_start_as_pdf_and_name_the_session():
    rec, oris, cal = make_session(duration_s=6.0, session="S7-hip")
    pdf = render_pdf(build_report(rec, oris, cal))
    assert pdf[:5] == b"%PDF-" and b"S7-hip" in pdf  # the title in the document info
