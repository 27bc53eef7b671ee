"""The study report (study.html and study.pdf from one model): a small simulated study of 3 subjects × 2-3
sessions on different dates (time zones mixed), one hostile subject name, one corrupt session.

Read back with poppler: the sessions table of the PDF has the numbers of study.csv, the per-subject trend
tables too; tagged, fonts embedded, pages inked, every figure's alt text in both outputs; Turkish with
decimal commas and Turkish dates; the failed session in the table with its reason. The sessions run once
(no PDFs: `omotion batch` writing study.pdf itself is tested in test_study_cli.py); the study report is
then built from their results in both languages, as `run_study` does.
"""

from __future__ import annotations

import csv
import dataclasses
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from report_helpers import pdf_alts as _pdf_alts

pytest.importorskip("omotion.fusion.api", reason="fusion stage not in the tree yet")

from omotion.batch import RunOptions, SessionResult, run_study  # noqa: E402
from omotion.errors import ReportError  # noqa: E402
from omotion.ingest.rawwrite import write_raw  # noqa: E402
from omotion.reports import i18n  # noqa: E402
from omotion.reports import study as S  # noqa: E402
from omotion.simulation import save_truth, simulate  # noqa: E402

PDFTOTEXT, PDFTOPPM, PDFINFO, PDFFONTS = (
    shutil.which(x) for x in ("pdftotext", "pdftoppm", "pdfinfo", "pdffonts")
)
needs_poppler = pytest.mark.skipif(
    None in (PDFTOTEXT, PDFTOPPM, PDFINFO, PDFFONTS),
    reason="poppler-utils (pdftotext, pdftoppm, pdfinfo, pdffonts) not installed: PDF read-back skipped",
)
#: Typst markup metacharacters and a would-be Typst command in a subject; a bidi override in an activity.
TYPST_HOSTILE = "S#1 $x^2$ *b* _u_ @ref <lab> \\ ] } ~ `c` // #set page(height: 2cm)"
BIDI_HOSTILE = "fw\u202egnp.exe"
#: subject folder, subject, motion, start times (offsets mixed: S03's are UTC)
PLAN = (
    (
        "A",
        "S01",
        "knee-flexion",
        ("2026-03-10T10:00:00+03:00", "2026-03-17T10:30:00+03:00", "2026-03-31T09:00:00+03:00"),
    ),
    ("B", TYPST_HOSTILE, "arm-raise", ("2026-04-02T14:00:00+03:00", "2026-04-09T14:00:00+03:00")),
    # listed out of date order: the trend sorts by date, the table keeps the study's order
    ("C", "S03", "knee-flexion", ("2026-03-20T08:00:00+00:00", "2026-03-12T08:00:00+00:00")),
)
N_OK = sum(len(p[3]) for p in PLAN)
GENERATED = "2026-12-16T20:00+00:00"


def _run(*cmd: str | Path) -> str:
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, check=True).stdout


def _flat(text: str) -> str:
    return " ".join(text.split())


def make_study(root: Path) -> Path:
    """The study folder: one subfolder per subject, raw exports with truth sidecars, one corrupt export."""
    study = root / "study"
    seed = 0
    for folder, subject, motion, dates in PLAN:
        (study / folder).mkdir(parents=True)
        for i, when in enumerate(dates):
            seed += 1
            rec = simulate(
                motion,
                duration_s=10.0,
                sample_rate_hz=50.0,
                seed=seed,
                subject=subject,
                session=f"{folder}{i}-{motion}",
                start_time=when,
            )
            if folder == "B":
                rec = dataclasses.replace(rec, info=dataclasses.replace(rec.info, activity=BIDI_HOSTILE))
            save_truth(rec, write_raw(rec, study / folder / f"{folder.lower()}{i}.txt"))
    (study / "C" / "c9-broken.txt").write_text(
        "# omotion_format: 1\n# session: broken\ntime_ms,acc_x\nnot,a,number\n", encoding="utf-8"
    )
    return study


@pytest.fixture(scope="module")
def frozen_configs(tmp_path_factory):
    """A private copy of configs/ (the rerun key hashes them; see tests/test_batch.py) and a private
    calibration store.
    """
    from omotion.config import config_dir

    d = tmp_path_factory.mktemp("configs") / "configs"
    if config_dir().is_dir():
        shutil.copytree(config_dir(), d)
    else:
        d.mkdir()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("OMOTION_CONFIG_DIR", str(d))
        # the device calibration store in tmp too: no store of another run is reused, none is left behind
        mp.setenv("OMOTION_CALIBRATION_STORE", str(d.parent / "store"))
        yield d


@pytest.fixture(scope="module")
def ran(tmp_path_factory, frozen_configs):
    """The study's sessions, run once (no PDFs): (output folder, StudyResult)."""
    root = tmp_path_factory.mktemp("study")
    out = root / "out"
    res = run_study(make_study(root), out, jobs=2, options=RunOptions(filters=("paper",), pdf=False))
    assert res.n_ok == N_OK and res.n_failed == 1, [s.error for s in res.sessions]
    assert res.study_pdf is None  # no PDFs asked for: none written, the study's either
    return out, res


@pytest.fixture(scope="module", params=["en", "tr"])
def made(request, ran, tmp_path_factory):
    """study.html and study.pdf in one language, from the run's results: (lang, report, html, pdf)."""
    out, res = ran
    lang = request.param
    d = tmp_path_factory.mktemp(f"study-{lang}")
    rep = S.build_study_report(
        res.sessions, study_name="knee study", out_dir=out, lang=lang, generated=GENERATED
    )
    html = S.write_study_html(rep, d / "study.html")
    pdf = S.write_study_pdf(rep, d / "study.pdf")
    return lang, rep, html, pdf


def _csv_rows(out: Path) -> list[dict[str, str]]:
    lines = [
        ln for ln in (out / "study.csv").read_text(encoding="utf-8").splitlines() if not ln.startswith("#")
    ]
    return list(csv.DictReader(lines))


def _csv_metrics(out: Path) -> dict[str, dict[str, str]]:
    """input name → {metric: value} of study.csv."""
    m: dict[str, dict[str, str]] = {}
    for r in _csv_rows(out):
        m.setdefault(r["input"], {})[r["metric"]] = r["value"]
    return m


def _num(value: str, lang: str, digits: int = 1) -> str:
    return i18n.number(float(value), digits, lang)


class _Page(HTMLParser):
    """The figures' aria-labels, whether every <svg> sits in a role=img element, and the text."""

    def __init__(self) -> None:
        super().__init__()
        self.alts: list[str] = []
        self.svgs = 0
        self.svg_in_img = 0
        self._img_depth: list[int] = []
        self._depth = 0
        self.text: list[str] = []

    def handle_starttag(self, tag, attrs):
        self._depth += 1
        a = dict(attrs)
        if a.get("role") == "img":
            self.alts.append(a.get("aria-label") or "")
            self._img_depth.append(self._depth)
        if tag == "svg":
            self.svgs += 1
            self.svg_in_img += bool(self._img_depth)

    def handle_endtag(self, tag):
        if self._img_depth and self._img_depth[-1] == self._depth:
            self._img_depth.pop()
        self._depth -= 1

    def handle_data(self, data):
        self.text.append(data)


# ---------------------------------------------------------------------------------------------- the PDF


@needs_poppler
def test_pdf_sessions_table_has_the_numbers_of_study_csv(ran, made):
    out, res = ran
    lang, rep, _, pdf = made
    layout = _run(PDFTOTEXT, "-layout", pdf, "-")
    metrics = _csv_metrics(out)
    at = []
    for s in res.sessions:
        if not s.ok:
            continue
        m = metrics[s.input_name]
        axis = m["main_axis"]
        cells = [
            _num(m[f"rom_{axis}_range"], lang),
            m["repetitions"],
            _num(m["repetition_peak_rate_max"], lang),
        ]
        # the row's last cells in order (left cells wrap inside their columns, so the input name may be
        # lines above them)
        hit = re.search(
            rf"{re.escape(s.input_name)}[\s\S]{{0,600}}?\s{axis}\s+" + r"\s+".join(map(re.escape, cells)),
            layout,
        )
        assert hit, f"row of {s.input_name} with {cells} not in the PDF:\n{layout[:3000]}"
        at.append(hit.start())
    assert len(at) == N_OK and at == sorted(at)  # the study's order
    # the per-subject tables: every angle's range of every session, in the trend's (date) order
    checked = 0
    for t in rep.model.trends:
        for r in t.rows:
            m = metrics[r.input_name]
            vals = [_num(m[f"rom_{a}_range"], lang) for a in t.angles]
            assert re.search(re.escape(r.session) + r"\s+" + r"\s+".join(map(re.escape, vals)), layout), (
                r.session,
                vals,
            )
            checked += 1
    assert checked == N_OK


@needs_poppler
def test_pdf_is_tagged_with_embedded_fonts_inked_pages_and_a_footer(made, tmp_path):
    lang, _, _, pdf = made
    info = _run(PDFINFO, pdf)
    assert re.search(r"^Tagged:\s+yes", info, re.M), info
    assert re.search(r"^Page size:.*\(A4\)", info, re.M), info
    title = "Study report: knee study" if lang == "en" else "Çalışma raporu: knee study"
    assert re.search(rf"^Title:\s+{title}$", info, re.M), info
    assert f"/Lang({lang})" in pdf.read_bytes().decode("latin-1")
    fonts = _run(PDFFONTS, pdf).splitlines()[2:]
    assert fonts
    for line in fonts:  # name type encoding emb sub uni ...
        assert line.split()[-5] == "yes", f"font not embedded: {line}"
    pages = int(re.search(r"^Pages:\s+(\d+)", info, re.M).group(1))
    assert pages >= 2
    page = "page" if lang == "en" else "sayfa"
    for k in range(1, pages + 1):  # every page names the study and its number
        text = _run(PDFTOTEXT, "-f", str(k), "-l", str(k), pdf, "-")
        assert "knee study" in text and f"{page} {k} / {pages}" in text, text[-300:]
    subprocess.run([PDFTOPPM, "-r", "30", "-png", pdf, tmp_path / "p"], check=True, capture_output=True)
    from PIL import Image

    pngs = sorted(tmp_path.glob("p*.png"))
    assert len(pngs) == pages
    for png in pngs:
        im = np.asarray(Image.open(png).convert("L"), dtype=float)
        assert (im < 128).mean() > 0.002, f"{png.name} is blank"


@needs_poppler
def test_every_figure_has_alt_text_in_both_outputs(made):
    lang, rep, html, pdf = made
    p = _Page()
    p.feed(html.read_text(encoding="utf-8"))
    n = len(PLAN)
    assert len(rep.model.trends) == n and p.svgs == n and p.svg_in_img == n and len(p.alts) == n
    assert all(len(a) > 60 for a in p.alts), p.alts
    assert set(p.alts) <= _pdf_alts(pdf.read_bytes())
    # the alt text says the numbers: S01's first and last roll range, in the language's format
    s01 = next(t for t in rep.model.trends if t.subject == "S01")
    first, last = (i18n.number(r.rom("roll"), 1, lang) for r in (s01.rows[0], s01.rows[-1]))
    alt = next(a for a in p.alts if "S01" in a)
    assert f"{first}°" in alt and f"{last}°" in alt, alt


@needs_poppler
def test_hostile_subject_strings_come_out_as_text(made):
    _, _, html, pdf = made
    flat = _flat(_run(PDFTOTEXT, pdf, "-"))
    assert _flat(TYPST_HOSTILE) in flat  # the subject heading: not read as markup, '#set' words and all
    assert "fw<U+202E>gnp.exe" in flat and "\u202e" not in flat
    info = _run(PDFINFO, pdf)
    assert re.search(r"^Page size:.*\(A4\)", info, re.M)  # '#set page(height: 2cm)' did nothing
    text = html.read_text(encoding="utf-8")
    assert "S#1 $x^2$ *b* _u_ @ref &lt;lab&gt;" in text and "<lab>" not in text
    assert "fw&lt;U+202E&gt;gnp.exe" in text and "\u202e" not in text


@needs_poppler
def test_failed_session_is_in_the_table_with_its_reason(ran, made):
    out, res = ran
    lang, _, html, pdf = made
    bad = next(s for s in res.sessions if not s.ok)
    assert bad.input_name == "C/c9-broken.txt" and "missing acc columns" in bad.error
    reason = ("reason: " if lang == "en" else "neden: ") + "c9-broken.txt:3: missing acc columns"
    flat = _flat(_run(PDFTOTEXT, pdf, "-"))
    assert reason in flat
    layout = _run(PDFTOTEXT, "-layout", pdf, "-")
    failed = "failed" if lang == "en" else "başarısız"
    assert re.search(rf"C/c9-[\s\S]{{0,300}}?{failed}\s+{re.escape(reason)}", layout), layout[
        layout.find("c9-broken") - 200 :
    ][:1500]
    text = html.read_text(encoding="utf-8")
    assert re.search(rf'<td class="reason" colspan="6">{re.escape(reason)}', text)
    assert str(out) not in text and str(out) not in flat  # file names, no local paths
    assert [r["status"] for r in _csv_rows(out) if r["input"] == bad.input_name] == ["failed"]


@needs_poppler
def test_turkish_has_decimal_commas_and_turkish_dates(ran, made):
    out, res = ran
    lang, _, html, pdf = made
    metrics = _csv_metrics(out)
    s = next(x for x in res.sessions if x.input_name == "A/a0.txt")
    v = float(metrics[s.input_name][f"rom_{metrics[s.input_name]['main_axis']}_range"])
    text = html.read_text(encoding="utf-8")
    flat = _flat(_run(PDFTOTEXT, pdf, "-"))
    if lang == "tr":
        comma = f"{v:.1f}".replace(".", ",")
        assert f'<td class="n">{comma}</td>' in text and comma in flat
        assert f'<td class="n">{v:.1f}</td>' not in text
        assert '<html lang="tr">' in text and "Seanslar" in text and "Seanslar" in flat
        assert "10.03.2026 10:00:00 +03:00" in text and "10.03.2026" in flat
        assert "GEÇTİ" in text or "BAŞARISIZ" in text or "UYARI" in text
    else:
        assert f'<td class="n">{v:.1f}</td>' in text and f"{v:.1f}" in flat
        assert '<html lang="en">' in text and "Sessions" in flat
        assert "2026-03-10 10:00:00 +03:00" in text and "2026-03-10" in flat


def test_html_and_pdf_show_the_same_session_cells(made):
    """One model: every cell string of the sessions table is in both outputs."""
    lang, rep, html, pdf = made
    if PDFTOTEXT is None:
        pytest.skip("pdftotext not installed")
    text = html.read_text(encoding="utf-8")
    flat = _flat(_run(PDFTOTEXT, pdf, "-"))
    for r in rep.context["rows"]:
        for k in ("range", "reps", "rate") if r["ok"] else ("reason",):
            assert r[k] in flat, (k, r[k])
            assert f">{r[k]}<" in text, (k, r[k])


# ---------------------------------------------------------------------------------------------- the model


def _result(name: str, subject: str, when: str, rom: dict[str, float], **kw) -> SessionResult:
    metrics = [(f"rom_{a}_range", v, "deg") for a, v in rom.items()]
    metrics += [("main_axis", next(iter(rom)), ""), ("repetitions", 3, "count")]
    metrics += [("repetition_peak_rate_max", 51.26, "deg/s")]
    return SessionResult(
        input_name=name,
        out_dir=f"/o/{name}",
        status="ok",
        subject=subject,
        session=name,
        start_time=when,
        verdict="pass",
        metrics=tuple(metrics),
        **kw,
    )


def test_trend_in_date_order_across_time_zones_and_the_table_in_study_order():
    rs = [
        # 23:30 at -05:00 is 04:30 UTC on the 11th: after 02:00 at +03:00 on the 11th (23:00 UTC on the 10th)
        _result("late", "P1", "2026-03-10T23:30:00-05:00", {"knee_flexion": 80.0, "roll": 5.0}),
        _result("early", "P1", "2026-03-11T02:00:00+03:00", {"knee_flexion": 70.0}),
        _result("other", "P0", "2026-03-01T09:00:00+01:00", {"roll": 12.5}),
    ]
    m = S.build_study(rs, study_name="s", generated=GENERATED)
    assert [r.input_name for r in m.rows] == ["late", "early", "other"]
    assert [t.subject for t in m.trends] == ["P0", "P1"]
    p1 = m.trends[1]
    assert [r.input_name for r in p1.rows] == ["early", "late"] and p1.dated
    assert p1.angles == ("knee_flexion", "roll")  # an anatomical angle's metric name keeps its underscore
    assert np.isnan(p1.rows[0].rom("roll")) and p1.rows[1].rom("roll") == 5.0
    ctx = S.study_context(m, "tr")
    assert ctx["rows"][0]["range"] == "80,0" and ctx["rows"][0]["rate"] == "51,3"
    assert ctx["trends"][1]["rows"][0][-1] == "—"  # the angle the session did not have
    assert "14:00" not in ctx["text"]["generated"] and "16.12.2026" in ctx["text"]["generated"]


def test_undated_sessions_are_drawn_in_order_and_said_so():
    rs = [
        _result("b", "P", "", {"roll": 10.0}),
        _result("a", "P", "2026-03-02T10:00:00+00:00", {"roll": 20.0}),
    ]
    rep = S.build_study_report(rs, lang="en", generated=GENERATED)
    t = rep.model.trends[0]
    assert not t.dated and [r.input_name for r in t.rows] == ["a", "b"]  # dated first, undated last
    assert "not every session has a date" in rep.context["trends"][0]["caption"]
    assert "no date" in rep.context["trends"][0]["alt"]
    assert "<svg" in rep.svgs()["trend-0"]


def test_a_study_with_no_successful_session_still_renders(tmp_path):
    bad = SessionResult(input_name="x.txt", out_dir="/o/x", status="failed", error="x.txt: input not found")
    rep = S.build_study_report([bad], study_name="empty", lang="tr", generated=GENERATED)
    assert rep.model.trends == () and rep.model.n_failed == 1 and rep.figures == {}
    text = S.render_study_html(rep)
    assert "Başarılı seans yok." in text and "neden: x.txt: input not found" in text
    pdf = S.render_study_pdf(rep, paper="letter")
    assert pdf.startswith(b"%PDF-")


def test_a_missing_catalog_key_fails_with_its_name(monkeypatch):
    broken = dict(i18n.CATALOG["tr"])
    del broken["study_reason"]
    monkeypatch.setitem(i18n.CATALOG, "tr", broken)
    bad = SessionResult(input_name="x.txt", out_dir="/o/x", status="failed", error="boom")
    with pytest.raises(ReportError, match="study_reason"):
        S.build_study_report([bad], lang="tr")
    # a key only the templates use: both renderings fail, naming it
    rep = S.build_study_report([bad], lang="en", generated=GENERATED)
    L = {k: v for k, v in rep.context["L"].items() if k != "study_sec_sessions"}
    rep = dataclasses.replace(rep, context={**rep.context, "L": L})
    with pytest.raises(ReportError, match="study_sec_sessions"):
        S.render_study_html(rep)
    with pytest.raises(ReportError, match="study_sec_sessions"):
        S.render_study_pdf(rep)


def test_study_templates_use_only_catalog_keys():
    tdir = Path(i18n.__file__).with_name("templates")
    used = set()
    for name in ("study.html.j2", "study.typ"):
        used |= set(re.findall(r"\bL\.([a-z_0-9]+)", (tdir / name).read_text(encoding="utf-8")))
    assert {"study_title", "study_sec_sessions", "study_col_input"} <= used
    assert used <= set(i18n.CATALOG["en"]) and used <= set(i18n.CATALOG["tr"]), used - set(i18n.CATALOG["en"])


def test_unknown_language_and_paper_are_refused():
    with pytest.raises(ReportError, match="unknown report language.*expected en | tr.*found 'de'"):
        S.build_study_report([], lang="de")
    rep = S.build_study_report([], lang="en")
    with pytest.raises(ReportError, match="unknown paper size.*found 'a5'"):
        S.render_study_pdf(rep, paper="a5")


def test_trend_figure_is_the_report_canvas_with_a_line_and_markers_per_angle():
    """The trend figure is drawn by the session report's own SVG canvas (no matplotlib): one line per
    angle with its marker on every measured session (a NaN session left out of that line), one tick
    per session at its day on a true time axis (same-day sessions labelled once), the labels turned
    30°, the legend beside the axes, decimal commas in Turkish; and it is well-formed SVG.
    """
    import datetime as dt
    import xml.etree.ElementTree as ET

    from omotion.reports.study_figures import TREND_COLOURS, TREND_MARKERS, rom_trend_figure
    from omotion.reports.svgplot import Figure

    tz = dt.timezone(dt.timedelta(hours=3))
    dates = [dt.datetime(2026, 3, d, 10, tzinfo=tz) for d in (3, 10, 10, 31)]
    ticks = ["2026-03-03", "2026-03-10", "2026-03-10", "2026-03-31"]
    series = {"roll": [4.1, 4.35, float("nan"), 4.6], "pitch": [4.0, 4.25, 4.3, 4.8]}
    for comma in (False, True):
        fig = rom_trend_figure(
            ticks, series, dates=dates, xlabel="date", ylabel="range", decimal_comma=comma, name="trend-3"
        )
        assert isinstance(fig, Figure)
        (ax,) = fig.axes
        assert [len(ln.x) for ln in ax.lines] == [3, 4]  # roll's NaN session not drawn
        assert all(ln.with_line and ln.marker for ln in ax.lines)
        assert [ln.marker for ln in ax.lines] == list(TREND_MARKERS[:2])
        # days from the epoch (07:00 UTC): the gaps to scale, 3-03 → 3-10 seven days
        xs = ax.xticks_fixed[0]
        assert xs[1] - xs[0] == pytest.approx(7.0) and xs[1] == xs[2] and xs[3] - xs[0] == pytest.approx(28.0)
        assert ax.xticks_fixed[1] == ["2026-03-03", "2026-03-10", "", "2026-03-31"]
        svg = fig.svg()
        root = ET.fromstring(svg)
        assert root.tag.endswith("svg") and 'id="trend-3-ax0-clip"' in svg
        for colour in TREND_COLOURS[:2]:
            assert f'stroke="{colour}"' in svg and f'fill="{colour}"' in svg  # line and markers
        texts = [t.text for t in fig.texts()]
        assert {"roll", "pitch", "date", "range", "2026-03-31"} <= set(texts)
        rotated = [t for t in fig.texts() if t.text.startswith("2026")]
        assert rotated and all(t.rotation == -30.0 and t.ha == "right" for t in rotated)
        yticks = [t.text for t in fig.texts() if re.fullmatch(r"\d[\d.,]*", t.text)]
        assert len(yticks) >= 3 and all(("," if comma else ".") in y for y in yticks), yticks
        assert not any(("." if comma else ",") in y for y in yticks), yticks


def test_study_files_import_no_matplotlib(tmp_path):
    """study.html with its trend figures, written in a fresh process, imports no matplotlib (its import
    and SVG writer were ~2 CPU-s of a parallel study's tail, with both workers idle).
    """
    import json
    import sys

    code = (
        "import json, sys\n"
        "from omotion.batch import SessionResult\n"
        "from omotion.reports import study as S\n"
        "m = [('rom_roll_range', 90.0, 'deg'), ('main_axis', 'roll', ''), ('repetitions', 3, 'count')]\n"
        "rs = [SessionResult(input_name=f's{i}', out_dir='/o', status='ok', subject='P', session=f's{i}',\n"
        "      start_time=f'2026-03-0{i + 1}T10:00:00+03:00', verdict='pass', metrics=tuple(m))\n"
        "      for i in range(3)]\n"
        "rep = S.build_study_report(rs, study_name='x', lang='tr')\n"
        "p = S.write_study_html(rep, sys.argv[1])\n"
        "print(json.dumps(sorted(k for k in sys.modules if k.startswith('matplotlib'))[:3]))\n"
    )
    out = tmp_path / "study.html"
    p = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert json.loads(p.stdout) == []
    assert out.read_text(encoding="utf-8").count("<svg") == 1
