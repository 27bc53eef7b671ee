"""Typed calibration seams (issue 10 item 6) and hostile JSON (issue 15 item 5).

* ``MagMetrics``, ``AccCheck``, ``GyroCheck`` write the bytes the dictionaries wrote (golden JSON made
  before they existed, ``golden_cases.py``), round-trip, and refuse unknown, missing and wrong-kind keys
  by name;
* a calibration without a gate verdict is refused when loaded, applied, saved and fused, never a pass;
* a JSON file larger than ``MAX_JSON_BYTES`` or nested deeper than ``MAX_JSON_DEPTH`` is refused before
  it is parsed (a 50 MB file, 100,000 nested arrays), by the library and by the CLI in a subprocess.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from golden_cases import GOLDEN, NAMES, build

from omotion._io import MAX_JSON_BYTES, MAX_JSON_DEPTH, json_depth, loads_json, read_json
from omotion.calibration import apply, calibrate, calibration_from_text, load_calibration, save_calibration
from omotion.calibration.metrics import AccCheck, GyroCheck, MagMetrics
from omotion.cli.main import cli
from omotion.errors import CalibrationError, OmotionError
from omotion.mcap import write_session
from omotion.records import Calibration, GateResult
from omotion.simulation import simulate

#: Cases whose metrics were written in another order by the dictionaries (the order of insertion on
#: their path); the typed record writes every record in its field order: same keys, same values.
REORDERED = {"identity", "stored"}


@pytest.fixture(scope="module")
def cases():
    return {n: build(n) for n in NAMES}


def _metrics_in_field_order(d: dict) -> dict:
    order = [f.name for f in dataclasses.fields(MagMetrics)]
    return {**d, "metrics": {k: d["metrics"][k] for k in order if k in d["metrics"]}}


# --------------------------------------------------------------------------------------------------
# the bytes of before
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_calibration_json_is_the_golden_file(cases, name):
    golden = (GOLDEN / f"{name}.json").read_text(encoding="utf-8")
    got = cases[name].to_json() + "\n"
    old = json.loads(golden)
    assert json.loads(got) == old  # field for field, every float to the bit
    if name in REORDERED:
        # the only difference: the metrics' keys in field order
        assert list(json.loads(got)["metrics"]) != list(old["metrics"])
        assert got == json.dumps(_metrics_in_field_order(old), indent=2, ensure_ascii=False) + "\n"
    else:
        assert got == golden


@pytest.mark.parametrize("name", NAMES)
def test_golden_file_loads_to_the_same_record(cases, name, tmp_path):
    cal = load_calibration(GOLDEN / f"{name}.json", require_device=False)
    assert cal.mag.metrics == cases[name].mag.metrics
    assert cal.acc_check == cases[name].acc_check and cal.gyro_check == cases[name].gyro_check
    assert cal.to_dict() == cases[name].to_dict()
    back = load_calibration(save_calibration(cal, tmp_path / "c.json"), require_device=False)
    assert back.to_json() == cal.to_json()


# --------------------------------------------------------------------------------------------------
# the records: round trip, typed values, refusals
# --------------------------------------------------------------------------------------------------


def test_records_round_trip_and_are_typed(cases):
    for name, cal in cases.items():
        m, a, g = cal.mag.metrics, cal.acc_check, cal.gyro_check
        assert isinstance(m, MagMetrics) and isinstance(a, AccCheck) and isinstance(g, GyroCheck), name
        for rec in (m, a, g):
            assert type(rec).from_dict(rec.to_dict()) == rec
            assert list(rec.to_dict()) == [
                f.name for f in dataclasses.fields(rec) if getattr(rec, f.name) is not None
            ]
    c = cases["with_sweep"]
    k = c.mag.metrics
    assert k.session_residual_ut > 0 and k.samples_used + k.samples_excluded == 3000
    assert c.gyro_check.estimated is True and c.gyro_check.rest_spans_s == c.rest_spans_s
    assert c.acc_check.flagged is False and c.acc_check.calibration.startswith("not fitted")
    assert cases["no_rest"].gyro_check.noise_std_rad_s is None
    assert cases["stored"].mag.metrics.session_coverage_pct == 12.5
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.mag.metrics.residual_ut = 0.0  # type: ignore[misc]


@pytest.fixture(scope="module")
def record_text():
    return (GOLDEN / "self_fit.json").read_text(encoding="utf-8")


def _edit(text: str, section: str, **changes) -> str:
    d = json.loads(text)
    for k, v in changes.items():
        if v is ...:
            del d[section][k]
        else:
            d[section][k] = v
    return json.dumps(d)


@pytest.mark.parametrize(
    ("section", "changes", "words"),
    [
        ("metrics", {"residual_uT": 0.5}, ["unknown key(s) in metrics: residual_uT", "residual_ut"]),
        ("acc_check", {"flaged": True}, ["unknown key(s) in acc_check: flaged"]),
        ("gyro_check", {"bias_rad_s": [0, 0, 0]}, ["unknown key(s) in gyro_check: bias_rad_s"]),
        ("acc_check", {"flagged": ...}, ["acc_check lacks flagged"]),
        ("acc_check", {"norm_error_pct": ...}, ["acc_check lacks norm_error_pct"]),
        ("gyro_check", {"min_duration_s": ...}, ["gyro_check lacks min_duration_s"]),
        ("gyro_check", {"noise_std_rad_s": ...}, ["gyro_check lacks noise_std_rad_s"]),
        ("metrics", {"samples_used": 2999.5}, ["metrics.samples_used is malformed", "an integer"]),
        ("metrics", {"residual_ut": "0.5"}, ["metrics.residual_ut is malformed", "a finite number"]),
        ("metrics", {"dip_deg": 95.0}, ["metrics.dip_deg is not a dip angle", "[-90, 90]"]),
        ("acc_check", {"flagged": "no"}, ["acc_check.flagged is malformed", "true or false"]),
        ("gyro_check", {"rest_spans_s": [[0.0]]}, ["gyro_check.rest_spans_s is malformed"]),
        ("gyro_check", {"noise_std_rad_s": [0.001, 0.001]}, ["gyro_check.noise_std_rad_s is malformed"]),
    ],
)
def test_a_bad_key_is_refused_by_name(record_text, section, changes, words):
    with pytest.raises(CalibrationError) as exc:
        calibration_from_text(_edit(record_text, section, **changes), where="bad.json", require_device=False)
    msg = str(exc.value)
    assert msg.startswith("bad.json: ")
    for w in words:
        assert w in msg, msg


def test_records_made_in_code_are_checked_too():
    with pytest.raises(CalibrationError, match="acc_check lacks norm_mean_m_s2"):
        AccCheck(rest_samples=10, tolerance_pct=3.0, flagged=False)
    with pytest.raises(CalibrationError, match="metrics.fit_samples is malformed"):
        MagMetrics(fit_samples=np.int64(5))  # a numpy integer is not JSON
    with pytest.raises(CalibrationError, match="unknown key"):
        Calibration(mag=None, gyro_bias_rad_s=np.zeros(3), gate=GateResult("pass"), gyro_check={"x": 1})


# --------------------------------------------------------------------------------------------------
# the required gate
# --------------------------------------------------------------------------------------------------


def _without_gate(text: str, *, verdict_only: bool = False) -> str:
    d = json.loads(text)
    if verdict_only:
        del d["gate"]["verdict"]
    else:
        del d["gate"]
    return json.dumps(d)


def test_a_file_without_gate_is_refused(record_text):
    with pytest.raises(CalibrationError, match="lacks gate"):
        calibration_from_text(_without_gate(record_text), where="x.json", require_device=False)
    with pytest.raises(CalibrationError, match="gate verdict malformed"):
        calibration_from_text(
            _without_gate(record_text, verdict_only=True), where="x.json", require_device=False
        )


def test_calibration_from_dict_no_longer_defaults_to_pass(record_text):
    d = json.loads(record_text)
    del d["gate"]
    with pytest.raises(CalibrationError, match="calibration record has no gate verdict") as exc:
        Calibration.from_dict(d, where="x.json")
    assert "never a pass" in str(exc.value)
    d["gate"] = {"reasons": []}
    with pytest.raises(CalibrationError, match="gate verdict malformed"):
        Calibration.from_dict(d)


def test_apply_and_save_refuse_a_calibration_without_verdict(cases, tmp_path):
    rec = simulate("figure8", duration_s=10.0, seed=3)
    cal = dataclasses.replace(cases["self_fit"], device={})
    for gate in (None, GateResult("maybe")):  # type: ignore[arg-type]
        bad = dataclasses.replace(cal, gate=gate)
        with pytest.raises(CalibrationError, match="no gate verdict|gate verdict malformed"):
            apply(bad, rec)
        with pytest.raises(CalibrationError, match="no gate verdict|gate verdict malformed"):
            save_calibration(bad, tmp_path / "c.json")
        assert not (tmp_path / "c.json").exists()


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    d = tmp_path_factory.mktemp("typed")
    rec = simulate("figure8", duration_s=20.0, seed=5)
    path = write_session(rec, d / "session.mcap")
    cal = save_calibration(calibrate(rec), d / "calibration.json")
    return d, path, cal


def test_fuse_refuses_a_calibration_without_gate(session):
    d, path, cal = session
    bad = d / "nogate.json"
    bad.write_text(_without_gate(cal.read_text(encoding="utf-8")), encoding="utf-8")
    r = CliRunner().invoke(
        cli, ["fuse", str(path), "--calibration", str(bad), "--filter", "ecompass", "-o", str(d / "f.mcap")]
    )
    assert r.exit_code == 1, r.output
    assert "lacks gate" in r.output and "nogate.json" in r.output
    assert not (d / "f.mcap").exists()


# --------------------------------------------------------------------------------------------------
# hostile JSON
# --------------------------------------------------------------------------------------------------


def test_json_depth_counts_brackets_outside_strings():
    assert json_depth(b"") == 0 and json_depth(b"1") == 0 and json_depth(b"{}") == 1
    assert json_depth(b'[1, [2, {"a": "[[[\\"[{"}]]') == 3
    assert json_depth(b"[" * 100_000 + b"]" * 100_000) == 100_000


def test_deep_nesting_is_refused_before_parsing(tmp_path):
    p = tmp_path / "deep.json"
    p.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(CalibrationError) as exc:
        load_calibration(p)
    msg = str(exc.value)
    assert "malformed calibration file: nested deeper than 64 levels" in msg and "100,000 levels" in msg
    ok = "[" * MAX_JSON_DEPTH + "]" * MAX_JSON_DEPTH
    assert loads_json(ok, where="ok") is not None
    with pytest.raises(OmotionError, match="nested deeper"):
        loads_json("[" + ok + "]", where="x")
    # brackets in strings are not nesting
    assert loads_json(json.dumps({"s": "[" * 1000}), where="s") == {"s": "[" * 1000}


def _big_json(path: Path, size: int) -> None:
    """A JSON array of small numbers just over ``size`` bytes, written in blocks."""
    block = b"1.5," * (1 << 18)
    with path.open("wb") as fh:
        fh.write(b"[")
        n = 1
        while n < size:
            fh.write(block)
            n += len(block)
        fh.write(b"1.5]")


def test_a_50_mb_file_is_refused_unread(tmp_path):
    p = tmp_path / "big.json"
    _big_json(p, 50 * 2**20)
    assert p.stat().st_size > 50 * 2**20
    with pytest.raises(CalibrationError) as exc:
        load_calibration(p)
    msg = str(exc.value)
    assert "calibration file is too large to read" in msg and "at most 10,485,760 bytes (10 MiB)" in msg
    assert f"{p.stat().st_size:,} bytes" in msg
    with pytest.raises(CalibrationError, match="too large"):
        calibration_from_text("[" + "0," * (MAX_JSON_BYTES // 2) + "0]")
    with pytest.raises(OmotionError, match="run manifest is too large"):
        read_json(p, what="run manifest")


_RSS = """
import resource, sys
from omotion.calibration import load_calibration
from omotion.errors import CalibrationError
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
try:
    load_calibration(sys.argv[1])
except CalibrationError as exc:
    print(exc)
print("grew_kb", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before)
"""


def test_refusals_use_no_memory_in_proportion_in_a_subprocess(tmp_path):
    """A real process: the 50 MB file and the 100,000-deep file grow its peak RSS by < 8 MB (the
    deep file is 200 kB); a file just under the cap, parsed, is the comparison.
    """
    big, deep = tmp_path / "big.json", tmp_path / "deep.json"
    _big_json(big, 50 * 2**20)
    deep.write_text("[" * 100_000 + "]" * 100_000)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")}
    for p, words in ((big, "too large"), (deep, "nested deeper")):
        r = subprocess.run(
            [sys.executable, "-c", _RSS, str(p)], capture_output=True, text=True, env=env, timeout=120
        )
        assert r.returncode == 0, r.stderr
        assert words in r.stdout, r.stdout
        grew_kb = int(r.stdout.split("grew_kb")[1])
        assert grew_kb < 8 * 1024, f"{p.name}: peak RSS grew by {grew_kb} kB"


def test_cli_refuses_a_bomb_with_exit_1(session, tmp_path):
    d, path, _ = session
    big = tmp_path / "calibration.json"
    _big_json(big, 50 * 2**20)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")}
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "omotion.cli.main",
            "fuse",
            str(path),
            "--calibration",
            str(big),
            "--filter",
            "ecompass",
            "-o",
            str(tmp_path / "f.mcap"),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert r.returncode == 1, r.stderr
    assert "calibration file is too large to read" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "f.mcap").exists()


def _with_metadata(src: Path, dst: Path, name: str, value: str) -> None:
    """A copy of the MCAP file ``src`` (every message and metadata record) with one metadata record
    more, written with the mcap library (a file a tool other than omotion could have written).
    """
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with src.open("rb") as f, dst.open("wb") as g:
        r = make_reader(f)
        w = Writer(g)
        h = r.get_header()
        w.start(profile=h.profile, library=h.library)
        schemas: dict[int, int] = {}
        chans: dict[int, int] = {}
        for schema, channel, msg in r.iter_messages():
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in chans:
                chans[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id], channel.metadata
                )
            w.add_message(chans[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        for m in r.iter_metadata():
            w.add_metadata(m.name, dict(m.metadata))
        w.add_metadata(name, {"value": value})
        w.finish()


def test_deeply_nested_mcap_metadata_is_refused_not_a_crash(tmp_path):
    """Before: ``omotion info`` ended in "internal error ... RecursionError" on such a file."""
    from omotion.errors import McapFormatError
    from omotion.mcap import read_fused

    golden = Path(__file__).resolve().parents[1] / "mcap" / "golden" / "fused.mcap"
    bomb = tmp_path / "bomb.mcap"
    _with_metadata(golden, bomb, "omotion.extra", "[" * 100_000 + "]" * 100_000)
    with pytest.raises(McapFormatError, match="nested too deep") as exc:
        read_fused(bomb)
    assert "100,000 levels" in str(exc.value)
    r = CliRunner().invoke(cli, ["info", str(bomb)])
    assert r.exit_code == 1 and "nested too deep" in r.output and "internal error" not in r.output
