"""`omotion batch --lang tr --paper letter` as a process with no browser on PATH: study.pdf written beside
study.html, both and the session reports in Turkish, on US Letter; the language is part of the rerun key;
bad values refused with their name.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("omotion.fusion.api", reason="fusion stage not in the tree yet")

from omotion.batch import RunOptions  # noqa: E402
from omotion.cli import options as cli_options  # noqa: E402
from omotion.errors import BatchError  # noqa: E402
from omotion.ingest.rawwrite import write_raw  # noqa: E402
from omotion.reports import i18n  # noqa: E402
from omotion.simulation import save_truth, simulate  # noqa: E402

PDFTOTEXT, PDFINFO = shutil.which("pdftotext"), shutil.which("pdfinfo")
needs_poppler = pytest.mark.skipif(
    None in (PDFTOTEXT, PDFINFO),
    reason="poppler-utils (pdftotext, pdfinfo) not installed: PDF read-back skipped",
)


def _omotion_bin() -> Path:
    exe = Path(sys.executable).with_name("omotion")
    if not exe.is_file():
        pytest.skip(f"no omotion entry point beside {sys.executable}")
    return exe


def _env(tmp: Path) -> dict[str, str]:
    """No browser on PATH (an empty folder), home and configs in tmp."""
    from omotion.config import config_dir

    empty, home, configs = tmp / "empty-bin", tmp / "home", tmp / "configs"
    empty.mkdir()
    home.mkdir()
    shutil.copytree(config_dir(), configs)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMOTION_CHROMIUM", "LC_", "LANG"))}
    env.update(PATH=str(empty), HOME=str(home), OMOTION_CONFIG_DIR=str(configs))
    env["PYTHONPATH"] = os.pathsep.join(sys.path)
    return env


def _batch(*args: str | Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(_omotion_bin()), "batch", *map(str, args)], capture_output=True, text=True, env=env, timeout=900
    )


@pytest.fixture(scope="module")
def tr_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    study = d / "study"
    study.mkdir()
    for i, when in enumerate(("2026-05-04T09:00:00+03:00", "2026-05-18T09:15:00+03:00")):
        rec = simulate(
            "knee-flexion", duration_s=10.0, sample_rate_hz=50.0, seed=11 + i, subject="K01", start_time=when
        )
        save_truth(rec, write_raw(rec, study / f"k{i}.txt"))
    (study / "k9.txt").write_text("# omotion_format: 1\ntime_ms,acc_x\nx,y\n", encoding="utf-8")
    env = _env(d)
    out = d / "out"
    proc = _batch(
        study, "-o", out, "--filter", "paper", "--lang", "tr", "--paper", "letter", "--json", env=env
    )
    return d, study, out, env, proc


@needs_poppler
def test_batch_writes_study_pdf_in_turkish_on_letter(tr_run):
    _, _, out, _, proc = tr_run
    assert proc.returncode == 1, proc.stderr  # one session failed: exit 1, the others written
    res = json.loads(proc.stdout)
    assert res["ok"] == 2 and res["failed"] == 1
    pdf = Path(res["study_pdf"])
    assert pdf == out / "study.pdf" and pdf.is_file()
    info = subprocess.run([PDFINFO, pdf], capture_output=True, text=True, check=True).stdout
    assert re.search(r"^Page size:\s+612 x 792 pts \(letter\)", info, re.M), info
    assert re.search(r"^Tagged:\s+yes", info, re.M)
    text = subprocess.run([PDFTOTEXT, pdf, "-"], capture_output=True, text=True, check=True).stdout
    assert "Çalışma raporu" in text and "Seanslar" in text and "04.05.2026" in text and "neden: " in text
    assert "/Lang(tr)" in pdf.read_bytes().decode("latin-1")
    html = (out / "study.html").read_text(encoding="utf-8")
    assert '<html lang="tr">' in html and "K01 (2 seans)" in html
    # the session reports in the same language and paper
    rep = out / "k0"
    assert '<html lang="tr">' in (rep / "report.html").read_text(encoding="utf-8")
    info = subprocess.run([PDFINFO, rep / "report.pdf"], capture_output=True, text=True, check=True).stdout
    assert "(letter)" in info
    text = subprocess.run(
        [PDFTOTEXT, rep / "report.pdf", "-"], capture_output=True, text=True, check=True
    ).stdout
    assert "Seans raporu" in text


def test_the_language_is_part_of_the_rerun_key(tr_run):
    _, study, out, env, proc = tr_run
    assert proc.returncode == 1, proc.stderr
    again = _batch(study, "-o", out, "--filter", "paper", "--lang", "en", "--no-pdf", "--json", env=env)
    assert again.returncode == 1, again.stderr
    res = json.loads(again.stdout)
    assert res["skipped"] == 0 and res["study_pdf"] is None  # every session rerun in English, no PDF
    assert '<html lang="en">' in (out / "k0" / "report.html").read_text(encoding="utf-8")
    assert '<html lang="en">' in (out / "study.html").read_text(encoding="utf-8")


def test_bad_language_and_paper_are_refused(tmp_path):
    (tmp_path / "s").mkdir()
    env = _env(tmp_path)
    for opt, val in (("--lang", "de"), ("--paper", "a5")):
        proc = _batch(tmp_path / "s", "-o", tmp_path / "o", opt, val, env=env)
        assert proc.returncode == 2, proc.stderr
        assert f"Invalid value for '{opt}'" in proc.stderr and repr(val) in proc.stderr
    with pytest.raises(BatchError, match=r"invalid lang option; expected en \| tr, found 'de'"):
        RunOptions(lang="de")
    with pytest.raises(BatchError, match=r"invalid paper option; expected a4 \| letter, found 'a5'"):
        RunOptions(paper="a5")


def test_cli_languages_are_the_catalogs():
    assert cli_options.LANGS == i18n.LANGS
