"""``omotion calibrate`` through click's CliRunner, on session MCAP files written by the MCAP layer."""

from __future__ import annotations

import json

import pytest
from calsim import make_sweep
from click.testing import CliRunner

from omotion.cli.main import cli

omcap = pytest.importorskip("omotion.mcap", reason="the MCAP layer is not available")


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    d = tmp_path_factory.mktemp("cal_cli")
    good = omcap.write_session(make_sweep(seed=21, session="S-good").recording, d / "good.mcap")
    noisy = make_sweep(seed=22, noise_ut=3.0, session="S-noisy").recording
    bad = omcap.write_session(noisy, d / "bad.mcap")
    return good, bad


def _run(*args):
    return CliRunner().invoke(cli, ["calibrate", *map(str, args)])


def test_writes_the_record_and_a_summary(sessions, tmp_path):
    out = tmp_path / "calibration.json"
    r = _run(sessions[0], "-o", out)
    assert r.exit_code == 0, r.output
    assert "calibration of S-good: PASS" in r.output
    assert "method          ellipsoid (chosen by auto)" in r.output
    assert "gyro bias" in r.output and "rest segment" in r.output
    # a sweep alone has too few static positions for the accelerometer: said, not hidden
    assert "acc calibration not fitted:" in r.output
    d = json.loads(out.read_text(encoding="utf-8"))
    assert d["schema_version"] == 1 and d["gate"]["verdict"] == "pass" and d["source"]["session"] == "S-good"
    r = _run(sessions[0], "-o", out)  # no clobbering
    assert r.exit_code == 1 and "output exists" in r.output
    # the sphere cannot model this soft iron: the gate fails, JSON still on stdout, exit 1, nothing written
    before = out.read_text(encoding="utf-8")
    r = _run(sessions[0], "-o", out, "--overwrite", "--method", "sphere", "--json")
    assert r.exit_code == 1
    j = json.loads(r.stdout)
    assert j["calibration"]["method"] == "sphere" and j["verdict"] == "fail" and j["output"] is None
    assert out.read_text(encoding="utf-8") == before


def test_failed_gate_exits_1_and_writes_nothing(sessions, tmp_path):
    out = tmp_path / "c.json"
    r = _run(sessions[1], "-o", out)
    assert r.exit_code == 1
    assert "calibration failed its quality gate: fail: residual" in r.output
    assert "--force writes it anyway" in r.output
    assert not out.exists()
    r = _run(sessions[1], "-o", out, "--force")
    assert r.exit_code == 0
    assert json.loads(out.read_text(encoding="utf-8"))["gate"]["verdict"] == "fail"


def test_sweep_and_config_options(sessions, tmp_path):
    cfg = tmp_path / "cal.toml"
    cfg.write_text("[gate]\nresidual_ut = 0.1\nresidual_ut_warn = 0.2\n", encoding="utf-8")
    out = tmp_path / "c.json"
    r = _run(sessions[1], "--sweep", sessions[0], "--config", cfg, "-o", out, "--force", "--json")
    assert r.exit_code == 0, r.output
    j = json.loads(r.output)
    assert j["calibration"]["source"]["sweep"] == "S-good"
    assert j["calibration"]["gate"]["thresholds"]["residual_ut"] == 0.1
    assert j["verdict"] == "fail"
    cfg.write_text("[gate]\nbogus = 1\n", encoding="utf-8")
    r = _run(sessions[0], "--config", cfg, "-o", tmp_path / "d.json")
    assert r.exit_code == 1 and "unknown key(s) in [gate]: bogus" in r.output


def test_bad_input_is_a_clean_error(tmp_path):
    rec = make_sweep(seed=23, planar=True, session="S-planar").recording
    p = omcap.write_session(rec, tmp_path / "planar.mcap")
    r = _run(p, "-o", tmp_path / "c.json")
    assert r.exit_code == 1
    assert "lie in a plane" in r.output and "Traceback" not in r.output
    r = _run(p, "-o", tmp_path / "c.json", "--method", "bogus")
    assert r.exit_code == 2


def test_method_choices_are_the_calibration_methods():
    """``--method`` lists its choices literally (importing calibration.params would slow ``--help``):
    they must stay the library's ``METHODS``, in order.
    """
    from omotion.calibration.params import METHODS
    from omotion.cli.calibrate import calibrate as command

    option = next(p for p in command.params if p.name == "method")
    assert tuple(option.type.choices) == METHODS and option.default == METHODS[0]
