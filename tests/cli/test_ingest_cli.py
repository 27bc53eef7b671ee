"""`omotion ingest`: exit codes, messages, outputs (CliRunner)."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from omotion.cli.main import cli
from omotion.ingest import RawVariant, write_raw
from omotion.records import Truth

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "ingest"))
from raw_helpers import quantized_recording  # noqa: E402


def _run(*args: str):
    return CliRunner().invoke(cli, list(args), catch_exceptions=False)


def _raw(
    tmp_path: Path, name: str = "a.txt", session: str = "S1", variant: RawVariant | None = None, n: int = 50
) -> Path:
    rec = quantized_recording(n, seed=len(name))
    rec = dataclasses.replace(rec, info=dataclasses.replace(rec.info, session=session))
    return write_raw(rec, tmp_path / name, variant or RawVariant())


def test_ingest_writes_one_mcap_per_input(tmp_path):
    a = _raw(tmp_path, "a.txt", "S1")
    b = _raw(tmp_path, "b.txt", "S2", RawVariant(delimiter=";", decimal_comma=True, truncate_last_line=True))
    out = tmp_path / "out"
    res = _run("ingest", str(a), str(b), "-o", str(out))
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in out.iterdir()) == ["S1.mcap", "S2.mcap"]
    assert "S1: 50 samples, 100 Hz, 0.5 s, 0 findings (0 rows skipped)" in res.stdout
    assert "S2: 49 samples, 100 Hz, 0.5 s, 1 finding (1 row skipped)" in res.stdout
    from omotion.ingest import read_session

    back = read_session(out / "S2.mcap")
    assert len(back) == 49 and back.info.session == "S2"
    assert [f.kind for f in back.qc.findings] == ["truncated_line"]


def test_refuses_to_overwrite_without_flag(tmp_path):
    a = _raw(tmp_path)
    out = tmp_path / "out"
    assert _run("ingest", str(a), "-o", str(out)).exit_code == 0
    before = (out / "S1.mcap").read_bytes()
    res = _run("ingest", str(a), "-o", str(out))
    assert res.exit_code == 1
    assert "output exists" in res.stderr and "overwrite" in res.stderr
    assert (out / "S1.mcap").read_bytes() == before
    assert _run("ingest", str(a), "-o", str(out), "--overwrite").exit_code == 0


def test_failed_input_does_not_stop_the_others(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("# acc_unit: furlong\ntime_ms,acc_x,acc_y,acc_z,gyr_x,gyr_y,gyr_z\n0,1,2,3,4,5,6\n")
    good = _raw(tmp_path, "good.txt", "G1")
    out = tmp_path / "out"
    res = _run("ingest", str(bad), str(tmp_path / "missing.txt"), str(good), "-o", str(out))
    assert res.exit_code == 1
    assert "Error: bad.txt:1: unknown acc_unit; expected one of g, m/s2, lsb, found 'furlong'" in res.stderr
    assert "raw file not found" in res.stderr
    assert (out / "G1.mcap").is_file() and len(list(out.iterdir())) == 1


def test_strict_and_json(tmp_path):
    p = _raw(tmp_path, variant=RawVariant(truncate_last_line=True))
    out = tmp_path / "out"
    res = _run("ingest", str(p), "-o", str(out), "--strict", "--json")
    assert res.exit_code == 1
    doc = json.loads(res.stdout)
    assert doc["failed"] == 1 and "strict mode: last line cut short" in doc["outputs"][0]["error"]
    res = _run("ingest", str(p), "-o", str(out), "--json")
    assert res.exit_code == 0
    doc = json.loads(res.stdout)
    (entry,) = doc["outputs"]
    assert entry["session"] == "S1" and entry["samples"] == 49 and entry["findings"] == 1
    assert entry["truth"] is False


def test_unit_option_contradicting_header(tmp_path):
    p = _raw(tmp_path)
    res = _run("ingest", str(p), "-o", str(tmp_path / "o"), "--acc-unit", "m/s2")
    assert res.exit_code == 1
    assert "the header contradicts the option acc_unit" in res.stderr


def test_truth_sidecar_attached(tmp_path):
    from omotion import simulation as simulator

    rec = quantized_recording(40, seed=4)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (40, 1))
    rec = dataclasses.replace(rec, truth=Truth(quat=q, movement=np.ones(40, bool), source="simulator"))
    p = write_raw(rec, tmp_path / "sim.txt")
    simulator.save_truth(rec, p)
    res = _run("ingest", str(p), "-o", str(tmp_path / "o"), "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["outputs"][0]["truth"] is True


def test_generic_format_and_profile(tmp_path):
    p = tmp_path / "phone.csv"
    p.write_text("t_s,ax,ay,az,gx,gy,gz\n" + "".join(f"{i * 0.01:.2f},0,0,9.81,0,0,0\n" for i in range(20)))
    res = _run(
        "ingest",
        str(p),
        "-o",
        str(tmp_path / "o"),
        "--format",
        "generic",
        "--start-time",
        "2026-01-01T00:00:00Z",
        "--sample-rate-hz",
        "100",
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "o" / "phone.mcap").is_file()


@pytest.mark.parametrize(
    "args, msg",
    [
        (["ingest", "x.txt"], "Missing option '-o'"),
        (["ingest", "-o", "out"], "Missing argument 'RAW...'"),
        (["ingest", "x.txt", "-o", "out", "--acc-unit", "furlong"], "Invalid value for '--acc-unit'"),
        (
            ["ingest", "x.txt", "-o", "out", "--format", "broad", "--profile", "o-motion"],
            "--format broad takes no --profile",
        ),
    ],
)
def test_usage_errors_exit_2(tmp_path, monkeypatch, args, msg):
    monkeypatch.chdir(tmp_path)
    res = _run(*args)
    assert res.exit_code == 2 and msg in res.output


def test_broad_format(tmp_path):
    import h5py

    p = tmp_path / "trial_01.hdf5"
    with h5py.File(p, "w") as f:
        for key, w in (("imu_acc", 3), ("imu_gyr", 3), ("imu_mag", 3), ("opt_quat", 4)):
            f[key] = np.full((30, w), 0.5)
        f["movement"] = np.ones(30, dtype=bool)
        f.attrs["sampling_rate"] = 285.714
    res = _run("ingest", "--format", "broad", str(p), "-o", str(tmp_path / "o"), "--json")
    assert res.exit_code == 0, res.output
    entry = json.loads(res.stdout)["outputs"][0]
    assert entry["session"] == "trial_01" and entry["samples"] == 30 and entry["truth"] is True


def test_two_inputs_with_one_session_name(tmp_path):
    a = _raw(tmp_path, "a.txt", "S1")
    b = _raw(tmp_path, "b.txt", "S1")
    out = tmp_path / "out"
    res = _run("ingest", str(a), str(b), "-o", str(out), "--overwrite")
    assert res.exit_code == 1
    assert "b.txt: session 'S1' was already written from a.txt in this run" in res.stderr
    assert [p.name for p in out.iterdir()] == ["S1.mcap"]


def test_session_name_is_made_safe_for_a_file_name(tmp_path):
    p = _raw(tmp_path, "a.txt", "../../etc/S1: knee")
    out = tmp_path / "out"
    res = _run("ingest", str(p), "-o", str(out))
    assert res.exit_code == 0, res.output
    assert [q.name for q in out.iterdir()] == ["_.._etc_S1_ knee.mcap"]


def test_profile_path_option(tmp_path):
    prof = tmp_path / "lab.toml"
    prof.write_text(
        'name = "lab"\n[units]\nacc = "m/s2"\ngyr = "rad/s"\n[columns]\nacc = ["AX", "AY", "AZ"]\n'
        'gyr = ["GX", "GY", "GZ"]\n[time]\nt_ms = "ms"\n'
    )
    p = tmp_path / "lab.csv"
    p.write_text("t_ms;AX;AY;AZ;GX;GY;GZ\n" + "".join(f"{i * 5};0;0;9,81;0;0;0,1\n" for i in range(40)))
    res = _run(
        "ingest",
        str(p),
        "-o",
        str(tmp_path / "o"),
        "--profile",
        str(prof),
        "--json",
        "--start-time",
        "2026-05-01T08:00:00+03:00",
    )
    assert res.exit_code == 0, res.output
    entry = json.loads(res.stdout)["outputs"][0]
    assert entry["samples"] == 40 and entry["rate_hz"] == pytest.approx(200.0)
