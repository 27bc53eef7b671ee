"""`omotion info / doctor / recover` through click's CliRunner: exit codes and messages."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from omotion.cli.main import cli
from omotion.mcap import write_session
from omotion.records import QCFinding, QCReport, Recording, SessionInfo


@pytest.fixture
def session(tmp_path):
    rng = np.random.default_rng(31)
    n = 3000
    t = 1_773_480_125_000_000_000 + np.arange(n, dtype=np.int64) * 10_000_000
    mag = rng.normal(0, 40, (n, 3))
    mag[1::2] = np.nan
    rec = Recording(
        time_ns=t,
        acc=rng.normal(size=(n, 3)),
        gyr=rng.normal(size=(n, 3)),
        mag=mag,
        info=SessionInfo(
            session="S007-arm-02", subject="S007", device="O-Motion 9DOF AHRS", nominal_rate_hz=100.0
        ),
        qc=QCReport(
            rows_read=n + 1,
            rows_kept=n,
            findings=(QCFinding("truncated_line", "warning", "last line cut short", lines=(3013,)),),
        ),
    )
    return write_session(rec, tmp_path / "s.mcap")


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def test_info_human_and_json(session, tmp_path):
    r = run("info", session)
    assert r.exit_code == 0, r.output
    assert "S007-arm-02" in r.output and "/imu/data_raw" in r.output and "truncated_line" in r.output
    assert "100 Hz" in r.output
    r = run("info", "--json", session, session)
    assert r.exit_code == 0
    data = json.loads(r.stdout)
    assert len(data) == 2 and data[0]["samples"] == 3000 and data[0]["subject"] == "S007"


def test_info_on_a_broken_file(session, tmp_path):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(session.read_bytes()[:5000])
    r = run("info", cut)
    assert r.exit_code == 1
    assert "Error:" in r.output and "omotion recover" in r.output


def test_doctor_exit_codes(session, tmp_path):
    r = run("doctor", session)
    assert r.exit_code == 0, r.output
    assert "OK" in r.output
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(session.read_bytes()[: session.stat().st_size // 2])
    r = run("doctor", cut)
    assert r.exit_code == 1
    assert "FAILED" in r.output and "truncated" in r.output
    r = run("doctor", "--json", cut)
    assert r.exit_code == 1
    rep = json.loads(r.stdout)
    assert rep["ok"] is False and rep["checks"]["summary"] == "fail"


def test_recover_exit_codes(session, tmp_path):
    out = tmp_path / "fixed.mcap"
    r = run("recover", session, "-o", out)
    assert r.exit_code == 0, r.output  # nothing lost
    assert "complete" in r.output
    r = run("recover", session, "-o", out)
    assert r.exit_code == 1 and "output exists" in r.output
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(session.read_bytes()[: session.stat().st_size // 2])
    r = run("recover", cut, "-o", out, "--overwrite")
    assert r.exit_code == 3, r.output  # some lost
    assert "partial" in r.output
    r = run("doctor", out)
    assert r.exit_code == 0
    r = run("recover", "--json", cut, "-o", out, "--overwrite")
    assert r.exit_code == 3
    assert json.loads(r.stdout)["status"] == "partial"
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file")
    r = run("recover", junk, "-o", tmp_path / "j.mcap")
    assert r.exit_code == 1  # nothing readable
    assert "nothing recoverable" in r.output
    r = run("recover", cut)
    assert r.exit_code == 2  # usage: -o missing
