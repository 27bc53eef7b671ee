"""`omotion fuse` and `omotion bench` through click's CliRunner: outputs, exit codes and messages."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from omotion.cli.main import cli
from omotion.mcap import read_fused, write_session
from omotion.records import Calibration, GateResult, MagCalibration


def _load_generator():
    """The fusion tests' tiny generator, loaded by path under its own name (no conftest clash)."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "fusion" / "conftest.py"
    spec = importlib.util.spec_from_file_location("omotion_fusion_test_generator", path)
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod


rotation_about = _load_generator().rotation_about


@pytest.fixture
def session(tmp_path):
    rec = rotation_about(2, 1.0, acc_noise=0.01, gyr_noise=0.001, mag_noise=0.2, seed=1)
    return write_session(rec, tmp_path / "session.mcap"), rec


def _cal_file(tmp_path, serial="OM9-TEST"):
    cal = Calibration(
        mag=MagCalibration(method="test", offset_ut=np.zeros(3), fitting=np.eye(3), field_ut=48.0),
        gyro_bias_rad_s=np.zeros(3),
        gate=GateResult("pass"),
        source={"session": "cal"},
        device={"serial": serial},
    )
    p = tmp_path / f"cal-{serial}.json"
    p.write_text(cal.to_json(), encoding="utf-8")
    return p


def test_fuse_writes_every_filter(session, tmp_path):
    path, rec = session
    out = tmp_path / "fused.mcap"
    r = CliRunner().invoke(
        cli,
        [
            "fuse",
            str(path),
            "--calibration",
            str(_cal_file(tmp_path)),
            "--filter",
            "paper,ecompass",
            "--param",
            "paper.tilt_noise_deg=2.0",
            "-o",
            str(out),
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    summary = json.loads(r.output)
    assert summary["filters"] == ["paper", "ecompass"] and summary["samples"] == len(rec)
    fused = read_fused(out)
    assert set(fused.orientations) == {"paper", "ecompass"}
    o = fused.orientations["paper"]
    assert len(o) == len(rec) and o.params["tilt_noise_deg"] == 2.0
    assert fused.calibration is not None


def test_fuse_refuses_to_overwrite_and_other_device(session, tmp_path):
    path, _ = session
    out = tmp_path / "fused.mcap"
    out.write_bytes(b"x")
    r = CliRunner().invoke(cli, ["fuse", str(path), "--filter", "ecompass", "-o", str(out)])
    assert r.exit_code == 1 and "exists" in r.output
    r = CliRunner().invoke(
        cli,
        [
            "fuse",
            str(path),
            "--calibration",
            str(_cal_file(tmp_path, "OM9-OTHER")),
            "--filter",
            "ecompass",
            "-o",
            str(tmp_path / "f2.mcap"),
        ],
    )
    assert r.exit_code == 1 and "another device" in r.output and "OM9-OTHER" in r.output


def test_fuse_bad_options(session, tmp_path):
    path, _ = session
    r = CliRunner().invoke(
        cli, ["fuse", str(path), "--param", "tilt_noise_deg=2", "-o", str(tmp_path / "a.mcap")]
    )
    assert r.exit_code == 2 and "filter.key=value" in r.output
    r = CliRunner().invoke(cli, ["fuse", str(path), "--filter", "nope", "-o", str(tmp_path / "b.mcap")])
    assert r.exit_code == 2 and "unknown filter 'nope'" in r.output and "known filters: " in r.output
    r = CliRunner().invoke(
        cli,
        [
            "fuse",
            str(path),
            "--filter",
            "paper",
            "--param",
            "paper.bogus=1",
            "-o",
            str(tmp_path / "c.mcap"),
        ],
    )
    assert r.exit_code == 1 and "unknown parameter" in r.output and "bogus" in r.output


def test_fuse_lists_filters(session, tmp_path):
    path, _ = session
    r = CliRunner().invoke(cli, ["fuse", str(path), "--list-filters"])
    assert r.exit_code == 0 and "paper" in r.output and "madgwick" in r.output
    r = CliRunner().invoke(cli, ["fuse", str(path)])
    assert r.exit_code == 2 and "Missing option '-o' / '--output'" in r.output


def test_bench_table1_prints_the_paper_rows():
    r = CliRunner().invoke(cli, ["bench", "table1", "--filter", "paper,ecompass"])
    assert r.exit_code == 0, r.output
    assert "10.25" in r.output and "13.09" in r.output and "paper" in r.output and "ecompass" in r.output
    r = CliRunner().invoke(cli, ["bench", "table1", "--filter", "paper", "--json"])
    rows = json.loads(r.output)["rows"]
    assert {row["pitch_deg"] for row in rows} == {30.0, 60.0, 70.0, 80.0, 85.0, 89.0}


def test_bench_speed_and_broad_errors(tmp_path):
    r = CliRunner().invoke(cli, ["bench", "speed", "--filter", "ecompass", "--samples", "2000", "--json"])
    assert r.exit_code == 0, r.output
    names = [row["name"] for row in json.loads(r.output)]
    assert "ecompass" in names and any("filterpy" in n for n in names)
    r = CliRunner().invoke(cli, ["bench", "broad", str(tmp_path)])
    assert r.exit_code == 1 and "no BROAD trials found" in r.output


def test_broad_table_aligns_long_trial_names_and_compares_with_vqf():
    from omotion.cli.bench import format_broad
    from omotion.evaluation import BroadRow

    rows = [
        BroadRow("02_undisturbed_slow_rotation_with_breaks_B", "smoother", 0.5, 0.4, 0.3, 99.0),
        BroadRow("02_undisturbed_slow_rotation_with_breaks_B", "vqf", 1.0, 0.9, 0.4, None),
        BroadRow("35_x", "smoother", 1.5, 1.3, 0.6, 96.0),
        BroadRow("35_x", "vqf", 1.1, 0.9, 0.6, None),
        BroadRow("mean", "smoother", 1.0, 0.85, 0.45, 97.5),
        BroadRow("mean", "vqf", 1.05, 0.9, 0.5, None),
    ]
    lines = format_broad(rows).splitlines()
    table = lines[1:7]
    # every column starts at the same place however long the trial name
    starts = {line.index("smoother" if "smoother" in line else "vqf") for line in table[1:]}
    assert len(starts) == 1 and table[0].index("filter") == starts.pop()
    assert lines[-1] == "smoother vs vqf, total: better on 1 of 2 trials, worst difference +0.40 (35_x)"


def test_fuse_without_a_magnetometer_says_heading_unavailable(tmp_path):
    """Each filter's heading_available is said (text and --json) though no estimate is kept."""
    import dataclasses

    rec = rotation_about(2, 1.0, acc_noise=0.01, gyr_noise=0.001, mag_noise=0.2, seed=1)
    path = write_session(dataclasses.replace(rec, mag=None), tmp_path / "nomag.mcap")
    for extra in ([], ["--json"]):
        out = tmp_path / f"fused{len(extra)}.mcap"
        r = CliRunner().invoke(cli, ["fuse", str(path), "--filter", "madgwick", "-o", str(out), *extra])
        assert r.exit_code == 0, r.output
        if extra:
            assert json.loads(r.output)["heading_available"] == {"madgwick": False}
        else:
            assert "madgwick: no magnetometer, heading unavailable" in r.output
        assert read_fused(out).orientations["madgwick"].heading_available is False
