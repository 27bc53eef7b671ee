"""Every command opens its inputs with open_recording: ``run``, ``batch`` and ``calibrate`` accept every
format ``ingest`` accepts (a BROAD trial, which ``run`` used to reject, and a simulated raw export).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from click.testing import CliRunner

from omotion.cli.main import cli

DATA = Path(os.environ.get("OMOTION_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))
BROAD = DATA / "broad" / "data_hdf5" / "02_undisturbed_slow_rotation_B.hdf5"


@pytest.fixture()
def raw(tmp_path):
    from omotion.ingest import write_raw
    from omotion.simulation import save_truth, simulate

    rec = simulate("arm-raise", duration_s=10.0, sample_rate_hz=50.0, seed=4, subject="S01")
    p = write_raw(rec, tmp_path / "study" / "a.txt")
    save_truth(rec, p)
    return p


def _broad():
    if not BROAD.is_file():
        pytest.skip(f"BROAD trial not found: {BROAD} (set OMOTION_DATA or add ../shared/data)")
    return BROAD


@pytest.mark.slow
def test_run_on_a_simulated_raw_export(raw, tmp_path):
    out = tmp_path / "run"
    res = CliRunner().invoke(cli, ["run", str(raw), "-o", str(out), "--filter", "ecompass", "--no-pdf"])
    assert res.exit_code == 0, res.output
    man = json.loads((out / "run.json").read_text())
    assert man["status"] == "ok" and "truth_sha256" in man  # the truth sidecar was found and keyed
    assert (out / "fused.mcap").is_file() and (out / "report.html").is_file()


@pytest.mark.slow
@pytest.mark.dataset
def test_run_on_a_broad_trial(tmp_path):
    trial = _broad()
    out = tmp_path / "run"
    res = CliRunner().invoke(
        cli, ["run", str(trial), "-o", str(out), "--filter", "ecompass", "--no-pdf", "--json"]
    )
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout)
    assert Path(info["report"]).is_file()
    from omotion.ingest import read_session

    rec = read_session(out / "session.mcap")
    assert rec.info.session == trial.stem and rec.truth is not None and rec.truth.source == "optical"


@pytest.mark.slow
@pytest.mark.dataset
def test_batch_on_a_study_of_raw_export_and_broad_trial(raw, tmp_path):
    trial = _broad()
    study = raw.parent
    (study / trial.name).symlink_to(trial)  # the dataset is read where it is, never copied
    res = CliRunner().invoke(
        cli, ["batch", str(study), "-o", str(tmp_path / "b"), "--filter", "ecompass", "--no-pdf", "--json"]
    )
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout)
    assert info["ok"] == 2 and info["failed"] == 0
    assert {s["input"] for s in info["sessions"]} == {"a.txt", trial.name}


def test_calibrate_reads_a_raw_export_directly(tmp_path):
    from omotion.ingest import write_raw
    from omotion.simulation import simulate

    sweep = write_raw(simulate("figure8", seed=3), tmp_path / "sweep.txt")
    out = tmp_path / "cal.json"
    res = CliRunner().invoke(cli, ["calibrate", str(sweep), "-o", str(out), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["calibration"]["source"]["session"] == "SIM01-figure8"
    assert out.is_file()


def test_ingest_rejects_an_unknown_format_with_exit_1(tmp_path):
    blob = tmp_path / "x.bin"
    blob.write_bytes(b"\x00\x01binary")
    res = CliRunner().invoke(cli, ["ingest", str(blob), "-o", str(tmp_path / "o")])
    assert res.exit_code == 1
    assert "x.bin: unknown recording format" in res.output and "found a binary file" in res.output


def test_batch_discovers_broad_trials_and_tyrex_folders_as_one_session_each(tmp_path):
    from omotion.batch import discover_sessions

    study = tmp_path / "study"
    tyrex = study / "phone" / "calib_mag_X"
    tyrex.mkdir(parents=True)
    for name in ("magnetometer.txt", "accelerometer.txt", "gyroscope.txt"):
        (tyrex / name).write_text("0 1 2 3\n")
    (study / "trial.hdf5").write_bytes(b"\x89HDF\r\n\x1a\n")
    (study / "a.txt").write_text("x")
    (study / "a.truth.npz").write_bytes(b"PK")
    found = [p.relative_to(study).as_posix() for p in discover_sessions(study)]
    assert found == ["a.txt", "phone/calib_mag_X", "trial.hdf5"]
    assert discover_sessions(study, exclude=[study / "phone"]) == [study / "a.txt", study / "trial.hdf5"]
