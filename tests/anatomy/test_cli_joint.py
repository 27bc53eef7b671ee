"""``omotion run --sensor thigh=A --sensor shank=B --joint knee`` as a process, on the chain simulator's
two sensors written as raw O-Motion exports: the CSV against the true knee angles, the fused file's
``/joint/knee/angles`` topics decoded (by omotion's reader and by hand from the CDR bytes), the report's
joint section, and the refusals (no thigh sensor, no swings, uncalibrated magnetometers).
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from omotion.anatomy import JointCalibration
from omotion.calibration.store import calibrate_with_store
from omotion.ingest import write_raw
from omotion.jointrun import CSV_COLUMNS
from omotion.mcap import read_multi_session
from omotion.simulation import simulate
from omotion.simulation.chain import simulate_chain

from .conftest import decode_vector3_stamped, omotion

#: The default clock alignment (``--clock-align gyro``: on the calibration movement); the two files'
#: headers name different sessions (SIM01-chain-thigh, ...-shank), hence ``--session``.
CLOCK = ("--session", "SIM01")


@pytest.fixture(scope="module")
def leg(cli_leg):
    return cli_leg


@pytest.fixture(scope="module")
def leg_files(leg, tmp_path_factory):
    """THIGH.txt, SHANK.txt and a device store holding each device's figure-8 sweep calibration."""
    d = tmp_path_factory.mktemp("joint_raw")
    store = d / "store"
    for name in ("thigh", "shank"):
        sweep = simulate("figure8", seed=77, device_seed=leg.params["sensors"][name]["device_seed"])
        calibrate_with_store(sweep, root=store)
    return (
        write_raw(leg.recordings["thigh"], d / "THIGH.txt"),
        write_raw(leg.recordings["shank"], d / "SHANK.txt"),
        store,
    )


def _run(leg_files, out: Path, *extra: str) -> subprocess.CompletedProcess:
    thigh, shank, store = leg_files
    return omotion(
        "run", "--sensor", f"thigh={thigh}", "--sensor", f"shank={shank}", "--joint", "knee",
        "--filter", "ekf", "--no-pdf", *CLOCK, *extra, "-o", out, store=store,
    )  # fmt: skip


@pytest.fixture(scope="module")
def run_mag(leg_files, tmp_path_factory):
    out = tmp_path_factory.mktemp("joint_run")
    return _run(leg_files, out), out


@pytest.fixture(scope="module")
def run_nomag(leg_files, tmp_path_factory):
    out = tmp_path_factory.mktemp("joint_run_nomag")
    return _run(leg_files, out, "--no-mag"), out


def _csv(path: Path) -> np.ndarray:
    head = path.read_text().splitlines()[0]
    assert tuple(head.split(",")) == CSV_COLUMNS
    return np.loadtxt(path, delimiter=",", skiprows=1)


def _flexion_rmse(leg, d: np.ndarray) -> float:
    true = np.interp(d[:, 0], leg.t_s, leg.joint_angles_deg[:, 0])
    return float(np.sqrt(np.mean((d[:, 1] - true) ** 2)))


def test_knee_run_writes_csv_topic_calibration_and_report(leg, run_mag):
    proc, out = run_mag
    assert proc.returncode == 0, proc.stderr
    assert "knee (right): calibration pass" in proc.stderr
    # the default clock alignment: on the swings after the pose, the residual of one clock (the
    # simulator's) within a tenth of a sample
    assert "over the calibration movement" in proc.stderr, proc.stderr
    clock = json.loads((out / "run.json").read_text())["alignment"]["sensors"][1]
    assert clock["window"] == "calibration" and abs(clock["residual_offset_s"]) < 1e-3, clock
    d = _csv(out / "joint_knee.csv")
    # the thigh's samples inside the shank's span (the clock alignment's cut: a sample at most)
    assert len(leg.t_s) - 2 <= len(d) <= len(leg.t_s)
    rmse = _flexion_rmse(leg, d)
    assert rmse <= 2.0, rmse  # the target, with unknown mountings (±30°) and soft tissue
    assert np.all(d[:, 4:] > 0) and np.all(np.isfinite(d[:, 4:]))

    # the fused file: read back by omotion's reader, and decoded from its CDR bytes
    ms = read_multi_session(out / "fused.mcap")
    j = ms.joints["knee"]
    assert (j.side, j.no_mag) == ("right", False)
    assert np.max(np.abs(j.angles_deg - d[:, 1:4])) < 1e-4 and np.max(np.abs(j.sigma_deg - d[:, 4:])) < 1e-4
    t0 = min(ms.recording("thigh").time_ns[0], ms.recording("shank").time_ns[0])
    assert np.allclose((j.time_ns - t0) / 1e9, d[:, 0], atol=1e-6)
    tt, vec, schema = decode_vector3_stamped(out / "fused.mcap", "/joint/knee/angles")
    assert schema == "geometry_msgs/msg/Vector3Stamped"
    assert np.array_equal(tt, j.time_ns)
    assert np.allclose(np.rad2deg(vec), d[:, 1:4], atol=1e-4)  # radians on the wire
    _, sig, _ = decode_vector3_stamped(out / "fused.mcap", "/joint/knee/angles_sigma")
    assert np.allclose(np.rad2deg(sig), d[:, 4:], atol=1e-4)

    # the joint calibration: its own file and the fused file's metadata, the same record
    cal = JointCalibration.from_dict(json.loads((out / "joint.knee.json").read_text()))
    assert cal.gate.verdict == "pass" and cal.swings >= 5
    assert j.calibration == cal.to_dict()

    manifest = json.loads((out / "run.json").read_text())
    assert {"joint.knee.json", "joint_knee.csv"} <= set(manifest["outputs"])
    assert manifest["joint"]["verdict"] == "pass"

    html = (out / "report.html").read_text()
    start = html.index('id="joint-knee"')
    assert start < html.index('id="clock-alignment"') < html.index('id="sensor-thigh"')
    section = html[start : html.index("</section>", start)]
    for words in (
        "Right knee",
        "Range of motion",
        "Repetitions",
        "peak flexion",
        "Calibration quality",
        "<svg",
    ):
        assert words in section, words
    assert "Sensor thigh: calibration verdict" in section and "Sensor shank: calibration verdict" in section


def test_knee_run_without_magnetometers(leg, run_nomag):
    proc, out = run_nomag
    assert proc.returncode == 0, proc.stderr
    d = _csv(out / "joint_knee.csv")
    rmse = _flexion_rmse(leg, d)
    assert rmse <= 3.0, rmse
    ms = read_multi_session(out / "fused.mcap")
    assert ms.joints["knee"].no_mag
    assert ms.recording("thigh").mag is None  # fused 6-D
    assert "without magnetometer" in (out / "report.html").read_text()


def test_a_session_without_a_thigh_sensor_is_refused(leg_files, tmp_path):
    thigh, shank, store = leg_files
    proc = omotion(
        "run", "--sensor", f"femur={thigh}", "--sensor", f"shank={shank}", "--joint", "knee",
        "-o", tmp_path / "out", store=store,
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    assert "no sensor thigh" in proc.stderr and "--sensor thigh=FILE" in proc.stderr
    assert not (tmp_path / "out").exists()


def test_an_unknown_joint_is_refused(leg_files, tmp_path):
    thigh, shank, store = leg_files
    proc = omotion(
        "run", "--sensor", f"thigh={thigh}", "--sensor", f"shank={shank}", "--joint", "knee:middle",
        "-o", tmp_path / "out", store=store,
    )  # fmt: skip
    assert proc.returncode == 1 and "unknown joint" in proc.stderr and "knee[:left|right]" in proc.stderr


def _chain_run(tmp_path: Path, sim, *extra: str) -> tuple[subprocess.CompletedProcess, Path]:
    a = write_raw(sim.recordings["thigh"], tmp_path / "THIGH.txt")
    b = write_raw(sim.recordings["shank"], tmp_path / "SHANK.txt")
    out = tmp_path / "out"
    proc = omotion(
        "run", "--sensor", f"thigh={a}", "--sensor", f"shank={b}", "--joint", "knee", "--no-mag",
        "--filter", "ekf", "--no-pdf", *CLOCK, *extra, "-o", out, store=tmp_path / "store",
    )  # fmt: skip
    return proc, out


def _no_result(out: Path) -> bool:
    return not any((out / n).exists() for n in ("fused.mcap", "joint_knee.csv", "report.html", "run.json"))


def test_a_session_without_swings_is_refused_with_reasons(tmp_path):
    # a 9 s still pose, no swings, 1 s of walking onset: too little motion for the joint axis
    proc, out = _chain_run(tmp_path, simulate_chain(duration_s=12.0, seed=3, n_swings=0, still_s=9.0))
    assert proc.returncode == 1, proc.stderr
    assert "knee calibration refused" in proc.stderr and "too little motion" in proc.stderr
    assert "repeat the swings" in proc.stderr
    assert _no_result(out)  # refused before any output


def test_walking_instead_of_swings_is_refused(tmp_path):
    # no swings, walking straight after the pose. By default the clock alignment refuses first: gait is
    # no clock measurement for two segments (r = 0.34 measured)
    sim = simulate_chain(duration_s=40.0, seed=3, n_swings=0)
    proc, out = _chain_run(tmp_path, sim)
    assert proc.returncode == 1, proc.stderr
    assert "clock alignment failed" in proc.stderr and "over the calibration movement" in proc.stderr
    assert "r = " in proc.stderr
    assert _no_result(out)
    # on the headers' clocks the joint calibration refuses the strides as swings (before: it passed,
    # and the knee read -44.6° of hyperextension; the anatomical range stays the last guard)
    (tmp_path / "header").mkdir()
    proc, out = _chain_run(tmp_path / "header", sim, "--clock-align", "header")
    assert proc.returncode == 1, proc.stderr
    assert "knee calibration refused" in proc.stderr or "outside the anatomical range" in proc.stderr
    assert _no_result(out)


def test_uncalibrated_magnetometers_switch_to_the_hinge_heading(leg, leg_files, tmp_path):
    # no calibration in the device store: the magnetometers as recorded would give flexion RMSE 12°
    # (measured); the joint's heading comes from the hinge instead, and every output says so
    thigh, shank, _ = leg_files
    out = tmp_path / "out"
    proc = omotion(
        "run", "--sensor", f"thigh={thigh}", "--sensor", f"shank={shank}", "--joint", "knee",
        "--filter", "ekf", "--no-pdf", *CLOCK, "-o", out, store=tmp_path / "empty-store",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "heading from the hinge (automatic --no-mag)" in proc.stderr
    assert "sensor thigh: magnetometer not calibrated" in proc.stderr
    d = _csv(out / "joint_knee.csv")
    assert _flexion_rmse(leg, d) <= 3.0
    j = json.loads((out / "run.json").read_text())["joint"]
    assert j["no_mag"] and "magnetometer not calibrated" in j["no_mag_reason"]
    track = read_multi_session(out / "fused.mcap").joints["knee"]
    assert track.no_mag and track.no_mag_reason == j["no_mag_reason"]
    html = (out / "report.html").read_text()
    section = html[html.index('id="joint-knee"') :]
    assert "Magnetometers not used" in section[: section.index("</section>")]


def test_fuse_joint_on_the_session_equals_the_run(run_mag, tmp_path):
    from click.testing import CliRunner

    from omotion.cli.main import cli

    _, out = run_mag
    fused = tmp_path / "fused.mcap"
    args = ["fuse", out / "session.mcap", "--calibration", out / "calibration.json", "--filter", "ekf"]
    r = CliRunner().invoke(cli, [*map(str, args), "--joint", "knee", "-o", str(fused)])
    assert r.exit_code == 0, r.output
    assert "knee (right): calibration pass" in r.output and "/joint/knee/angles" in r.output
    j = read_multi_session(fused).joints["knee"]
    d = _csv(out / "joint_knee.csv")
    assert np.max(np.abs(j.angles_deg - d[:, 1:4])) < 1e-3
    # the elbow needs upper_arm and forearm: named, exit 1, nothing written
    r = CliRunner().invoke(cli, [*map(str, args), "--joint", "elbow", "-o", str(tmp_path / "e.mcap")])
    assert r.exit_code == 1 and "no sensor upper_arm or forearm" in r.output, r.output
    assert not (tmp_path / "e.mcap").exists()
    # with the magnetometers, but no calibration for them: the hinge heading, said (never hard iron in)
    r = CliRunner().invoke(
        cli, ["fuse", str(out / "session.mcap"), "--joint", "knee", "-o", str(tmp_path / "m.mcap")]
    )
    assert r.exit_code == 0, r.output
    assert "heading from the hinge (automatic --no-mag): sensor thigh" in r.output, r.output
    assert read_multi_session(tmp_path / "m.mcap").joints["knee"].no_mag


def test_one_sensor_run_is_unchanged(leg_files, tmp_path):
    thigh, _, store = leg_files
    out = tmp_path / "one"
    proc = omotion("run", thigh, "--filter", "ekf", "--no-pdf", "-o", out, store=store)
    assert proc.returncode == 0, proc.stderr
    files = {p.name for p in out.iterdir() if not p.name.startswith(".")}
    assert files == {"session.mcap", "calibration.json", "fused.mcap", "report.html", "run.json"}, files
    assert set(json.loads((out / "run.json").read_text())["outputs"]) == files - {"run.json"}
    html = (out / "report.html").read_text()
    assert 'id="joint-' not in html
    with open(out / "fused.mcap", "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert not any(t.startswith("/joint/") for t in topics)
    # --joint without --sensor is a usage error
    proc = omotion("run", thigh, "--joint", "knee", "-o", tmp_path / "x", store=store)
    assert proc.returncode == 2 and "--joint needs the joint's two sensors" in proc.stderr


def _two_sensor_recs():
    from omotion.simulation import simulate as sim

    a = sim("figure8", duration_s=12.0, seed=5)
    return {"thigh": a, "shank": sim("figure8", duration_s=12.0, seed=6)}


def test_joint_track_round_trip_and_refusals(tmp_path):
    from omotion.errors import McapFormatError
    from omotion.mcap import JointTrack, write_multi_session

    recs = _two_sensor_recs()
    t = recs["thigh"].time_ns[::10]
    rng = np.random.default_rng(0)
    ang, sig = rng.normal(size=(len(t), 3)), np.abs(rng.normal(size=(len(t), 3)))
    sig[5] = np.nan  # unknown 1σ survives as NaN
    track = JointTrack(
        "knee", t, ang, sig, side="left", no_mag=True, calibration={"joint": "knee", "x": [1.5]}
    )
    p = write_multi_session(recs, tmp_path / "s.mcap", session="S", joints=[track])
    for reader in ("fast", "plain"):
        j = read_multi_session(p, reader=reader).joints["knee"]
        assert np.array_equal(j.time_ns, t) and np.array_equal(j.angles_rad, ang)
        assert np.array_equal(j.sigma_rad, sig, equal_nan=True)
        assert (j.side, j.no_mag, j.calibration) == ("left", True, {"joint": "knee", "x": [1.5]})
    assert read_multi_session(write_multi_session(recs, tmp_path / "n.mcap", session="S")).joints == {}
    bad = JointTrack("knee", t, ang[:-1], sig)
    with pytest.raises(McapFormatError, match=r"joint angles_rad do not match its times.*\(\d+, 3\)"):
        write_multi_session(recs, tmp_path / "b.mcap", session="S", joints=[bad])
    assert not (tmp_path / "b.mcap").exists()


def test_parse_joint_and_the_anatomical_range():
    from omotion.errors import CalibrationError, ConfigError
    from omotion.jointrun import check_anatomical_range, parse_joint

    assert parse_joint("knee") == parse_joint("knee:right")
    e = parse_joint("elbow:left")
    assert (e.joint, e.side, e.proximal, e.distal) == ("elbow", "left", "upper_arm", "forearm")
    with pytest.raises(ConfigError, match="unknown joint"):
        parse_joint("hip")
    k = parse_joint("knee")
    fl = np.linspace(-5.0, 120.0, 1000)
    check_anatomical_range(k, fl)  # a normal knee
    fl[:11] = -30.0  # 1.1 % hyperextended past -20°
    with pytest.raises(CalibrationError, match=r"outside the anatomical range.*1\.1 % outside"):
        check_anatomical_range(k, fl)
    fl[:11] = np.nan  # NaN counts as outside: an angle that is not a number is not a result
    with pytest.raises(CalibrationError, match="1.1 % outside"):
        check_anatomical_range(k, fl)
