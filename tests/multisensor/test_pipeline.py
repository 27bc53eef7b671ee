"""``omotion calibrate / fuse / run`` on a multi-sensor session: every sensor with its own calibration,
one fused MCAP with every sensor's orientations, a report with one section per sensor.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader

from omotion.calibration.io import load_calibration
from omotion.cli.main import cli
from omotion.conventions import orientation_errors_deg
from omotion.mcap import read_multi_session


def invoke(*args):
    return CliRunner().invoke(cli, [*map(str, args)])


def _sensors(thigh, shank) -> tuple[str, ...]:
    """The ``--sensor`` options of the pair."""
    return ("--sensor", f"thigh={thigh}", "--sensor", f"shank={shank}")


@pytest.fixture(scope="module")
def session_mcap(pair_files, tmp_path_factory):
    out = tmp_path_factory.mktemp("ms_pipe")
    thigh, shank = pair_files
    r = invoke("-q", "ingest", *_sensors(thigh, shank), "-o", out)
    assert r.exit_code == 0, r.output
    return out / "SIM01-figure8.mcap"


def test_calibrate_then_fuse_each_sensor(session_mcap, tmp_path):
    r = invoke("calibrate", session_mcap, "-o", tmp_path / "calibration.json")
    assert r.exit_code == 0, r.output
    assert "sensor thigh:" in r.output and "sensor shank:" in r.output and r.output.count(": PASS") == 2
    cals = {n: load_calibration(tmp_path / f"calibration.{n}.json") for n in ("thigh", "shank")}
    assert not (tmp_path / "calibration.json").exists()
    # each sensor's own device: its serial, its own (different) hard iron
    assert cals["thigh"].device["serial"] == "SIM-00003" and cals["shank"].device["serial"] == "SIM-99999"
    assert np.linalg.norm(cals["thigh"].mag.offset_ut - cals["shank"].mag.offset_ut) > 5.0
    r = invoke("calibrate", session_mcap, "-o", tmp_path / "calibration.json")  # no clobbering
    assert r.exit_code == 1 and "output exists" in r.output and "calibration.thigh.json" in r.output

    fused = tmp_path / "fused.mcap"
    r = invoke(
        "fuse", session_mcap, "--calibration", tmp_path / "calibration.json", "--filter", "paper", "-o", fused
    )
    assert r.exit_code == 0, r.output
    assert "2 sensors: thigh, shank" in r.output
    with open(fused, "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert {
        "/thigh/orientation/paper",
        "/shank/orientation/paper/state",
        "/shank/imu/mag_calibrated",
    } <= topics
    assert not any(t.startswith("/orientation") or t.startswith("/imu") for t in topics)
    ms = read_multi_session(fused)
    assert ms.calibration("thigh").mag.offset_ut.tolist() == cals["thigh"].mag.offset_ut.tolist()
    assert ms.calibration("shank").mag.offset_ut.tolist() == cals["shank"].mag.offset_ut.tolist()
    o = ms.orientation("thigh")
    assert o.filter == "paper" and len(o.time_ns) == len(ms.recording("thigh"))
    # the thigh has its truth: its orientation tracks it (the pipeline ran on the right samples)
    truth = ms.recording("thigh").truth.quat
    err = orientation_errors_deg(o.quat, truth)["total"]
    assert np.median(err[len(err) // 4 :]) < 5.0, np.median(err)
    # same rigid body: the two sensors' rotation rates have the same norm at the same instants
    t_s, t_t = ms.recording("shank").time_ns, ms.recording("thigh").time_ns
    j = np.searchsorted(t_s, t_t[1000:1010])
    np.testing.assert_allclose(
        np.linalg.norm(ms.recording("shank").gyr[j], axis=1),
        np.linalg.norm(ms.recording("thigh").gyr[1000:1010], axis=1),
        atol=0.1,
    )
    assert ms.clock.sensor("shank").residual_offset_s == pytest.approx(0.37, abs=0.002)

    # SENSOR=FILE for some sensors: the others use the magnetometer as recorded
    r = invoke(
        "fuse",
        session_mcap,
        "--calibration",
        f"thigh={tmp_path / 'calibration.thigh.json'}",
        "--filter",
        "paper",
        "-o",
        tmp_path / "f2.mcap",
    )
    assert r.exit_code == 0, r.output
    ms2 = read_multi_session(tmp_path / "f2.mcap")
    assert ms2.calibration("thigh") is not None and ms2.calibration("shank") is None


@pytest.mark.parametrize(
    ("cal", "words"),
    [
        (["--calibration", "knee=x.json"], ["'knee' is not in the session"]),
        (["--calibration", "nothere.json"], ["nothere.thigh.json", "does not exist"]),
        (["--calibration", "a.json", "--calibration", "b.json"], ["one FILE"]),
    ],
)
def test_fuse_calibration_option_errors(session_mcap, tmp_path, cal, words):
    r = invoke("fuse", session_mcap, *cal, "-o", tmp_path / "f.mcap")
    assert r.exit_code == 2, r.output
    for w in words:
        assert w in r.output
    assert not (tmp_path / "f.mcap").exists()


def test_calibrate_refuses_a_sweep_for_a_multi_sensor_session(session_mcap, tmp_path):
    r = invoke("calibrate", session_mcap, "--sweep", session_mcap, "-o", tmp_path / "c.json")
    assert r.exit_code == 2 and "--sweep" in r.output and "--store" in r.output


def test_run_end_to_end_on_two_sensors(pair_files, tmp_path):
    thigh, shank = pair_files
    out = tmp_path / "OUT"
    run = ("run", *_sensors(thigh, shank), "-o", out, "--no-pdf", "--filter", "paper")
    r = invoke(*run, "--json")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["sensors"] == ["thigh", "shank"] and d["verdicts"] == {"thigh": "pass", "shank": "pass"}
    assert "clock shank: header offset +1.870 s, residual +37" in r.output  # stderr
    assert sorted(p.name for p in out.iterdir()) == [
        "calibration.shank.json",
        "calibration.thigh.json",
        "fused.mcap",
        "report.html",
        "run.json",
        "session.mcap",
    ]
    html = (out / "report.html").read_text(encoding="utf-8")
    assert html.count('<section class="sensor"') == 2
    assert 'id="sensor-thigh"' in html and 'id="sensor-shank"' in html and "Clock alignment" in html
    assert html.count("<svg") >= 4 and html.rstrip().endswith("</html>")
    i, j = html.index('id="sensor-thigh"'), html.index('id="sensor-shank"')
    assert "SIM-00003" in html[i:j] and "SIM-99999" in html[j:]
    ms = read_multi_session(out / "fused.mcap")
    assert ms.names == ("thigh", "shank") and all(ms.calibration(n) is not None for n in ms.names)
    assert set(ms.sensors["shank"].orientations) == {"paper"}
    manifest = json.loads((out / "run.json").read_text())
    assert manifest["status"] == "ok" and set(manifest["outputs"]) >= {
        "session.mcap",
        "fused.mcap",
        "report.html",
    }
    # a second run into the same folder needs --overwrite
    r = invoke(*run)
    assert r.exit_code == 1 and "outputs exist" in r.output and "--overwrite" in r.output


def test_run_refusals(pair_files, tmp_path):
    thigh, shank = pair_files
    r = invoke("run", thigh, *_sensors(thigh, shank), "-o", tmp_path / "o")
    assert r.exit_code == 2 and "not both" in r.output
    r = invoke("run", "-o", tmp_path / "o")
    assert r.exit_code == 2 and "Missing argument 'RAW'" in r.output
    r = invoke("run", *_sensors(thigh, shank), "--sweep", thigh, "-o", tmp_path / "o")
    assert r.exit_code == 1 and "sweep belongs to one device" in r.output
    assert not (tmp_path / "o").exists()


def test_commands_without_multi_sensor_support_refuse_with_the_reason(session_mcap, tmp_path):
    # omotion report reads every sensor of a multi-sensor fused file (tests/anatomy/test_joint_report.py);
    # a session file has no orientations: refused with the command that makes them, never half a report
    r = invoke("report", session_mcap, "-o", tmp_path / "r.html")
    assert r.exit_code == 1, r.output
    assert "sensor thigh: the sensor has no orientation" in r.output and "run omotion fuse" in r.output
    assert not (tmp_path / "r.html").exists()
    r = invoke("ingest", session_mcap, "-o", tmp_path / "again")
    assert r.exit_code == 1 and "multi-sensor session" in r.output
