"""Reports from the report data written at fuse time (omotion.mcap.report_cache, issue 14 item 4): the
same page as from the samples, used only when valid, the session still checked.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging

import numpy as np
import pytest
from click.testing import CliRunner

from omotion.cli.main import cli

GEN = "2026-03-01T10:00+00:00"


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    """`omotion run` of a simulated 2-minute knee session with truth and a sweep of the same device
    (a calibration that passes), three filters: a fused file by reference with report data.
    """
    from omotion.ingest.rawwrite import write_raw
    from omotion.simulation import save_truth, simulate

    root = tmp_path_factory.mktemp("cache")
    rec = simulate("knee-flexion", duration_s=120.0, sample_rate_hz=100.0, seed=5)
    raw = write_raw(rec, root / "knee.txt")
    save_truth(rec, raw)
    sweep = write_raw(simulate("figure8", duration_s=60.0, sample_rate_hz=100.0, seed=5), root / "sweep.txt")
    out = root / "run"
    res = CliRunner().invoke(cli, ["run", str(raw), "--sweep", str(sweep), "-o", str(out), "--no-pdf"])
    assert res.exit_code == 0, res.output
    assert json.loads((out / "calibration.json").read_text())["gate"]["verdict"] == "pass"
    return out


def _from_samples(fused, lang="en", main_filter=None):
    from omotion.mcap import read_fused
    from omotion.reports.html import REPORT_TOPICS, build_report

    fs = read_fused(fused, topics=REPORT_TOPICS)
    oris = dict(fs.orientations)
    if main_filter:
        oris = {main_filter: oris[main_filter], **{k: v for k, v in oris.items() if k != main_filter}}
    return build_report(
        fs.recording,
        oris,
        fs.calibration,
        provenance=dict(fs.provenance),
        lang=lang,
        generated=GEN,
        main_filter=main_filter,
    )


def _from_cache(fused, lang="en"):
    from omotion.mcap import report_cache
    from omotion.mcap.reader import read_fused_header
    from omotion.reports.html import build_report_from_cache

    head = read_fused_header(fused)
    cache, why = report_cache.load(head.meta, head.summary, str(fused))
    assert cache is not None, why
    return build_report_from_cache(
        cache, head.info, head.qc, head.calibration, provenance=head.provenance, lang=lang, generated=GEN
    )


@pytest.mark.parametrize("lang", ["en", "tr"])
def test_report_from_the_cache_is_the_report_from_the_samples(run_folder, lang):
    """Every number, table, sentence and figure: the HTML pages are the same bytes (ROM, repetitions,
    errors against truth, Table I, flags, calibration; the five SVGs), in both languages.
    """
    from omotion.reports.html import render_html

    fused = run_folder / "fused.mcap"
    a, b = _from_samples(fused, lang), _from_cache(fused, lang)
    assert set(b.figures) == {"mag", "orientation", "comparison", "rom", "errors"}
    assert b.analysis.errors and b.analysis.repetitions.count > 10 and b.analysis.rom
    assert a.analysis == b.analysis
    assert render_html(a) == render_html(b)


def test_the_cli_uses_the_cache_and_reads_no_sample(run_folder, tmp_path, caplog, monkeypatch):
    """`omotion report` of the run's fused file takes the report data; the session's samples are not
    read (its chunks are not decompressed: the reader is never asked for them).
    """
    import omotion.mcap.reader as reader

    calls = []
    real = reader._source_recording
    monkeypatch.setattr(reader, "_source_recording", lambda *a, **k: calls.append(a) or real(*a, **k))
    with caplog.at_level(logging.INFO, logger="omotion.report"):
        res = CliRunner().invoke(
            cli, ["report", str(run_folder / "fused.mcap"), "-o", str(tmp_path / "r.html")]
        )
    assert res.exit_code == 0, res.output
    assert "report from the report data written at fuse time" in caplog.text
    assert calls == []
    # another main filter than the one the data was made for: the samples are read, and it says why
    with caplog.at_level(logging.INFO, logger="omotion.report"):
        res = CliRunner().invoke(
            cli,
            [
                "report",
                str(run_folder / "fused.mcap"),
                "-o",
                str(tmp_path / "s.html"),
                "--main-filter",
                "paper",
            ],
        )
    assert res.exit_code == 0, res.output
    assert "reading the samples (report data made for main filter smoother)" in caplog.text


def test_a_report_data_record_that_does_not_fit_is_not_used(run_folder, caplog):
    """Each part of the fingerprint and the version can fail: the cache is then not used, with the
    reason; a malformed record is a warning, not an error.
    """
    from omotion.mcap import report_cache as RC
    from omotion.mcap.reader import read_fused_header
    from omotion.mcap.schemas import META_QC, META_SOURCE

    head = read_fused_header(run_folder / "fused.mcap")
    cache, why = RC.load(head.meta, head.summary, "f")
    assert cache is not None and why == ""

    def with_header(**changes):
        h = {**cache.header, **changes}
        return {**head.meta, RC.REPORT_CACHE: RC.encode(h, cache.arrays)}

    def reason(meta, summary=head.summary):
        got, why = RC.load(meta, summary, "f")
        assert got is None
        return why

    assert "version 99" in reason(with_header(version=99))
    assert "written by omotion 0.0.1" in reason(with_header(omotion_version="0.0.1"))
    params = {**cache.header["params"], "min_prominence_deg": 11.0}
    assert "other analysis parameters" in reason(with_header(params=params))
    qc = {**head.meta[META_QC], "rows_read": head.meta[META_QC]["rows_read"] + 1}
    assert "qc_sha256 differ" in reason({**head.meta, META_QC: qc})
    src = {**head.meta[META_SOURCE], "sha256": "0" * 64}
    assert "source differ" in reason({**head.meta, META_SOURCE: src})
    counts = dict(head.summary.statistics.channel_message_counts)
    cid = next(k for k, c in head.summary.channels.items() if c.topic == "/orientation/madgwick")
    counts[cid] -= 1
    stats = dataclasses.replace(head.summary.statistics, channel_message_counts=counts)
    summary = copy.copy(head.summary)
    summary.statistics = stats
    assert "filters differ" in reason(head.meta, summary)
    with caplog.at_level(logging.WARNING, logger="omotion.mcap"):
        assert "not readable" in reason(
            {**head.meta, RC.REPORT_CACHE: {"encoding": "npz+zlib+base64", "data": "eJ"}}
        )
    assert "not usable" in caplog.text
    assert "no report data" in reason({k: v for k, v in head.meta.items() if k != RC.REPORT_CACHE})


def test_the_session_is_still_checked_when_the_cache_is_used(run_folder, tmp_path):
    """The cached report reads none of the session's samples, but the session must be there and be the
    file fused (size and its own recorded CRCs): another session in its place is refused (exit 1, both
    named). A bit flipped inside a chunk of the session leaves its recorded CRCs, so the cached report
    (which uses none of that chunk) is made, while any read of its samples refuses it (sha256).
    """
    import shutil

    from omotion.ingest.rawwrite import write_raw
    from omotion.simulation import simulate

    folder = tmp_path / "copy"
    shutil.copytree(run_folder, folder)
    fused, session = folder / "fused.mcap", folder / "session.mcap"
    args = ["report", str(fused), "-o", str(tmp_path / "r.html"), "--overwrite"]
    assert CliRunner().invoke(cli, args).exit_code == 0
    original = session.read_bytes()
    # missing
    session.unlink()
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 1 and "is not found" in res.output and "--session" in res.output
    # another session in its place (run on another recording): refused by size or CRCs, never used
    other = tmp_path / "other"
    raw = write_raw(
        simulate("knee-flexion", duration_s=120.0, sample_rate_hz=100.0, seed=6), tmp_path / "o.txt"
    )
    assert CliRunner().invoke(cli, ["run", str(raw), "-o", str(other), "--no-pdf"]).exit_code == 0
    shutil.copy(other / "session.mcap", session)
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 1 and "is not the session fused.mcap was fused from" in res.output
    # the same size, other bytes, its CRC fields as recorded: the cached report does not use them
    data = bytearray(original)
    data[len(data) // 2] ^= 0x01  # inside a chunk of the data section
    session.write_bytes(bytes(data))
    assert CliRunner().invoke(cli, args).exit_code == 0
    res = CliRunner().invoke(cli, [*args, "--main-filter", "paper"])  # reads the samples
    assert res.exit_code == 1 and "sha256 differs" in res.output


def test_orientations_are_kept_as_the_file_holds_them(run_folder):
    """What the report data was computed from is what read_fused returns: orientation_as_read of a
    filter equals the file's, every array bit for bit (float32 quaternions, float32 state).
    """
    from omotion.calibration.io import load_calibration
    from omotion.fusion import fuse
    from omotion.mcap import read_fused, read_session
    from omotion.mcap.as_read import orientation_as_read

    fs = read_fused(run_folder / "fused.mcap")
    rec = read_session(run_folder / "session.mcap")
    cal = load_calibration(run_folder / "calibration.json")
    for i, name in enumerate(["smoother", "paper", "madgwick"]):
        got = orientation_as_read(fuse(rec, cal, filter=name), cal, state=i == 0)
        want = fs.orientations[name]
        for k in ("time_ns", "quat", "euler_deg", "sigma_deg"):
            a, b = getattr(got, k), getattr(want, k)
            assert (a is None) == (b is None), (name, k)
            if a is not None:
                assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), (name, k)
        assert got.flags.keys() == want.flags.keys()
        assert all(np.array_equal(got.flags[k], want.flags[k]) for k in got.flags)
        assert (got.heading_available, got.params) == (want.heading_available, want.params)


def test_reduced_figure_data_draws_the_same_svg(run_folder):
    """reduce() keeps only what is drawn: the SVG of every figure is the same bytes; the reduced
    series are at most two points per pixel column.
    """
    from omotion.conventions import quat_to_euler
    from omotion.mcap import read_fused
    from omotion.reports import figures as F
    from omotion.reports import reduced as R
    from omotion.reports.accuracy import error_series
    from omotion.reports.html import REPORT_TOPICS, build_report

    fs = read_fused(run_folder / "fused.mcap", topics=REPORT_TOPICS)
    rep = build_report(fs.recording, fs.orientations, fs.calibration, generated=GEN)
    rec = fs.recording
    series = {k: error_series(o, rec.truth) for k, o in fs.orientations.items()}
    truth = np.rad2deg(quat_to_euler(np.asarray(rec.truth.quat, float)))
    full = R.figure_data(rec, fs.orientations, rep.analysis, series, truth)
    small = R.reduce(full)
    cols = F.time_columns()
    assert len(full.t_orientation) == len(rec) > 2 * cols["orientation"]
    assert len(small.t_orientation) <= 2 * cols["orientation"] and len(small.t_rom) <= 2 * cols["rom"]
    assert len(small.mag_raw) == F.MAX_CLOUD_POINTS
    for lang in ("en", "tr"):
        a, b = (
            R.draw(full, fs.calibration, rep.analysis, lang),
            R.draw(small, fs.calibration, rep.analysis, lang),
        )
        assert a.keys() == b.keys() == rep.figures.keys()
        for k in a:
            assert F.figure_svg(a[k]) == F.figure_svg(b[k]), k


def test_standalone_and_older_files_have_no_report_data(run_folder, tmp_path):
    """A self-contained file (--standalone) is reported from its samples as before."""
    from omotion.mcap.reader import read_fused_header
    from omotion.mcap.report_cache import REPORT_CACHE

    raw = next(run_folder.parent.glob("knee.txt"))
    out = tmp_path / "alone"
    res = CliRunner().invoke(cli, ["run", str(raw), "-o", str(out), "--no-pdf", "--standalone"])
    assert res.exit_code == 0, res.output
    assert REPORT_CACHE not in read_fused_header(out / "fused.mcap").meta
    res = CliRunner().invoke(cli, ["report", str(out / "fused.mcap"), "-o", str(tmp_path / "r.html")])
    assert res.exit_code == 0, res.output


def test_damaged_metadata_is_never_shown_from_the_cache(run_folder, tmp_path):
    """The cached path skips the data-section CRC pass, so every record it shows is checked by the
    cache's digests: a session record altered in place (same length) makes the report read the
    samples, whose data-section CRC check then refuses the file (exit 1); a damaged cache record is
    refused by its own sha256 the same way.
    """
    import shutil

    folder = tmp_path / "copy"
    shutil.copytree(run_folder, folder)
    fused = folder / "fused.mcap"
    data = bytearray(fused.read_bytes())
    at = data.find(b"SIM01")
    assert at > 0
    data[at + 4] = ord("9")  # SIM01 -> SIM09 in the omotion.session record
    fused.write_bytes(bytes(data))
    res = CliRunner().invoke(cli, ["report", str(fused), "-o", str(tmp_path / "r.html")])
    assert res.exit_code == 1 and "data section CRC mismatch" in res.output
    assert not (tmp_path / "r.html").exists()
    from omotion.mcap import report_cache as RC

    data = bytearray((run_folder / "fused.mcap").read_bytes())
    at = data.find(b'"eJ') + 100  # inside the report data's base64 text
    data[at] = ord("A") if data[at] != ord("A") else ord("B")
    fused.write_bytes(bytes(data))
    from omotion.mcap.reader import read_fused_header

    head = read_fused_header(fused, data_section_crc=False)
    cache, why = RC.load(head.meta, head.summary, str(fused))
    assert cache is None and "sha256 does not match" in why
    res = CliRunner().invoke(cli, ["report", str(fused), "-o", str(tmp_path / "r.html")])
    assert res.exit_code == 1 and "data section CRC mismatch" in res.output


def test_identity_check_of_the_session(run_folder):
    """resolve_source(identity_only=True): the recorded CRCs decide when the record has them (a wrong
    one is refused naming both files); a record without them (written before they were recorded) is
    checked by sha256 as before.
    """
    from omotion.errors import McapFormatError
    from omotion.mcap.reader import read_fused_header
    from omotion.mcap.schemas import META_SOURCE
    from omotion.mcap.source import SourceSession, recorded_crcs, resolve_source

    fused = run_folder / "fused.mcap"
    rec = SourceSession.from_dict(read_fused_header(fused).meta[META_SOURCE], "f")
    assert (rec.data_crc, rec.summary_crc) == recorded_crcs(run_folder / "session.mcap")
    assert resolve_source(rec, fused, identity_only=True) == run_folder / "session.mcap"
    wrong = dataclasses.replace(rec, data_crc=rec.data_crc ^ 1)
    with pytest.raises(McapFormatError, match="recorded CRCs differ") as e:
        resolve_source(wrong, fused, identity_only=True)
    assert "fused.mcap" in str(e.value) and "session.mcap" in str(e.value)
    old = dataclasses.replace(rec, data_crc=None, summary_crc=None)
    assert "data_crc" not in old.to_dict()
    assert resolve_source(old, fused, identity_only=True) == run_folder / "session.mcap"
    with pytest.raises(McapFormatError, match="sha256 differs"):
        resolve_source(dataclasses.replace(old, sha256="0" * 64), fused, identity_only=True)


def test_omotion_report_of_a_run_says_what_the_runs_report_says(run_folder, tmp_path):
    """The main filter is the file's first (the run's first --filter, the smoother by default), in the
    run's own report and in `omotion report` of its file alike: the summary, the ROM table and the
    flags line equal (before, `omotion report` preferred `paper` by name, showed its numbers as the
    main ones and, from the fuse-time data, no flags: a non-main filter's flags are not kept).
    """
    import re

    res = CliRunner().invoke(cli, ["report", str(run_folder / "fused.mcap"), "-o", str(tmp_path / "r.html")])
    assert res.exit_code == 0, res.output
    ran, again = ((p).read_text() for p in (run_folder / "report.html", tmp_path / "r.html"))

    def summary(html: str) -> str:
        return re.search(r'<ul class="summary">.*?</ul>', html, re.S).group(0)

    assert "smoother against the truth" in summary(ran) and "Flags:" in summary(ran)
    assert summary(again) == summary(ran)
    rom = re.compile(r'<tr class="main"><td>.*?</tr>', re.S)
    assert rom.findall(again) == rom.findall(ran) != []


def _without_provenance(html: str) -> str:
    """The page without its provenance appendix and generation time (the run shows its own
    provenance, the file holds it with the writer's additions).
    """
    import re

    html = re.sub(r'<section id="provenance">.*?</section>', "", html, flags=re.S)
    return re.sub(r"generated [0-9-]+ [0-9:]+ UTC", "generated …", html)


def test_the_runs_report_is_omotion_reports_page_of_its_file(run_folder, tmp_path):
    """`omotion run` makes its report as `omotion report` does (report_cache.session_report, one
    owner of the cached-or-samples choice): the two pages are the same bytes but the provenance
    appendix and the generation minute; every figure, table and sentence equal.
    """
    res = CliRunner().invoke(cli, ["report", str(run_folder / "fused.mcap"), "-o", str(tmp_path / "r.html")])
    assert res.exit_code == 0, res.output
    ran, again = ((p).read_text() for p in (run_folder / "report.html", tmp_path / "r.html"))
    assert ran.count("<svg") == again.count("<svg") == 5
    assert _without_provenance(ran) == _without_provenance(again)
    assert ran != again  # the provenance differs (the masking above is not hiding everything)


def test_the_run_reports_from_the_fuse_time_data_and_keeps_no_estimate(tmp_path, monkeypatch):
    """By reference, the run's report comes from the report data written at fuse time: the report is
    never computed from samples (build_report not called) and fuse_to_file's estimates are not kept
    for it; a self-contained file (--standalone) has no report data: its report is computed from the
    estimates the run holds, as before.
    """
    import omotion.reports.html as H
    from omotion.ingest.rawwrite import write_raw
    from omotion.simulation import simulate

    raw = write_raw(
        simulate("knee-flexion", duration_s=40.0, sample_rate_hz=100.0, seed=2), tmp_path / "k.txt"
    )
    calls = []
    real = H.build_report
    monkeypatch.setattr(H, "build_report", lambda *a, **k: calls.append(a) or real(*a, **k))
    res = CliRunner().invoke(cli, ["run", str(raw), "-o", str(tmp_path / "ref"), "--no-pdf"])
    assert res.exit_code == 0, res.output
    assert calls == [] and (tmp_path / "ref" / "report.html").is_file()
    res = CliRunner().invoke(
        cli, ["run", str(raw), "-o", str(tmp_path / "alone"), "--no-pdf", "--standalone"]
    )
    assert res.exit_code == 0, res.output
    assert len(calls) == 1 and len(calls[0][1]) == 3  # the run's three estimates, held in memory
    # (the two pages may differ in the last digit of a drawn magnetometer point: the self-contained
    # report draws the field as parsed, the cached one as session.mcap holds it, mag_as_read)
    for d in ("ref", "alone"):
        assert "Range of motion" in (tmp_path / d / "report.html").read_text()
