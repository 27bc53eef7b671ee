"""``omotion ingest/fuse/run/report ... --location SEGMENT`` as processes, on the chain simulator's shank and
thigh sensors written as raw O-Motion exports: the CSV against the true inclination, the fused file's
``/segment/<segment>/angles`` topics decoded (by omotion's reader and by hand from the CDR bytes), the
report's segment section (HTML and PDF), the refusals, and a session without a location unchanged.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from omotion.anatomy import SEGMENT_CONVENTIONS, SegmentCalibration
from omotion.anatomy.inclination import _angles
from omotion.batch import ARTIFACTS
from omotion.calibration.store import calibrate_with_store
from omotion.ingest import write_raw
from omotion.mcap import read_fused, read_session
from omotion.mcap.segment import read_segment_tracks
from omotion.segmentrun import LOCATION_KEY, SEGMENTS, csv_columns
from omotion.simulation import simulate

from .conftest import decode_vector3_stamped, omotion

RUN = ("--filter", "ekf")


def _without_location(rec):
    extra = {k: v for k, v in rec.info.extra.items() if k not in (LOCATION_KEY, "location")}
    return dataclasses.replace(rec, info=dataclasses.replace(rec.info, extra=extra))


@pytest.fixture(scope="module")
def leg(cli_leg):
    return cli_leg


@pytest.fixture(scope="module")
def leg_files(leg, tmp_path_factory):
    """SHANK.txt and THIGH.txt with no location in their headers (the chain's own ``location`` header
    line removed: ``--location`` must say it), and a device store with each device's figure-8 sweep.
    """
    d = tmp_path_factory.mktemp("segment_raw")
    store = d / "store"
    files = {}
    for name in ("thigh", "shank"):
        sweep = simulate("figure8", seed=77, device_seed=leg.params["sensors"][name]["device_seed"])
        calibrate_with_store(sweep, root=store)
        files[name] = write_raw(_without_location(leg.recordings[name]), d / f"{name.upper()}.txt")
    assert LOCATION_KEY not in files["shank"].read_text()[:2000]
    return files, store


@pytest.fixture(scope="module")
def run_shank(leg_files, tmp_path_factory):
    files, store = leg_files
    out = tmp_path_factory.mktemp("segment_run") / "out"
    return omotion("run", files["shank"], "--location", "shank", *RUN, "-o", out, store=store), out


def _csv(path: Path, segment: str) -> np.ndarray:
    head = path.read_text().splitlines()[0]
    assert tuple(head.split(",")) == csv_columns(segment)
    return np.loadtxt(path, delimiter=",", skiprows=1)


def _truth_deg(leg, segment: str, t_s: np.ndarray) -> np.ndarray:
    truth = np.rad2deg(_angles(leg.segment_quat[segment], SEGMENT_CONVENTIONS[segment].sign))
    return np.stack([np.interp(t_s, leg.t_s, truth[:, k]) for k in range(2)], axis=1)


def _topics(path: Path) -> dict[str, list[bytes]]:
    """Every topic's message payloads, in order."""
    out: dict[str, list[bytes]] = {}
    with open(path, "rb") as f:
        for _s, ch, msg in make_reader(f).iter_messages():
            out.setdefault(ch.topic, []).append(bytes(msg.data))
    return out


def _metadata_names(path: Path) -> list[str]:
    with open(path, "rb") as f:
        return [m.name for m in make_reader(f).iter_metadata()]


def test_the_segment_list_is_the_conventions():
    assert SEGMENTS == tuple(SEGMENT_CONVENTIONS)
    assert {f"segment_{s}.csv" for s in SEGMENTS} <= set(ARTIFACTS)


def test_run_with_a_location_writes_csv_topic_calibration_and_report(leg, run_shank):
    proc, out = run_shank
    assert proc.returncode == 0, proc.stderr
    assert "shank: shank inclination" in proc.stderr and "segment_shank.csv" in proc.stderr
    d = _csv(out / "segment_shank.csv", "shank")
    assert len(d) == len(leg.t_s)
    truth = _truth_deg(leg, "shank", d[:, 0])
    rmse = np.sqrt(np.mean((d[:, 1:3] - truth) ** 2, axis=0))
    # unknown mounting (±30° per axis), soft tissue 1°, typical sensors; measured 0.95 / 0.62°
    assert rmse[0] <= 2.0 and rmse[1] <= 2.0, rmse
    assert np.ptp(truth[:, 0]) > 100.0  # the shank did move (swings, walking, seated extensions)
    assert np.all(np.isfinite(d[:, 3:])) and np.all(d[:, 3:] > 0)
    # the ±2σ band holds the truth (σ is conservative: the 2° posture prior)
    assert np.mean(np.abs(d[:, 1] - truth[:, 0]) <= 2 * d[:, 3]) > 0.95

    # the fused file: read back by omotion's reader, and decoded from its CDR bytes
    tracks = read_segment_tracks(out / "fused.mcap")
    assert list(tracks) == ["shank"]
    tr = tracks["shank"]
    assert tr.columns == SEGMENT_CONVENTIONS["shank"].columns
    assert np.max(np.abs(tr.angles_deg - d[:, 1:3])) < 1e-4 and np.max(np.abs(tr.sigma_deg - d[:, 3:])) < 1e-4
    fs = read_fused(out / "fused.mcap")
    assert np.array_equal(tr.time_ns, fs.recording.time_ns)
    assert np.allclose((tr.time_ns - tr.time_ns[0]) / 1e9, d[:, 0], atol=1e-6)
    tt, vec, schema = decode_vector3_stamped(out / "fused.mcap", "/segment/shank/angles")
    assert schema == "geometry_msgs/msg/Vector3Stamped"
    assert np.array_equal(tt, tr.time_ns)
    assert np.allclose(np.rad2deg(vec[:, :2]), d[:, 1:3], atol=1e-4)  # radians on the wire
    assert np.isnan(vec[:, 2]).all()  # no heading from one sensor and gravity
    _, sig, _ = decode_vector3_stamped(out / "fused.mcap", "/segment/shank/angles_sigma")
    assert np.allclose(np.rad2deg(sig[:, :2]), d[:, 3:], atol=1e-4)
    # the segment calibration in the metadata record, a valid SegmentCalibration
    assert "omotion.segment/shank" in _metadata_names(out / "fused.mcap")
    cal = SegmentCalibration.from_dict(tr.calibration)
    assert cal.segment == "shank"

    manifest = json.loads((out / "run.json").read_text())
    assert manifest["status"] == "ok" and "segment_shank.csv" in manifest["outputs"]
    assert manifest["segment"]["segment"] == "shank"
    assert manifest["segment"]["sagittal_min_deg"] == pytest.approx(d[:, 1].min(), abs=1e-3)

    html = (out / "report.html").read_text()
    start = html.index('id="segment-shank"')
    assert start < html.index('id="summary"') < html.index('id="results"')  # the segment first
    section = html[start : html.index("</section>", start)]
    lo, hi = round(d[:, 1].min()), round(d[:, 1].max())
    assert f"shank inclination in the sagittal plane: range {lo}° to {hi}°" in section
    for words in (
        "Shank: anatomical angles",
        "shank tilt in the frontal plane",
        "Repetitions",
        "<svg",
        "±2σ",
    ):
        assert words in section, words
    assert "peak angle" in section and "Segment calibration" in section


@pytest.mark.skipif(shutil.which("pdftotext") is None, reason="pdftotext (poppler-utils) not installed")
def test_the_pdf_starts_with_the_segment(run_shank, tmp_path):
    proc, out = run_shank
    assert proc.returncode == 0, proc.stderr
    txt = tmp_path / "r.txt"
    subprocess.run(["pdftotext", "-f", "1", "-l", "1", out / "report.pdf", txt], check=True)
    page1 = " ".join(txt.read_text().split())
    assert "Shank: anatomical angles" in page1
    assert page1.index("Shank: anatomical angles") < page1.index("Summary")
    assert "shank inclination in the sagittal plane: range" in page1 and "Segment calibration" in page1


def test_ingest_stores_the_location_and_fuse_and_report_use_it(leg, leg_files, run_shank, tmp_path):
    files, store = leg_files
    proc = omotion("ingest", files["thigh"], "--location", "thigh", "-o", tmp_path, store=store)
    assert proc.returncode == 0, proc.stderr
    (session,) = tmp_path.glob("*.mcap")
    assert read_session(session).info.extra[LOCATION_KEY] == "thigh"
    fused = tmp_path / "fused.mcap"
    proc = omotion("fuse", session, *RUN, "-o", fused, store=store)
    assert proc.returncode == 0, proc.stderr
    assert "thigh: thigh inclination" in proc.stdout and "/segment/thigh/angles" in proc.stdout
    tr = read_segment_tracks(fused)["thigh"]
    t = (tr.time_ns - tr.time_ns[0]) / 1e9
    rmse = np.sqrt(np.mean((tr.angles_deg - _truth_deg(leg, "thigh", t)) ** 2, axis=0))
    assert rmse[0] <= 2.5 and rmse[1] <= 3.0, rmse  # the magnetometer as recorded (no --calibration)
    # --location overrides the stored one
    proc = omotion("fuse", session, *RUN, "--location", "trunk", "-o", tmp_path / "t.mcap", store=store)
    assert proc.returncode == 0, proc.stderr
    assert list(read_segment_tracks(tmp_path / "t.mcap")) == ["trunk"]
    # omotion report of the fused file: the segment section first, in Turkish too
    proc = omotion("report", fused, "-o", tmp_path / "r.html", "--lang", "tr", store=store)
    assert proc.returncode == 0, proc.stderr
    html = (tmp_path / "r.html").read_text()
    assert html.index('id="segment-thigh"') < html.index('id="summary"')
    assert "Uyluk: anatomik açılar" in html and "uyluğun sagital düzlemde eğimi: aralık" in html
    # fuse --location of the run's session equals the run's CSV
    _, out = run_shank
    args = ["fuse", out / "session.mcap", "--calibration", out / "calibration.json", *RUN]
    proc = omotion(*args, "--location", "shank", "-o", tmp_path / "s.mcap", store=store)
    assert proc.returncode == 0, proc.stderr
    d = _csv(out / "segment_shank.csv", "shank")
    assert np.max(np.abs(read_segment_tracks(tmp_path / "s.mcap")["shank"].angles_deg - d[:, 1:3])) < 1e-3


def test_a_location_adds_topics_and_changes_nothing_else(run_shank, tmp_path):
    _, out = run_shank
    args = ["fuse", out / "session.mcap", "--calibration", out / "calibration.json", *RUN]
    store = tmp_path / "store"
    assert omotion(*args, "-o", tmp_path / "plain.mcap", store=store).returncode == 0
    assert omotion(*args, "--location", "shank", "-o", tmp_path / "seg.mcap", store=store).returncode == 0
    plain, seg = _topics(tmp_path / "plain.mcap"), _topics(tmp_path / "seg.mcap")
    assert set(seg) - set(plain) == {"/segment/shank/angles", "/segment/shank/angles_sigma"}
    assert not any(t.startswith("/segment/") for t in plain)
    for topic, msgs in plain.items():
        assert seg[topic] == msgs, topic  # every message of every other topic byte for byte
    extra = set(_metadata_names(tmp_path / "seg.mcap")) - set(_metadata_names(tmp_path / "plain.mcap"))
    assert extra == {"omotion.segment/shank"}


def test_a_session_without_a_location_keeps_todays_outputs(tmp_path):
    """No --location, no location in the session: today's artifacts, topics and report sections."""
    store = tmp_path / "store"
    proc = omotion(
        "simulate", "--motion", "knee-flexion", "--duration", "30", "-o", tmp_path / "raw", store=store
    )
    assert proc.returncode == 0, proc.stderr
    (raw,) = (tmp_path / "raw").glob("*.txt")
    out = tmp_path / "out"
    proc = omotion("run", raw, *RUN, "--no-pdf", "-o", out, store=store)
    assert proc.returncode == 0, proc.stderr
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(["session.mcap", "calibration.json", "fused.mcap", "report.html", "run.json"])
    manifest = json.loads((out / "run.json").read_text())
    assert "segment" not in manifest and "location" not in manifest["options"]  # the rerun key as before
    assert sorted(manifest["outputs"]) == sorted(n for n in names if n != "run.json")
    assert not any(t.startswith("/segment/") for t in _topics(out / "fused.mcap"))
    assert not any(m.startswith("omotion.segment") for m in _metadata_names(out / "fused.mcap"))
    html = (out / "report.html").read_text()
    assert 'class="segment"' not in html and "anatomical angles" not in html
    assert html.index("</header>") < html.index('id="summary"')


def test_an_unknown_location_is_a_usage_error_listing_the_segments(leg_files, tmp_path):
    files, store = leg_files
    for cmd in (["run", files["shank"]], ["ingest", files["shank"]]):
        proc = omotion(*cmd, "--location", "tail", "-o", tmp_path / "out", store=store)
        assert proc.returncode == 2, proc.stderr
        assert "'tail' is not one of" in proc.stderr
        for s in SEGMENTS:
            assert s in proc.stderr
    assert not (tmp_path / "out").exists()


def test_a_session_without_the_calibration_movement_is_refused(tmp_path):
    """A session still from start to end: no swings to find the sagittal axis, exit 1, no result."""
    store = tmp_path / "store"
    proc = omotion("simulate", "--motion", "rest", "--duration", "20", "-o", tmp_path / "raw", store=store)
    assert proc.returncode == 0, proc.stderr
    (raw,) = (tmp_path / "raw").glob("*.txt")
    out = tmp_path / "out"
    proc = omotion("run", raw, "--location", "shank", *RUN, "-o", out, store=store)
    assert proc.returncode == 1, proc.stderr
    assert "shank calibration refused" in proc.stderr and "too little motion" in proc.stderr
    assert "≥ 5 swings" in proc.stderr
    # refused before any output: only run.json, which records the failure (as for any failed run)
    assert sorted(p.name for p in out.iterdir()) == ["run.json"]
    manifest = json.loads((out / "run.json").read_text())
    assert manifest["status"] == "failed" and "shank calibration refused" in manifest["error"]
    # omotion fuse: exit 1, nothing written
    proc = omotion("ingest", raw, "-o", tmp_path / "s", store=store)
    (session,) = (tmp_path / "s").glob("*.mcap")
    proc = omotion("fuse", session, "--location", "shank", *RUN, "-o", tmp_path / "f.mcap", store=store)
    assert proc.returncode == 1 and "shank calibration refused" in proc.stderr, proc.stderr
    assert not (tmp_path / "f.mcap").exists()


def test_an_unknown_stored_location_is_a_note_not_a_refusal(tmp_path):
    """A raw export's free-text ``location`` header line: today's outputs and a note saying why."""
    store = tmp_path / "store"
    rec = simulate("knee-flexion", seed=2, duration_s=30.0)
    rec = dataclasses.replace(rec, info=dataclasses.replace(rec.info, extra={LOCATION_KEY: "left wrist"}))
    raw = write_raw(rec, tmp_path / "S.txt")
    out = tmp_path / "out"
    proc = omotion("run", raw, *RUN, "--no-pdf", "-o", out, store=store)
    assert proc.returncode == 0, proc.stderr
    assert "'left wrist' is not a segment omotion knows" in proc.stderr
    assert not list(out.glob("segment_*.csv"))
    assert not read_segment_tracks(out / "fused.mcap")
