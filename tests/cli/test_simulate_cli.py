"""``omotion simulate`` through click's CliRunner: outputs, exit codes and messages."""

from __future__ import annotations

import json

import numpy as np
from click.testing import CliRunner

from omotion.cli.main import cli
from omotion.simulation import MOTIONS, VARIANT_SPECS, load_truth_arrays


def run(*args: str):
    return CliRunner().invoke(cli, list(args), catch_exceptions=False)


def test_list_prints_every_motion():
    res = run("simulate", "--list")
    assert res.exit_code == 0
    for name, desc in MOTIONS.items():
        assert name in res.output and desc in res.output
    res = run("simulate", "--list", "--json")
    assert json.loads(res.output) == MOTIONS


def test_writes_raw_and_truth_deterministically(tmp_path):
    args = ("simulate", "--motion", "knee-flexion", "--duration", "10", "--seed", "4")
    res = run(*args, "-o", str(tmp_path / "a"))
    assert res.exit_code == 0, res.output
    raw = tmp_path / "a" / "SIM01-knee-flexion.txt"
    truth = tmp_path / "a" / "SIM01-knee-flexion.truth.npz"
    assert raw.is_file() and truth.is_file()
    assert f"wrote {raw}" in res.output and "1000 samples" in res.output
    text = raw.read_text(encoding="utf-8")
    assert "# session: SIM01-knee-flexion" in text and "# sample_rate_hz: 100" in text
    lines = text.splitlines()
    header_row = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    assert lines[header_row].startswith("time_ms,acc_x,acc_y,acc_z,gyr_x")
    assert len(lines) == header_row + 1 + 1000
    assert run(*args, "-o", str(tmp_path / "b")).exit_code == 0
    assert raw.read_bytes() == (tmp_path / "b" / raw.name).read_bytes()
    assert truth.read_bytes() == (tmp_path / "b" / truth.name).read_bytes()
    t = load_truth_arrays(truth)
    assert t["params"]["seed"] == 4 and t["quat"].shape == (1000, 4)


def test_no_clobber_without_overwrite(tmp_path):
    args = ("simulate", "--motion", "rest", "--duration", "5", "-o", str(tmp_path))
    assert run(*args).exit_code == 0
    before = (tmp_path / "SIM01-rest.txt").read_bytes()
    res = run(*args[:-2], "--seed", "9", "-o", str(tmp_path))
    assert res.exit_code == 1
    assert "output exists (use --overwrite)" in res.output and "SIM01-rest.txt" in res.output
    assert (tmp_path / "SIM01-rest.txt").read_bytes() == before
    res = run(*args[:-2], "--seed", "9", "-o", str(tmp_path), "--overwrite")
    assert res.exit_code == 0 and (tmp_path / "SIM01-rest.txt").read_bytes() != before


def test_all_variants_one_file_each_with_json(tmp_path):
    res = run(
        "simulate",
        "--motion",
        "figure8",
        "--duration",
        "10",
        "--all-variants",
        "--session",
        "S7",
        "--subject",
        "P3",
        "-o",
        str(tmp_path),
        "--json",
    )
    assert res.exit_code == 0, res.output
    rows = json.loads(res.output)
    assert [r["variant"] for r in rows] == list(VARIANT_SPECS)
    for r in rows:
        raw = tmp_path / f"S7-{r['variant']}.txt"
        assert r["raw"] == str(raw) and raw.is_file()
        assert (tmp_path / f"S7-{r['variant']}.truth.npz").is_file()
        assert f"# session: S7-{r['variant']}" in raw.read_text(encoding="utf-8-sig")
    semi = (tmp_path / "S7-semicolon-decimal-comma.txt").read_text(encoding="utf-8")
    assert "time_ms;acc_x" in semi and "0,000000;" in semi
    assert (tmp_path / "S7-bom-crlf.txt").read_bytes().startswith(b"\xef\xbb\xbf# omotion_format: 1\r\n")


def test_options_reach_the_simulation(tmp_path):
    toml = tmp_path / "sensor.toml"
    toml.write_text('[sensor]\nbase = "ideal"\nhard_iron_ut = [5.0, -6.0, 7.0]\n', encoding="utf-8")
    res = run(
        "simulate",
        "--motion",
        "rest",
        "--duration",
        "4",
        "--rate",
        "200",
        "--mag-rate",
        "50",
        "--sensor",
        str(toml),
        "--field-ut",
        "50",
        "--dip-deg",
        "55",
        "--disturbances",
        "none",
        "--variant",
        "tab",
        "--variant",
        "timestamp-wrap",
        "-o",
        str(tmp_path / "o"),
    )
    assert res.exit_code == 0, res.output
    t = load_truth_arrays(tmp_path / "o" / "SIM01-rest-tab.truth.npz")
    p = t["params"]
    assert p["sample_rate_hz"] == 200.0 and p["mag_rate_hz"] == 50.0
    assert p["hard_iron_ut"] == [5.0, -6.0, 7.0] and p["field_ut"] == 50.0 and p["dip_deg"] == 55.0
    assert len(t["time_ns"]) == 800 and np.all(np.diff(t["time_ns"]) == 5_000_000)
    assert (tmp_path / "o" / "SIM01-rest-timestamp-wrap.txt").is_file()


def test_usage_and_input_errors(tmp_path):
    res = CliRunner().invoke(cli, ["simulate", "-o", str(tmp_path)])
    assert res.exit_code == 2 and "missing option --motion" in res.output
    res = CliRunner().invoke(cli, ["simulate", "--motion", "rest"])
    assert res.exit_code == 2 and "Missing option '-o' / '--output'" in res.output
    res = CliRunner().invoke(cli, ["simulate", "--motion", "walk", "-o", str(tmp_path)])
    assert res.exit_code == 2 and "'walk' is not one of" in res.output
    res = CliRunner().invoke(cli, ["simulate", "--motion", "rest", "--variant", "csv", "-o", str(tmp_path)])
    assert res.exit_code == 2
    res = CliRunner().invoke(cli, ["simulate", "--motion", "rest", "--mag-rate", "30", "-o", str(tmp_path)])
    assert res.exit_code == 1 and "must divide the sample rate" in res.output
    res = CliRunner().invoke(cli, ["simulate", "--motion", "rest", "--sensor", "cheap", "-o", str(tmp_path)])
    assert res.exit_code == 1 and "sensor model not found" in res.output and "'typical'" in res.output
    bad = tmp_path / "bad.toml"
    bad.write_text("acc_noise = 0.1\n", encoding="utf-8")
    res = CliRunner().invoke(cli, ["simulate", "--motion", "rest", "--sensor", str(bad), "-o", str(tmp_path)])
    assert res.exit_code == 1 and "unknown key(s) in sensor model: acc_noise; expected some of " in res.output
    assert not list(tmp_path.glob("*.txt"))


def test_device_seed_and_exclusive_variant_options(tmp_path):
    for motion, seed in (("figure8", "1"), ("knee-flexion", "2")):
        res = run(
            "simulate",
            "--motion",
            motion,
            "--duration",
            "10",
            "--seed",
            seed,
            "--device-seed",
            "77",
            "-o",
            str(tmp_path),
        )
        assert res.exit_code == 0, res.output
    a = load_truth_arrays(tmp_path / "SIM01-figure8.truth.npz")["params"]
    b = load_truth_arrays(tmp_path / "SIM01-knee-flexion.truth.npz")["params"]
    assert a["hard_iron_ut"] == b["hard_iron_ut"] and a["seed"] != b["seed"] and a["device_seed"] == 77
    assert "# serial: SIM-00077" in (tmp_path / "SIM01-knee-flexion.txt").read_text(encoding="utf-8")
    res = CliRunner().invoke(
        cli, ["simulate", "--motion", "rest", "--variant", "tab", "--all-variants", "-o", str(tmp_path / "x")]
    )
    assert res.exit_code == 2 and "exclusive" in res.output
