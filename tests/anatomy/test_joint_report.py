"""``omotion report`` of a multi-sensor fused file (joint first, then per sensor) and the joint's PDF
(Typst, tagged, the figure's alternative text), in English and Turkish; and the joint's time base when
the aligned sensors keep their own sample times.
"""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from omotion.cli.main import cli
from omotion.fusion import fuse
from omotion.ingest.align import align_sensors
from omotion.jointrun import (
    calibrate_session_joint,
    compute_joint,
    joint_track,
    orientation_at,
    parse_joint,
    recordings_on_time_base,
    strip_mag,
)
from omotion.mcap import write_multi_session
from omotion.simulation.chain import simulate_chain

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "reports"))
from report_helpers import pdf_alts  # noqa: E402

PDFTOTEXT = shutil.which("pdftotext")


@pytest.fixture(scope="module")
def fused_knee(tmp_path_factory):
    """A real two-sensor fused.mcap with the knee: chain simulator 60 s, the shank's clock 0.37 s off
    (aligned by default on the swings), 6-D ekf fusion, heading from the hinge.
    """
    leg = simulate_chain(duration_s=60.0, seed=1)
    shank = leg.recordings["shank"]
    shank = dataclasses.replace(shank, time_ns=shank.time_ns + 370_000_000)
    recs, al = align_sensors({"thigh": leg.recordings["thigh"], "shank": shank})
    req = parse_joint("knee")
    cal = calibrate_session_joint(req, recs)
    oris = {n: fuse(strip_mag(r), None, filter="ekf") for n, r in recs.items()}
    jres = compute_joint(req, cal, oris, no_mag=True)
    path = tmp_path_factory.mktemp("joint_report") / "fused.mcap"
    write_multi_session(
        {n: strip_mag(r) for n, r in recs.items()},
        path,
        session="SIM01",
        alignment=al.to_dict(),
        calibrations={n: None for n in recs},
        orientations={n: [o] for n, o in oris.items()},
        joints=[joint_track(jres)],
    )
    return leg, jres, path


def test_joint_time_base_when_the_clocks_were_shifted(fused_knee):
    leg, jres, _ = fused_knee
    # the shank's samples moved by the alignment: the joint is on the thigh's times
    t = jres.angles.time_ns
    assert len(t) >= len(leg.t_s) - 2 and np.all(np.diff(t) > 0)
    true = np.interp((t - leg.time_ns[0]) / 1e9, leg.t_s, leg.joint_angles_deg[:, 0])
    rmse = float(np.sqrt(np.mean((jres.angles.angles_deg[:, 0] - true) ** 2)))
    assert rmse < 3.0, rmse


def test_recordings_and_orientations_are_put_on_one_time_base():
    leg = simulate_chain(duration_s=30.0, seed=2)
    a, b = leg.recordings["thigh"], leg.recordings["shank"]
    b = dataclasses.replace(b, time_ns=b.time_ns + 3_700_000)  # 0.37 sample later
    req = parse_joint("knee")
    ra, rb = recordings_on_time_base(req, {"thigh": a, "shank": b})
    assert np.array_equal(ra.time_ns, rb.time_ns) and ra.time_ns[0] >= b.time_ns[0]
    k = 50
    j = int(np.searchsorted(b.time_ns, ra.time_ns[k]))  # b's samples j-1, j bracket the time
    w = (ra.time_ns[k] - b.time_ns[j - 1]) / (b.time_ns[j] - b.time_ns[j - 1])
    assert 0.0 < w < 1.0
    np.testing.assert_allclose(rb.gyr[k], (1 - w) * b.gyr[j - 1] + w * b.gyr[j], atol=1e-12)
    np.testing.assert_array_equal(ra.gyr[k], a.gyr[int(np.searchsorted(a.time_ns, ra.time_ns[k]))])
    # slerp: at its own times an orientation is unchanged, half-way it is the half rotation
    o = fuse(strip_mag(b), None, filter="ekf")
    same = orientation_at(o, o.time_ns)
    assert same is o
    mid = o.time_ns[:-1] + np.diff(o.time_ns) // 2
    h = orientation_at(o, mid[100:101])
    from omotion.conventions import quat_conj, quat_mul

    d1 = quat_mul(quat_conj(o.quat[100]), h.quat[0])
    d2 = quat_mul(quat_conj(h.quat[0]), o.quat[101])
    assert np.allclose(d1, d2, atol=1e-6) or np.allclose(d1, -d2, atol=1e-6)  # two equal halves


@pytest.mark.parametrize("lang", ["en", "tr"])
def test_report_of_a_multi_sensor_fused_file(fused_knee, tmp_path, lang):
    _, jres, path = fused_knee
    html, pdf = tmp_path / "r.html", tmp_path / "r.pdf"
    r = CliRunner().invoke(cli, ["report", str(path), "-o", str(html), "--pdf", str(pdf), "--lang", lang])
    assert r.exit_code == 0, r.output
    written = r.output.split()
    assert written == [str(html), str(pdf), str(tmp_path / "r.thigh.pdf"), str(tmp_path / "r.shank.pdf")]
    page = html.read_text(encoding="utf-8")
    # the joint first, then the clock alignment, then each sensor
    i = page.index('id="joint-knee"')
    order = [page.index(f'id="{k}"') for k in ("clock-alignment", "sensor-thigh", "sensor-shank")]
    assert i < order[0] < order[1] < order[2]
    section = page[i : page.index("</section>", i)]
    title = {"en": "Right knee", "tr": "Sağ diz"}[lang]
    assert title in section and "<svg" in section and 'aria-label="' in section
    assert "over the calibration movement" in page  # the alignment as recorded
    # the joint's PDF: tagged, its figure with the alternative text, the words of the language
    data = pdf.read_bytes()
    assert data[:5] == b"%PDF-"
    alts = pdf_alts(data)
    word = {"en": "Line chart of knee flexion", "tr": "diz fleksiyonunun"}[lang]
    assert any(word in a for a in alts), alts
    for n in ("thigh", "shank"):
        assert (tmp_path / f"r.{n}.pdf").read_bytes()[:5] == b"%PDF-"
    if PDFTOTEXT:
        out = subprocess.run([PDFTOTEXT, str(pdf), "-"], capture_output=True, text=True, check=True)
        text = " ".join(out.stdout.split())
        assert title in text
        assert {"en": "Repetitions", "tr": "Tekrarlar"}[lang] in text
        assert {"en": "Calibration quality", "tr": "Kalibrasyon kalitesi"}[lang] in text
    # nothing is overwritten without --overwrite, checked before any work
    r = CliRunner().invoke(cli, ["report", str(path), "-o", str(tmp_path / "new.html"), "--pdf", str(pdf)])
    assert r.exit_code != 0 and not (tmp_path / "new.html").exists()


def test_report_of_a_multi_sensor_session_file_is_refused(tmp_path):
    leg = simulate_chain(duration_s=30.0, seed=2)
    p = write_multi_session(dict(leg.recordings), tmp_path / "s.mcap", session="S")
    r = CliRunner().invoke(cli, ["report", str(p), "-o", str(tmp_path / "r.html")])
    assert r.exit_code == 1 and "no orientation" in r.output and "omotion fuse" in r.output, r.output
    assert not (tmp_path / "r.html").exists()
