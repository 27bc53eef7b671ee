"""The HTML page: content, escaping of hostile input, no paths, no external requests (static and in
headless Chromium), and the PDF read back with poppler.
"""

from __future__ import annotations

import dataclasses
import re
import subprocess
from html.parser import HTMLParser

import numpy as np
import pytest
from report_helpers import CHROMIUM, PDFTOPPM, PDFTOTEXT, make_session, protocol_profile

from omotion.errors import OutputExistsError, ReportError
from omotion.records import QCFinding, QCReport
from omotion.reports import figures as F
from omotion.reports.html import build_report, render_html, scrub_paths, write_html
from omotion.reports.pdf import chromium_args, write_pdf

HOSTILE_SUBJECT = "<script>alert(1)</script>"
HOSTILE_SESSION = '"><img src=x onerror=alert(2)>'
SECRET_DIR = "/home/alice/patients/secret"


@pytest.fixture(scope="module")
def hostile_report():
    rec, oris, cal = make_session(
        subject=HOSTILE_SUBJECT,
        session=HOSTILE_SESSION,
        activity="knee & hip <b>bold</b> 'quoted'",
        source_name=f"{SECRET_DIR}/S01 knee.txt",
        duration_s=12.0,
    )
    qc = QCReport(
        rows_read=rec.qc.rows_read,
        rows_kept=rec.qc.rows_kept,
        findings=rec.qc.findings
        + (
            QCFinding(
                "non_numeric",
                "warning",
                f"{SECRET_DIR}/S01 knee.txt:12: field '<svg onload=alert(3)>'",
                1,
                (12,),
                (10, 11),
            ),
        ),
    )
    rec = dataclasses.replace(rec, qc=qc)
    prov = {
        "omotion_version": "0.1.0",
        "command": f"omotion run {SECRET_DIR}/S01.txt -o C:\\Users\\bob\\out",
        "config_sha256": {"fusion/omotion.toml": "0" * 64},
    }
    rep = build_report(rec, oris, cal, provenance=prov)
    return rep, render_html(rep)


def test_sections_and_numbers_present(hostile_report):
    rep, html = hostile_report
    for text in (
        "Session report",
        "Summary",
        "Data quality",
        "Calibration quality",
        "PASS",
        "Movement",
        "Range of motion",
        "Repetitions on pitch",
        "Errors against truth",
        "Quality flags",
        "Technical appendix",
        "Provenance",
        "OM9-00421",
        "O-Motion 9DOF AHRS",
        "100.00 Hz",
        "madgwick",
        "gaps in the recording",
    ):
        assert text in html, text
    assert html.count("<svg") >= 5  # mag clouds, orientation, comparison, ROM, errors
    # the repetition count and the pitch range appear as computed
    a = rep.analysis
    assert f"Repetitions on pitch: {a.repetitions.count}" in html
    pitch = next(r for r in a.rom if r.axis == "pitch")
    assert f"<td>{pitch.range_deg:.1f}</td>" in html


def test_hostile_strings_are_escaped(hostile_report):
    _, html = hostile_report
    assert HOSTILE_SUBJECT not in html
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html
    assert "<img src=x" not in html and "&lt;img src=x onerror=alert(2)&gt;" in html
    assert "<b>bold</b>" not in html and "knee &amp; hip &lt;b&gt;bold&lt;/b&gt;" in html
    assert "<svg onload" not in html
    assert "<script" not in html.lower()  # the page has no script at all


def test_no_file_system_paths(hostile_report):
    _, html = hostile_report
    assert SECRET_DIR not in html and "/home/" not in html and "C:\\Users" not in html
    assert "S01 knee.txt" in html  # the file name alone is shown
    assert "omotion run S01.txt -o out" in html  # the command line with file names only
    assert "fusion/omotion.toml" in html  # relative config names are kept
    assert not re.search(r"(?<![\w<])/(?:tmp|home|root|work|Users|var)/", html)


class _Refs(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.refs: list[str] = []
        self.tags: set[str] = set()

    def handle_starttag(self, tag, attrs):
        self.tags.add(tag)
        self.refs += [v or "" for k, v in attrs if k in ("src", "href", "xlink:href", "action", "srcset")]


def test_no_external_references(hostile_report):
    _, html = hostile_report
    p = _Refs()
    p.feed(html)
    assert p.refs  # the SVGs reference their own definitions and inline images
    external = [r for r in p.refs if not (r.startswith("#") or r.startswith("data:image/"))]
    assert external == []
    # no script, no stylesheet link, no frame; the hostile <img> stayed text
    assert not p.tags & {"script", "link", "iframe", "object", "embed", "img"}
    assert "@import" not in html and "@font-face" not in html
    urls = re.findall(r"url\(\s*['\"]?([^)'\"]*)", html)
    assert [u for u in urls if not u.startswith("#")] == []  # only the SVGs' own clip paths


def test_scrub_paths():
    s = scrub_paths(
        {
            "cmd": "omotion run /tmp/ab/raw.txt -o ./out/x",
            "k": ["C:\\data\\s1.txt", "~/x/y.csv"],
            "cfg": "fusion/omotion.toml",
            "html": "</script> 10 °/s",
        }
    )
    assert s["cmd"] == "omotion run raw.txt -o x"
    assert s["html"] == "</script> 10 °/s"
    assert s["k"] == ["s1.txt", "y.csv"]
    assert s["cfg"] == "fusion/omotion.toml"


def test_no_truth_gives_between_filter_table():
    rec, oris, cal = make_session(duration_s=8.0)
    rec = dataclasses.replace(rec, truth=None)
    html = render_html(build_report(rec, oris, cal))
    assert "Differences between filters" in html and "Errors against truth" not in html


def test_no_calibration_and_no_magnetometer():
    rec, oris, _ = make_session(duration_s=8.0, with_mag=False)
    o = oris["omotion"]
    e = o.euler_deg.copy()
    e[:, 2] = np.nan
    oris = {"omotion": dataclasses.replace(o, euler_deg=e, heading_available=False)}
    html = render_html(build_report(rec, oris, None, calibration_error="magnetometer samples lie in a plane"))
    assert "FAIL" in html and "magnetometer samples lie in a plane" in html
    assert "no heading (no magnetometer)" in html


def test_table_one_section_for_the_paper_protocol():
    from omotion.conventions import NS_PER_S, quat_from_euler, quat_to_euler
    from omotion.records import Orientation, Truth

    rec, _, cal = make_session(duration_s=10.0, activity="paper protocol", gap_at_s=None)
    t, pitch, bias, rate = protocol_profile(levels=(0, 30, 60, 89), yaw_bias=(0.0, 0.3, 1.5, 9.0))
    n = len(t)
    time_ns = rec.time_ns[0] + (np.arange(n) * (NS_PER_S / rate)).astype(np.int64)
    e = np.column_stack([np.zeros(n), pitch, np.full(n, 10.0)])
    q_true = quat_from_euler(*np.deg2rad(e).T)
    q = quat_from_euler(*np.deg2rad(e + np.column_stack([np.zeros(n), np.zeros(n), bias])).T)
    rec = dataclasses.replace(
        rec,
        time_ns=time_ns,
        acc=np.zeros((n, 3)),
        gyr=np.zeros((n, 3)),
        mag=None,
        truth=Truth(q_true, np.ones(n, bool)),
    )
    o = Orientation("omotion", time_ns, q, np.rad2deg(quat_to_euler(q)), sigma_deg=np.full((n, 3), 0.5))
    rep = build_report(rec, {"omotion": o}, cal)
    assert [round(r.level_deg) for r in rep.analysis.table_one] == [0, 30, 60, 89]
    html = render_html(rep)
    assert "Table I: estimate vs truth per pitch level" in html
    assert "<td>10.30 ± 1.00</td>" in html  # yaw at the 30° level: truth 10 + 0.3, 2σ = 2 × 0.5
    assert "89° *" in html and "ill-conditioned" in html


def test_write_html_refuses_to_overwrite(tmp_path, hostile_report):
    rep, _ = hostile_report
    p = write_html(rep, tmp_path / "r.html")
    with pytest.raises(OutputExistsError, match=r"r.html: output exists; expected a new file or --overwrite"):
        write_html(rep, p)
    write_html(rep, p, overwrite=True)


def test_long_session_is_decimated():
    rec, oris, cal = make_session(duration_s=600.0, rate_hz=100.0, gap_at_s=None)
    rep = build_report(rec, oris, cal)
    svg = F.figure_svg(rep.figures["orientation"])
    # 60 000 samples per line would be megabytes; the envelope keeps it small
    assert len(svg) < 1_500_000
    ax = rep.figures["orientation"].axes[1]
    line = ax.lines[0]
    assert len(line.get_xdata()) == 2 * F.columns_of(ax)  # one min/max pair per pixel column


def test_pdf_engine_and_paper_errors(tmp_path, hostile_report):
    rep, _ = hostile_report
    p = tmp_path / "r.pdf"
    assert write_pdf(rep, p) == "typst"
    assert p.read_bytes()[:5] == b"%PDF-"
    with pytest.raises(ReportError, match="unknown PDF engine"):
        write_pdf(rep, tmp_path / "x.pdf", engine="latex")
    with pytest.raises(ReportError, match="unknown paper size; expected a4 | letter"):
        write_pdf(rep, tmp_path / "x.pdf", paper="a3")
    with pytest.raises(OutputExistsError):
        write_pdf(rep, p)


def _pdftotext(p) -> str:
    return subprocess.run(
        [PDFTOTEXT, "-layout", str(p), "-"], capture_output=True, text=True, check=True
    ).stdout


def test_pdf_read_back_with_poppler(tmp_path, hostile_report):
    if PDFTOTEXT is None or PDFTOPPM is None:
        pytest.skip("poppler-utils (pdftotext, pdftoppm) not installed: PDF read-back skipped")
    rep, html = hostile_report
    p = tmp_path / "r.pdf"
    assert write_pdf(rep, p) == "typst"
    text = _pdftotext(p)
    for needle in (
        "PASS",
        "Range of motion",
        "madgwick",
        "OM9-00421",
        "gaps in the recording",
        "<script>alert(1)</script>",
    ):
        assert needle in text, needle  # the hostile subject shows as text, harmlessly
    assert SECRET_DIR not in text
    a = rep.analysis
    assert f"{next(r for r in a.rom if r.axis == 'pitch').range_deg:.1f}" in text
    subprocess.run(
        [PDFTOPPM, "-r", "40", "-png", "-f", "1", "-l", "1", str(p), str(tmp_path / "page")],
        check=True,
        capture_output=True,
    )
    png = next(tmp_path.glob("page*.png"))
    _assert_not_blank(png)


def _assert_not_blank(png) -> None:
    from PIL import Image

    im = np.asarray(Image.open(png).convert("L"), dtype=float)
    assert im.std() > 5.0, "rendered page is blank"
    assert (im < 128).mean() > 0.002, "rendered page has almost no ink"


@pytest.mark.browser
def test_html_in_headless_chromium(tmp_path, hostile_report):
    if CHROMIUM is None:
        pytest.skip("chromium not installed (Debian: apt-get install chromium): browser tests skipped")
    pytest.importorskip("tornado", reason="tornado (with dask.distributed) needed for the DevTools client")
    from report_cdp import load_page

    _, html = hostile_report
    page = tmp_path / "report.html"
    page.write_text(html, encoding="utf-8")
    res = load_page(CHROMIUM, page)
    assert res.loaded, "the page never finished loading"
    assert res.requests and res.requests[0] == page.resolve().as_uri()
    # every other request is the page's own inline data (rasterised magnetometer clouds)
    assert [u for u in res.requests[1:] if not u.startswith("data:")] == []
    assert [c for c in res.console if c[0] in ("error", "warning", "assert")] == []
    assert res.exceptions == []
    shot = tmp_path / "shot.png"
    subprocess.run(
        [
            *chromium_args(CHROMIUM, str(tmp_path / "profile")),
            "--window-size=1100,1600",
            f"--screenshot={shot}",
            page.as_uri(),
        ],
        capture_output=True,
        timeout=120,
        check=False,
    )
    assert shot.is_file(), "chromium wrote no screenshot"
    _assert_not_blank(shot)


@pytest.mark.browser
def test_devtools_client_sees_bad_pages(tmp_path):
    """The browser check can fail: a page with an external image and a script error is caught."""
    if CHROMIUM is None:
        pytest.skip("chromium not installed: browser tests skipped")
    pytest.importorskip("tornado", reason="tornado needed for the DevTools client")
    from report_cdp import load_page

    page = tmp_path / "bad.html"
    page.write_text(
        '<html><body><img src="http://example.invalid/x.png">'
        '<script>console.error("boom"); throw new Error("bad")</script></body></html>'
    )
    res = load_page(CHROMIUM, page, settle_s=0.5)
    assert "http://example.invalid/x.png" in res.requests
    assert ("error", "boom") in res.console
    assert res.exceptions


def _data_dir():
    import os
    from pathlib import Path

    env = os.environ.get("OMOTION_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2] / ".." / "shared" / "data"


@pytest.mark.dataset
def test_report_of_a_broad_trial():
    """A real recording with optical truth: the error table is filled from BROAD's movement phase."""
    trial = _data_dir() / "broad" / "data_hdf5" / "02_undisturbed_slow_rotation_B.hdf5"
    if not trial.is_file():
        pytest.skip(f"BROAD data not found at {trial}: dataset tests skipped")
    pytest.importorskip("omotion.fusion.api", reason="fusion stage not in the tree yet")
    from omotion.fusion import fuse
    from omotion.ingest.broad import read_broad

    rec = read_broad(trial)
    o = fuse(rec, None, filter="paper")
    rep = build_report(rec, {"paper": o}, None)
    (tab,) = rep.analysis.errors
    assert tab.truth_source != "simulator"
    assert 0 < tab.n_samples < len(rec)  # the movement phase, NaN truth left out
    # a slow undisturbed rotation: an orientation filter is within a few degrees of the optical truth
    assert np.isfinite(tab.row("inclination").rmse_deg) and tab.row("inclination").rmse_deg < 10.0
    html = render_html(rep)
    assert "Errors against truth" in html and trial.name in html and str(trial.parent) not in html


def test_report_topics_are_the_schema_topics():
    """The report's topic list names the schema's topics (a renamed topic would otherwise be skipped)."""
    from omotion.mcap import schemas
    from omotion.reports.html import REPORT_TOPICS

    assert set(REPORT_TOPICS) == {
        schemas.TOPIC_IMU,
        schemas.TOPIC_MAG,
        schemas.TOPIC_TRUTH,
        schemas.ORIENTATION_PREFIX,
    }
