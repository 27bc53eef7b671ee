"""Strings made safe for display (issue 16): bidi and invisible characters shown as <U+XXXX> in the
HTML, PDF text and CSV outputs through one helper; no silent cut of a user string; Chromium keeps out of
the user's home.
"""

from __future__ import annotations

import csv
import dataclasses
import io
from html.parser import HTMLParser

import pytest
from markupsafe import Markup
from report_helpers import make_session

from omotion.batch import SessionResult, study_csv_text
from omotion.reports._text import display_safe, display_safe_all, shorten, spreadsheet_safe
from omotion.reports.figures import safe_label
from omotion.reports.html import build_report, render_html
from omotion.reports.pdf import typst_inputs
from omotion.reports.study import build_study_report, render_study_html, study_typst_inputs

BIDI = [
    "\u202a",
    "\u202b",
    "\u202c",
    "\u202d",
    "\u202e",
    "\u2066",
    "\u2067",
    "\u2068",
    "\u2069",
    "\u200e",
    "\u200f",
    "\u061c",
]
INVISIBLE = ["\u200b", "\ufeff", "\u00ad", "\u2028", "\u0007", "\u001b", "\u0085", "\u3164", "\ue000"]


@pytest.mark.parametrize("ch", BIDI + INVISIBLE)
def test_each_hidden_character_is_shown_escaped(ch):
    assert display_safe(f"a{ch}b") == f"a<U+{ord(ch):04X}>b"


def test_ordinary_text_is_unchanged():
    for s in ["S012-knee-01", "Öğrenci-Şule", "diz bükme, oturarak (ığüşöç)", "10 °/s ± 2σ", "日本語", "شيء"]:
        assert display_safe(s) == s
    assert display_safe(3.5) == 3.5
    m = Markup("<svg>\u202e</svg>")  # rendered markup (a figure) is not user text
    assert display_safe_all({"f": m})["f"] is m
    assert display_safe_all({"k\u202e": ["x\u200by", ("z",)]}) == {"k<U+202E>": ["x<U+200B>y", ("z",)]}


def test_the_rlo_example_of_the_issue():
    assert display_safe("fw\u202egnp.exe") == "fw<U+202E>gnp.exe"


class _Text(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.parts: list[str] = []

    def handle_data(self, data):
        self.parts.append(data)


@pytest.fixture(scope="module")
def bidi_report():
    rec, oris, cal = make_session(
        subject="fw\u202egnp.exe",
        session="S1\u2066-x\u2069",
        activity="knee\u200bflexion\u00ad",
        duration_s=8.0,
    )
    info = dataclasses.replace(rec.info, device="O-Motion\u200f", serial="OM9\u061c-1")
    rec = dataclasses.replace(rec, info=info)
    rep = build_report(rec, oris, cal)
    return rep, render_html(rep)


def test_bidi_strings_through_the_html_report(bidi_report):
    _, html = bidi_report
    for ch in BIDI + ["\u200b", "\u00ad"]:
        assert ch not in html, f"U+{ord(ch):04X} reached the page"
    p = _Text()
    p.feed(html)
    text = " ".join(p.parts)  # what a reader sees (entities decoded)
    assert "fw<U+202E>gnp.exe" in text
    assert "S1<U+2066>-x<U+2069>" in text
    assert "knee<U+200B>flexion<U+00AD>" in text
    assert "O-Motion<U+200F>" in text and "OM9<U+061C>-1" in text
    assert "&lt;U+202E&gt;" in html  # escaped by the template engine as any other text


def test_bidi_strings_in_the_pdf_text(bidi_report):
    import json

    rep, _ = bidi_report
    text = json.loads(typst_inputs(rep)["data"])["h"]["subject"]  # what the Typst template shows
    assert "\u202e" not in text and text == "fw<U+202E>gnp.exe"


def test_bidi_strings_in_the_study_csv_and_html():
    r = SessionResult(
        input_name="a\u202etxt.exe",
        out_dir="x",
        status="failed",
        error="bad \u2067thing",
        subject="S\u200b1",
        session="s\u202d",
        activity="act",
    )
    text = study_csv_text([r], study_name="st\u202e")
    _, row = list(csv.reader(io.StringIO("\n".join(x for x in text.splitlines() if not x.startswith("#")))))
    assert "\u202e" not in text and "\u2067" not in text and "\u200b" not in text
    assert "# study: st<U+202E>" in text
    assert row[:3] == ["a<U+202E>txt.exe", "S<U+200B>1", "s<U+202D>"] and row[-1] == "bad <U+2067>thing"
    rep = build_study_report([r], study_name="st\u202e", generated="2026-03-14T10:00+00:00")
    html = render_study_html(rep)
    data = study_typst_inputs(rep)["data"]  # what the study PDF shows
    assert "\u202e" not in data and "\u2067" not in data and "st<U+202E>" in data
    assert "\u202e" not in html and "\u2067" not in html and "st&lt;U+202E&gt;" in html
    assert "a&lt;U+202E&gt;txt.exe" in html and "bad &lt;U+2067&gt;thing" in html


@pytest.mark.parametrize("start", ["=", "+", "-", "@", "\t", "\r"])
def test_study_csv_cells_never_start_a_formula(start):
    """A subject, session, activity, input name, error or note that a spreadsheet would run as a
    formula (OWASP CSV injection) is written with a leading quote; numbers as text stay numbers.
    """
    evil = start + 'HYPERLINK("http://x.invalid","open")'
    ok = SessionResult(evil, "", "ok", subject=evil, session=evil, activity=evil, notes=(evil,))
    ok = dataclasses.replace(ok, metrics=(("rom_roll_range", 42.5, "deg"), ("label", "-1.5", "")))
    bad = SessionResult("b.txt", "", "failed", error=evil, subject="-2")
    rows = [r for r in csv.reader(io.StringIO(study_csv_text([ok, bad]))) if r and not r[0].startswith("#")]
    header, cells = rows[0], [c for row in rows[1:] for c in row]
    assert header[0] == "input"
    for c in cells:
        assert not c.startswith(("=", "+", "@", "\t", "\r")), c
        assert not c.startswith("-") or c in ("-1.5", "-2"), c
    # a tab or CR is already shown as <U+0009>/<U+000D> (display_safe): nothing left to quote
    want = "'" + evil if start in "=+-@" else f"<U+{ord(start):04X}>" + evil[1:]
    # ok: 3 rows (2 metrics, 1 note) x 4 text cells, + the note; bad: its error
    assert cells.count(want) == 14 and "-1.5" in cells and "-2" in cells
    assert spreadsheet_safe(evil) == want and spreadsheet_safe(3.0) == 3.0


def test_figure_labels_cut_with_an_ellipsis():
    long = "S012-knee-flexion-session-with-a-long-name"
    assert safe_label(long, 24) == long[:23] + "…" and len(safe_label(long, 24)) == 24
    assert safe_label("short", 24) == "short"
    assert shorten("abc", 3) == "abc" and shorten("abcd", 3) == "ab…"


def test_a_path_inside_a_header_field_is_cut_visibly():
    rec, oris, cal = make_session(subject="/home/alice/S012", duration_s=8.0)
    html = render_html(build_report(rec, oris, cal))
    assert "/home/alice" not in html and "…/S012" in html
