"""``omotion ingest --sensor ...``: the multi-sensor session MCAP's layout (topics, metadata), reading it
back, ``omotion info``, and what a one-sensor session keeps.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader

from omotion.cli.main import cli
from omotion.errors import IngestError, McapFormatError
from omotion.ingest import open_recording, open_sensors
from omotion.mcap import read_fused, read_multi_session, read_session, sensor_names, write_session


def ingest(*args):
    return CliRunner().invoke(cli, ["ingest", *map(str, args)])


@pytest.fixture(scope="module")
def session_file(pair_files, tmp_path_factory):
    out = tmp_path_factory.mktemp("ms_ingest")
    thigh, shank = pair_files
    r = CliRunner().invoke(
        cli, ["ingest", "--sensor", f"thigh={thigh}", "--sensor", f"shank={shank}", "-o", str(out)]
    )
    assert r.exit_code == 0, r.output
    return out / "SIM01-figure8.mcap", r


def test_one_file_with_a_namespace_per_sensor(session_file):
    path, r = session_file
    assert path.is_file() and sorted(p.name for p in path.parent.iterdir()) == [path.name]
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = sorted(c.topic for c in summary.channels.values())
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    assert topics == [
        "/shank/imu/data_raw",
        "/shank/imu/mag",
        "/thigh/imu/data_raw",
        "/thigh/imu/mag",
        "/thigh/truth/orientation",
    ]
    assert sorted(meta) == sorted(
        [
            "omotion.sensors",
            "omotion.provenance",
            *(f"omotion.{k}/{s}" for k in ("session", "qc") for s in ("thigh", "shank")),
            "omotion.truth/thigh",
        ]
    )
    sensors = {k: json.loads(v) for k, v in meta["omotion.sensors"].items()}
    assert sensors["session"] == "SIM01-figure8" and sensors["sensors"] == ["thigh", "shank"]
    assert sensors["alignment"]["reference"] == "thigh"
    shank = next(s for s in sensors["alignment"]["sensors"] if s["sensor"] == "shank")
    assert abs(shank["residual_offset_s"] - 0.37) < 0.002 and shank["peak"] > 0.9
    # per-sensor metadata: each device's serial, its source file and header
    thigh_info = {k: json.loads(v) for k, v in meta["omotion.session/thigh"].items()}
    shank_info = {k: json.loads(v) for k, v in meta["omotion.session/shank"].items()}
    assert thigh_info["serial"] == "SIM-00003" and shank_info["serial"] == "SIM-99999"
    assert thigh_info["source_name"] == "THIGH.txt" and shank_info["source_name"] == "SHANK.txt"
    assert "profile" in json.dumps(thigh_info) or thigh_info["source_format"] == "omotion"
    prov = {k: json.loads(v) for k, v in meta["omotion.provenance"].items()}
    assert prov["sensors"] == {"thigh": "THIGH.txt", "shank": "SHANK.txt"}
    # the alignment on stderr and a summary on stdout
    assert "clock shank: header offset +1.870 s, residual +37" in r.output
    assert "r=" in r.output and "2 sensors (thigh, shank)" in r.output


def test_reading_back_every_sensor(session_file, pair_files):
    path, _ = session_file
    ms = read_multi_session(path)
    assert ms.names == ("thigh", "shank") and ms.session == "SIM01-figure8" and sensor_names(path) == ms.names
    recs, al = open_sensors({"thigh": pair_files[0], "shank": pair_files[1]})
    for name in ms.names:
        r, want = ms.recording(name), recs[name]
        np.testing.assert_array_equal(r.time_ns, want.time_ns)
        np.testing.assert_array_equal(r.gyr, want.gyr)
        np.testing.assert_array_equal(r.acc, want.acc)
        np.testing.assert_allclose(r.mag, want.mag, rtol=1e-15, atol=1e-12)
        assert r.info.serial == want.info.serial
    assert ms.recording("thigh").truth is not None and ms.recording("shank").truth is None
    assert ms.clock is not None and ms.clock.to_dict() == al.to_dict()
    with pytest.raises(McapFormatError, match="no such sensor"):
        ms.recording("knee")
    with pytest.raises(McapFormatError, match="no orientation"):
        ms.orientation("thigh")
    # both plain and fast readers agree
    plain = read_multi_session(path, reader="plain")
    np.testing.assert_array_equal(plain.recording("shank").gyr, ms.recording("shank").gyr)


def test_one_sensor_readers_refuse_a_multi_sensor_file(session_file):
    path, _ = session_file
    for read in (read_session, read_fused, open_recording):
        with pytest.raises(McapFormatError) as e:
            read(path)
        assert "multi-sensor session (sensors thigh, shank)" in str(e.value)
        assert "read_multi_session" in str(e.value)


def test_info_lists_the_sensors(session_file):
    path, _ = session_file
    r = CliRunner().invoke(cli, ["info", str(path)])
    assert r.exit_code == 0, r.output
    assert "sensor    thigh" in r.output and "clock reference" in r.output
    assert "sensor    shank" in r.output and "SIM-99999" in r.output and "clock +37" in r.output
    r = CliRunner().invoke(cli, ["info", "--json", str(path)])
    d = json.loads(r.output)[0]
    assert [s["name"] for s in d["sensors"]] == ["thigh", "shank"] and d["clock_reference"] == "thigh"
    assert d["samples"] == sum(s["samples"] for s in d["sensors"])


def test_a_one_sensor_session_keeps_todays_layout(pair_files, tmp_path):
    thigh, _ = pair_files
    r = ingest(thigh, "-o", tmp_path)
    assert r.exit_code == 0, r.output
    (path,) = tmp_path.glob("*.mcap")
    with open(path, "rb") as f:
        reader = make_reader(f)
        topics = sorted(c.topic for c in reader.get_summary().channels.values())
        names = [m.name for m in reader.iter_metadata()]
    assert topics == ["/imu/data_raw", "/imu/mag", "/truth/orientation"]
    assert "omotion.sensors" not in names and "omotion.session" in names
    assert sensor_names(path) == ()
    with pytest.raises(McapFormatError, match="not a multi-sensor session"):
        read_multi_session(path)
    # same bytes as write_session of the recording (today's writer) with the same provenance
    rec = open_recording(thigh)
    a = write_session(rec, tmp_path / "a.mcap", provenance={"command": "x"})
    b = write_session(read_session(a), tmp_path / "b.mcap", provenance={"command": "x"})
    assert a.read_bytes() == b.read_bytes()


def test_json_output(pair_files, tmp_path):
    thigh, shank = pair_files
    r = ingest(
        "--json",
        "--sensor",
        f"thigh={thigh}",
        "--sensor",
        f"shank={shank}",
        "-o",
        tmp_path,
        "--session",
        "K1",
    )
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    (o,) = d["outputs"]
    assert (
        o["session"] == "K1" and o["output"].endswith("K1.mcap") and list(o["sensors"]) == ["thigh", "shank"]
    )
    assert o["alignment"]["reference"] == "thigh" and d["failed"] == 0
    assert read_multi_session(tmp_path / "K1.mcap").session == "K1"


# ------------------------------------------------------------------------------------------------
# refusals
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (
            ["--sensor", "thigh-1={thigh}", "--sensor", "shank={shank}"],
            ["invalid sensor name", "thigh-1", "plain identifier"],
        ),
        (["--sensor", "1leg={thigh}", "--sensor", "shank={shank}"], ["invalid sensor name", "1leg"]),
        (["--sensor", "imu={thigh}", "--sensor", "shank={shank}"], ["invalid sensor name", "'imu'"]),
        (
            ["--sensor", "thigh={thigh}", "--sensor", "Thigh={shank}"],
            ["duplicate sensor name", "'thigh' given twice"],
        ),
        (
            ["--sensor", "thigh={thigh}", "--sensor", "shank={thigh}"],
            ["two sensors read the same file", "'thigh'"],
        ),
        (
            ["--sensor", "thigh={thigh}", "--sensor", "shank=missing.txt"],
            ["sensor file not found", "missing.txt"],
        ),
        (["--sensor", "thigh={thigh}"], ["two or more sensors", "give it without --sensor"]),
    ],
)
def test_refusals_exit_1_with_the_reason_and_write_nothing(pair_files, tmp_path, args, words):
    thigh, shank = pair_files
    out = tmp_path / "out"
    r = ingest(*[a.format(thigh=thigh, shank=shank) for a in args], "-o", out)
    assert r.exit_code == 1, r.output
    for w in words:
        assert w in r.output, r.output
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--sensor", "thigh={thigh}", "--sensor", "thigh={shank}"], ["given twice"]),
        (["--sensor", "thigh"], ["expected NAME=FILE"]),
        (["{thigh}", "--sensor", "thigh={thigh}", "--sensor", "shank={shank}"], ["not both"]),
        (["--session", "X", "{thigh}"], ["--session", "needs --sensor"]),
        ([], ["Missing argument 'RAW...'", "--sensor"]),
    ],
)
def test_usage_errors_exit_2(pair_files, tmp_path, args, words):
    thigh, shank = pair_files
    r = ingest(*[a.format(thigh=thigh, shank=shank) for a in args], "-o", tmp_path / "out")
    assert r.exit_code == 2, r.output
    for w in words:
        assert w in r.output, r.output


def test_headers_naming_different_sessions_need_a_session_name(pair_files, tmp_path):
    import dataclasses

    from omotion.ingest import session_name

    recs, _ = open_sensors({"thigh": pair_files[0], "shank": pair_files[1]})
    recs["shank"] = dataclasses.replace(
        recs["shank"], info=dataclasses.replace(recs["shank"].info, session="OTHER")
    )
    with pytest.raises(IngestError, match="name different sessions") as e:
        session_name(recs)
    assert "--session" in str(e.value) and "'OTHER'" in str(e.value)
    assert session_name(recs, "S9") == "S9"


def test_a_weak_clock_correlation_fails_the_ingest(tmp_path):
    from omotion.ingest import write_raw
    from omotion.simulation import simulate

    a = write_raw(simulate("rest", duration_s=30.0, seed=1), tmp_path / "A.txt")
    b = write_raw(simulate("rest", duration_s=30.0, seed=2), tmp_path / "B.txt")
    r = ingest("--sensor", f"thigh={a}", "--sensor", f"shank={b}", "-o", tmp_path / "out")
    assert r.exit_code == 1 and "correlate weakly" in r.output and "r = " in r.output
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").glob("*.mcap"))
    # the headers' clocks, asked for, are accepted (and said to be so)
    r = ingest(
        "--sensor", f"thigh={a}", "--sensor", f"shank={b}", "-o", tmp_path / "out", "--clock-align", "header"
    )
    assert r.exit_code == 0, r.output
    ms = read_multi_session(tmp_path / "out" / "SIM01-rest.mcap")
    assert ms.clock.method == "header" and ms.clock.sensor("shank").shift_ns == 0


def test_a_cut_multi_sensor_file_is_recovered_with_its_sensors(session_file, tmp_path):
    path, _ = session_file
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap.partial"
    cut.write_bytes(data[: len(data) * 2 // 3])  # a writer killed two thirds of the way
    r = CliRunner().invoke(cli, ["recover", str(cut), "-o", str(tmp_path / "rec.mcap")])
    assert r.exit_code == 3, r.output  # some data lost, said so
    ms = read_multi_session(tmp_path / "rec.mcap")
    full = read_multi_session(path)
    assert ms.names == ("thigh", "shank") and ms.clock.to_dict() == full.clock.to_dict()
    for n in ms.names:  # what survived is the start of each sensor's samples, unchanged
        k = len(ms.recording(n))
        assert 0 < k <= len(full.recording(n))
        np.testing.assert_array_equal(ms.recording(n).gyr, full.recording(n).gyr[:k])
        assert ms.recording(n).info.serial == full.recording(n).info.serial
    with pytest.raises(McapFormatError, match="multi-sensor"):
        read_session(tmp_path / "rec.mcap")


def test_a_sensor_with_bad_times_writes_nothing(tmp_path):
    import dataclasses

    from omotion.mcap import write_multi_session
    from omotion.simulation import simulate

    a = simulate("knee-flexion", duration_s=20.0, seed=1)
    t = a.time_ns.copy()
    t[100] = t[99]  # not strictly increasing
    b = dataclasses.replace(a, time_ns=t)
    with pytest.raises(McapFormatError, match="strictly increasing") as e:
        write_multi_session({"thigh": a, "shank": b}, tmp_path / "s.mcap", session="S")
    assert "sensor shank" in str(e.value) and "sample 100" in str(e.value)
    assert list(tmp_path.iterdir()) == []  # neither the file nor its .partial
    with pytest.raises(McapFormatError, match="two or more sensors"):
        write_multi_session({"thigh": a}, tmp_path / "s.mcap", session="S")
    with pytest.raises(McapFormatError, match="not usable as a topic namespace"):
        write_multi_session({"thigh": a, "shank/x": a}, tmp_path / "s.mcap", session="S")
    with pytest.raises(McapFormatError, match="letter case"):
        write_multi_session({"thigh": a, "THIGH": a}, tmp_path / "s.mcap", session="S")
    assert list(tmp_path.iterdir()) == []
