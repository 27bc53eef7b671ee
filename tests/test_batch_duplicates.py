"""A study that holds one recording twice (a copied export, an export beside its own session.mcap) is
refused before any session runs: every study statistic would count it twice.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from omotion.batch import RunOptions, run_study
from omotion.cli.main import cli
from omotion.errors import BatchError
from omotion.ingest.rawwrite import write_raw
from omotion.mcap import write_session
from omotion.simulation import simulate
from omotion.studyplan import same_recordings


def _export(folder: Path, name: str, start: str, seed: int = 1) -> Path:
    rec = simulate("arm-raise", duration_s=10.0, sample_rate_hz=50.0, seed=seed, start_time=start)
    return write_raw(rec, folder / name)


def test_same_serial_and_start_are_one_recording():
    ids = [
        ("OM-1", "2026-03-10T10:00:00+03:00"),
        ("OM-1", "2026-03-10T10:00:00+03:00"),
        ("OM-1", "2026-03-11T10:00:00+03:00"),
        ("OM-2", "2026-03-10T10:00:00+03:00"),
        ("", "2026-03-10T10:00:00+03:00"),
        ("", "2026-03-10T10:00:00+03:00"),
        ("OM-3", ""),
    ]
    names = ["a", "b", "c", "d", "e", "f", "g"]
    assert same_recordings(ids, names) == [["a", "b"]]


def test_a_copied_export_is_refused_naming_both_files(tmp_path):
    study = tmp_path / "study"
    (study / "S01").mkdir(parents=True)
    first = _export(study / "S01", "day1.txt", "2026-03-10T10:00:00+03:00")
    _export(study / "S01", "day2.txt", "2026-03-11T10:00:00+03:00")
    shutil.copy(first, study / "S01" / "day1 (copy).txt")
    r = CliRunner().invoke(
        cli, ["batch", str(study), "-o", str(tmp_path / "out"), "--no-pdf", "--filter", "paper"]
    )
    assert r.exit_code == 1, r.output
    assert "same recording is in the study more than once" in r.output
    assert "S01/day1 (copy).txt = S01/day1.txt" in r.output
    assert not (tmp_path / "out" / "study.csv").exists()
    assert not list((tmp_path / "out").glob("S01/*/run.json"))  # no session ran


def test_an_export_beside_its_session_mcap_is_refused(tmp_path):
    study = tmp_path / "study"
    study.mkdir()
    rec = simulate("arm-raise", duration_s=10.0, sample_rate_hz=50.0, seed=2)
    write_raw(rec, study / "s.txt")
    write_session(rec, study / "s.mcap")
    with pytest.raises(BatchError, match=r"found s\.mcap = s\.txt"):
        run_study(study, tmp_path / "out", options=RunOptions(filters=("paper",), pdf=False))
