"""open_recording: one way in for every format, detection by content, and the unknown-format error.

Fixtures are real files: raw exports and their truth sidecars from the simulator and the raw writer, a
generic CSV written by hand, session and fused MCAPs from the MCAP writer; BROAD and Tyrex come from
../shared/data (skipped with a message when absent).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from omotion import ingest
from omotion.errors import ConfigError, IngestError
from omotion.ingest import RawVariant, detect_format, open_recording, read_raw, write_raw
from omotion.simulation import save_truth, simulate

DATA = Path(os.environ.get("OMOTION_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))


@pytest.fixture(scope="module")
def sim():
    return simulate("static", duration_s=12.0, seed=3)


@pytest.fixture()
def raw_file(tmp_path, sim):
    p = write_raw(sim, tmp_path / "S.txt", RawVariant())
    save_truth(sim, p)
    return p


def test_raw_export_is_detected_and_gets_its_truth(raw_file, sim):
    assert detect_format(raw_file) == "omotion"
    rec = open_recording(raw_file)
    ref = read_raw(raw_file)
    np.testing.assert_array_equal(rec.time_ns, ref.time_ns)
    np.testing.assert_array_equal(rec.acc, ref.acc)
    assert ref.truth is None and rec.truth is not None  # the sidecar is attached
    np.testing.assert_allclose(rec.truth.quat, sim.truth.quat)
    assert open_recording(raw_file, truth=False).truth is None


def test_raw_variants_open_like_read_raw(tmp_path, sim):
    for name, variant in (
        ("semicolon", RawVariant(delimiter=";", decimal_comma=True)),
        ("bom", RawVariant(bom=True, crlf=True)),
    ):
        p = write_raw(sim, tmp_path / f"{name}.txt", variant)
        assert detect_format(p) == "omotion"
        np.testing.assert_array_equal(open_recording(p).gyr, read_raw(p).gyr)


def test_raw_reader_options_and_strict_reach_read_raw(tmp_path, sim):
    p = write_raw(sim, tmp_path / "S.txt", RawVariant(truncate_last_line=True))
    assert open_recording(p).qc.rows_skipped == 1
    with pytest.raises(IngestError):
        open_recording(p, strict=True)
    with pytest.raises(ConfigError, match="acc_rnage_g"):
        open_recording(p, acc_rnage_g=2.0)  # a typo is an error, never a default


def test_generic_csv_by_format_or_profile(tmp_path):
    p = tmp_path / "phone.csv"
    p.write_text(
        "t_s,ax,ay,az,gx,gy,gz,mx,my,mz\n"
        + "".join(f"{i * 0.02:.3f},0.1,0.2,9.8,0.01,0.02,0.03,20,-5,-40\n" for i in range(10))
    )
    a = open_recording(p, "generic", start_time="2026-01-02T03:04:05Z")
    b = open_recording(p, profile="generic-csv", start_time="2026-01-02T03:04:05Z")
    assert a.info.source_format == b.info.source_format == "generic-csv"
    np.testing.assert_array_equal(a.acc, b.acc)
    with pytest.raises(IngestError):  # auto reads text as the O-Motion export, whose columns these are not
        open_recording(p)


def test_session_and_fused_mcap(tmp_path, sim):
    from omotion.fusion import fuse

    s = ingest.write_session(sim, tmp_path / "s.mcap")
    o = fuse(sim, None, "ecompass")
    f = ingest.write_session(sim, tmp_path / "fused.mcap", orientations=[o])
    for p in (s, f):
        assert detect_format(p) == "mcap"
        rec = open_recording(p)
        np.testing.assert_array_equal(rec.time_ns, sim.time_ns)
        np.testing.assert_array_equal(rec.gyr, sim.gyr)
        assert rec.info.session == sim.info.session
    np.testing.assert_array_equal(open_recording(f, "mcap").mag, ingest.read_session(s).mag)


def test_unknown_format_says_expected_found_where(tmp_path):
    b = tmp_path / "blob.bin"
    b.write_bytes(b"PK\x03\x04\x00\x00 not a recording")
    with pytest.raises(IngestError) as e:
        open_recording(b)
    msg = str(e.value)
    assert msg.startswith("blob.bin: unknown recording format")
    assert "expected an O-Motion raw export" in msg and "MCAP" in msg and "Tyrex" in msg
    assert "found a binary file starting with b'PK\\x03\\x04" in msg
    d = tmp_path / "folder"
    d.mkdir()
    with pytest.raises(IngestError, match="found a folder without magnetometer.txt"):
        open_recording(d)
    with pytest.raises(IngestError, match="raw file not found"):  # the raw reader's message, as before
        open_recording(tmp_path / "missing.txt")
    u = tmp_path / "excel.txt"
    u.write_bytes("time_ms,acc_x\n".encode("utf-16"))
    with pytest.raises(IngestError, match="UTF-16 text.*save the export again as UTF-8"):
        open_recording(u)
    with pytest.raises(ConfigError, match="unknown recording format; expected auto | omotion"):
        open_recording(b, format="hdf4")


def test_reader_options_with_an_explicit_binary_format_are_an_error(tmp_path, sim):
    s = ingest.write_session(sim, tmp_path / "s.mcap")
    with pytest.raises(ConfigError, match="raw-reader options do not apply to format mcap"):
        open_recording(s, "mcap", profile="o-motion")
    # auto: a study's one --profile applies to its raw exports, a self-describing MCAP ignores it
    assert len(open_recording(s, profile="o-motion")) == len(sim)


@pytest.mark.dataset
def test_broad_trial():
    files = sorted((DATA / "broad" / "data_hdf5").glob("*.hdf5"))
    if not files:
        pytest.skip(f"BROAD data not found under {DATA / 'broad'}")
    from omotion.ingest.broad import read_broad

    assert detect_format(files[0]) == "broad"
    rec = open_recording(files[0])
    ref = read_broad(files[0])
    np.testing.assert_array_equal(rec.acc, ref.acc)
    assert rec.truth is not None and rec.truth.source == "optical"


@pytest.mark.dataset
def test_tyrex_folder():
    folders = sorted(p.parent for p in (DATA / "tyrex_magcal").glob("*/calib_mag_*/magnetometer.txt"))
    if not folders:
        pytest.skip(f"Tyrex data not found under {DATA / 'tyrex_magcal'}")
    from omotion.ingest.tyrex import read_tyrex_magcal

    assert detect_format(folders[0]) == "tyrex"
    rec = open_recording(folders[0])
    np.testing.assert_array_equal(rec.mag, read_tyrex_magcal(folders[0])[0].mag)
