"""read_raw / write_raw: every variant of DESIGN §4 round-trips exactly; header, units, profiles."""

from __future__ import annotations

import hashlib
import os

import numpy as np
import pytest
from raw_helpers import (
    COLUMNS,
    FIRST_DATA_LINE,
    HEADER,
    START,
    START_NS,
    literal,
    quantized_recording,
    rows,
)

from omotion.conventions import DEG, STANDARD_GRAVITY
from omotion.errors import ConfigError, IngestError, OutputExistsError
from omotion.ingest import RawVariant, load_profile, read_raw, write_raw
from omotion.ingest import raw as rawmod
from omotion.ingest.profiles import unit_factor
from omotion.ingest.rawwrite import format_iso8601_ns, parse_iso8601_ns

VARIANTS = {
    "default": RawVariant(),
    "semicolon": RawVariant(delimiter=";"),
    "semicolon-decimal-comma": RawVariant(delimiter=";", decimal_comma=True),
    "tab": RawVariant(delimiter="\t"),
    "timestamp-us": RawVariant(time_column="timestamp_us", timestamp_us_start=123_456),
    "timestamp-wrap": RawVariant(time_column="timestamp_us", timestamp_us_start=2**32 - 105_000),
    "mag-every-4": RawVariant(mag_every=4),
    "bom-crlf-blank": RawVariant(bom=True, crlf=True, trailing_blank_lines=3),
    "extra-columns": RawVariant(extra_columns=True, delimiter=";", decimal_comma=True),
    "si-units": RawVariant(acc_unit="m/s2", gyr_unit="rad/s", mag_unit="nT", decimals=9),
    "mag-gauss": RawVariant(mag_unit="G", decimals=9),
    "everything": RawVariant(
        delimiter=";",
        decimal_comma=True,
        time_column="timestamp_us",
        timestamp_us_start=2**32 - 1000,
        mag_every=3,
        bom=True,
        crlf=True,
        trailing_blank_lines=1,
        extra_columns=True,
    ),
}


def _expected_mag(rec, variant):
    m = rec.mag.copy()
    if variant.mag_every > 1:
        m[np.arange(len(rec)) % variant.mag_every != 0] = np.nan
    return m


@pytest.mark.parametrize("vname", list(VARIANTS))
def test_round_trip_exact(tmp_path, vname):
    v = VARIANTS[vname]
    rec = quantized_recording(60, seed=3, mag_nan_every=7)
    p = write_raw(rec, tmp_path / "S.txt", v)
    got = read_raw(p)
    np.testing.assert_array_equal(got.time_ns, rec.time_ns)
    if v.acc_unit == "g" and v.gyr_unit == "dps" and v.mag_unit == "uT":
        # values written with 6 decimals in g/dps/µT that were exact at 6 decimals come back bit-exact
        np.testing.assert_array_equal(got.acc, rec.acc)
        np.testing.assert_array_equal(got.gyr, rec.gyr)
        np.testing.assert_array_equal(got.mag, _expected_mag(rec, v))
    else:
        # to the written precision: half a unit of the last written digit, in SI
        def tol(sensor):
            return 0.5 * 10.0**-v.decimals * unit_factor(sensor, getattr(v, f"{sensor}_unit")) * (1 + 1e-9)

        np.testing.assert_allclose(got.acc, rec.acc, rtol=1e-15, atol=tol("acc"))
        np.testing.assert_allclose(got.gyr, rec.gyr, rtol=1e-15, atol=tol("gyr"))
        np.testing.assert_allclose(got.mag, _expected_mag(rec, v), rtol=1e-15, atol=tol("mag"))
        assert np.array_equal(np.isnan(got.mag), np.isnan(_expected_mag(rec, v)))
    assert got.info.session == "S012-knee-01"
    assert got.info.subject == "Öğrenci-Şule"
    assert got.info.activity == "diz bükme, oturarak (ığüşöç)"
    assert got.info.start_time_ns == START_NS
    assert got.info.source_name == "S.txt"
    assert got.info.source_sha256 == hashlib.sha256(p.read_bytes()).hexdigest()
    assert got.info.nominal_rate_hz == 100.0
    assert got.info.measured_rate_hz == pytest.approx(100.0, rel=1e-12)
    assert got.qc.rows_read == got.qc.rows_kept == len(rec)
    kinds = {f.kind for f in got.qc.findings}
    assert kinds <= {"mag_lower_rate", "time_wrap"}, got.qc.findings
    if v.extra_columns:
        assert set(got.extra) == {"temp_c", "status"}
        np.testing.assert_array_equal(got.extra["temp_c"], 25.0)
        assert got.extra["status"].dtype == np.int64
    if vname == "timestamp-wrap":
        (wrap,) = got.qc.by_kind("time_wrap")
        # the counter starts 105 ms before 2**32: it wraps between samples 10 and 11
        assert wrap.count == 1 and wrap.lines == (FIRST_DATA_LINE + 11,)
    if v.mag_every > 1:
        assert got.info.mag_rate_hz == pytest.approx(100.0 / v.mag_every)
        assert got.qc.by_kind("mag_lower_rate")


@pytest.mark.parametrize("vname", [k for k in VARIANTS])
def test_rewrite_is_byte_identical(tmp_path, vname):
    """write → read → write gives the same bytes: nothing is lost or altered by the reader."""
    v = VARIANTS[vname]
    rec = quantized_recording(25, seed=5, mag_nan_every=4)
    a = write_raw(rec, tmp_path / "a.txt", v)
    back = read_raw(a)
    b = write_raw(back, tmp_path / "b.txt", v)
    assert a.read_bytes() == b.read_bytes()


def test_lsb_units_round_trip(tmp_path):
    v = RawVariant(acc_unit="lsb", gyr_unit="lsb", mag_unit="lsb")
    rec = quantized_recording(30, seed=1)
    p = write_raw(rec, tmp_path / "lsb.txt", v)
    text = p.read_text()
    assert "# acc_lsb_per_g: 2048" in text and "# gyr_lsb_per_dps: 16.4" in text
    got = read_raw(p)
    # whole counts: the error is at most half a count
    assert np.abs(got.acc - rec.acc).max() <= 0.5 * STANDARD_GRAVITY / 2048 + 1e-12
    assert np.abs(got.gyr - rec.gyr).max() <= 0.5 * DEG / 16.4 + 1e-12
    assert np.abs(got.mag - rec.mag).max() <= 0.5 / 6.842 + 1e-12
    # and the integer counts are what the reader scaled
    lines = text.splitlines()
    first = lines[lines.index("time_ms," + COLUMNS.split(",", 1)[1]) + 1].split(",")
    assert got.acc[0, 0] == pytest.approx(int(first[1]) * STANDARD_GRAVITY / 2048, rel=1e-15)


def test_truncated_last_line_dropped_and_recorded(tmp_path):
    rec = quantized_recording(20, seed=2)
    p = write_raw(rec, tmp_path / "t.txt", RawVariant(truncate_last_line=True))
    assert not p.read_bytes().endswith(b"\n")
    got = read_raw(p)
    assert len(got) == 19
    np.testing.assert_array_equal(got.time_ns, rec.time_ns[:19])
    np.testing.assert_array_equal(got.acc, rec.acc[:19])
    (f,) = got.qc.by_kind("truncated_line")
    assert f.lines == (FIRST_DATA_LINE + 19,)
    assert "expected 10 fields, found 6" in f.message
    assert got.qc.rows_read == 20 and got.qc.rows_kept == 19


def test_truncated_with_trailing_blank_lines(tmp_path):
    rec = quantized_recording(10, seed=2)
    p = write_raw(
        rec, tmp_path / "t.txt", RawVariant(truncate_last_line=True, trailing_blank_lines=2, crlf=True)
    )
    got = read_raw(p)
    assert len(got) == 9 and got.qc.by_kind("truncated_line")[0].lines == (FIRST_DATA_LINE + 9,)


def test_design_example_values(tmp_path):
    p = literal(
        tmp_path,
        [
            "0.00,0.0123,-0.0044,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1",
            "10.00,0.0100,-0.0040,1.0000,0.10,-0.04,0.30,21.0,-3.0,-40.0",
        ],
    )
    r = read_raw(p)
    assert r.acc[0, 2] == pytest.approx(1.0012 * STANDARD_GRAVITY, rel=1e-15)
    assert r.gyr[0, 2] == pytest.approx(0.33 * np.pi / 180, rel=1e-15)
    assert r.mag[0].tolist() == [21.3, -3.2, -40.1]
    # 10:22:05.120 at UTC+03:00 is 07:22:05.120 UTC
    assert r.time_ns[0] == parse_iso8601_ns("2026-03-14T07:22:05.120Z")[0]
    assert r.time_ns[1] - r.time_ns[0] == 10_000_000
    assert r.info.device == "O-Motion 9DOF AHRS" and r.info.serial == "OM9-00421"
    assert r.info.firmware == "3.2.0" and r.info.start_time == START
    assert r.info.source_format == "omotion"
    assert r.qc.findings == ()


def test_other_header_keys_go_to_extra(tmp_path):
    p = literal(
        tmp_path, rows(5), header=HEADER + "# operatör: Dr. Işık Güneş\n# room: 3\n# just a comment\n"
    )
    r = read_raw(p)
    assert r.info.extra == {"operatör": "Dr. Işık Güneş", "room": "3"}


def test_session_defaults_to_file_stem(tmp_path):
    header = "\n".join(ln for ln in HEADER.splitlines() if "session" not in ln) + "\n"
    r = read_raw(literal(tmp_path, rows(5), header=header, name="trial-07.csv"))
    assert r.info.session == "trial-07"


def test_windows_1254_header_is_decoded_with_a_warning(tmp_path):
    p = tmp_path / "cp.txt"
    text = HEADER.replace("S012\n", "Şükrü\n") + COLUMNS + "\n" + "\n".join(rows(4)) + "\n"
    p.write_bytes(text.encode("cp1254"))
    r = read_raw(p)
    assert r.info.subject == "Şükrü"
    assert r.qc.by_kind("encoding")[0].severity == "warning"


def test_raw_file_is_not_modified(tmp_path):
    p = write_raw(quantized_recording(10), tmp_path / "r.txt", RawVariant(truncate_last_line=True))
    before = (p.read_bytes(), os.stat(p).st_mtime_ns)
    read_raw(p)
    assert (p.read_bytes(), os.stat(p).st_mtime_ns) == before


def _split(p):
    data = p.read_bytes()
    hdr = rawmod._parse_header(data, 0, p.name, rawmod._Findings(p.name))
    layout = rawmod._resolve_columns(hdr, load_profile(None), p.name)
    return data, hdr, layout


def _slow(p, *, reference, dc):
    data, hdr, layout = _split(p)
    findings = rawmod._Findings(p.name)
    out = rawmod._parse_slow(
        data[hdr.body_offset :],
        hdr.header_line + 1,
        len(hdr.columns),
        hdr.delimiter,
        dc,
        layout,
        hdr.raw_columns,
        findings,
        reference=reference,
    )
    return out, findings.build()


def test_fast_path_matches_pure_python_reference(tmp_path):
    """The pure-Python line-by-line parser is the reference of the vectorised fast path."""
    rec = quantized_recording(200, seed=9, mag_nan_every=3)
    for v in (RawVariant(), RawVariant(delimiter=";", decimal_comma=True, extra_columns=True, crlf=True)):
        p = write_raw(rec, tmp_path / "f.txt", v, overwrite=True)
        data, hdr, layout = _split(p)
        fast = rawmod._parse_fast(data[hdr.body_offset :], len(hdr.columns), hdr.delimiter, v.decimal_comma)
        ref, findings = _slow(p, reference=True, dc=v.decimal_comma)
        assert findings == ()
        np.testing.assert_array_equal(fast, ref.table)
        np.testing.assert_array_equal(ref.lines, hdr.header_line + 1 + np.arange(len(rec)))
        # and through read_raw: a blank line in the middle sends the whole file to the slow path
        lines = data.split(b"\n")
        k = hdr.header_line + 50
        forced = tmp_path / "forced.txt"
        forced.write_bytes(b"\n".join(lines[:k] + [b""] + lines[k:]))
        a, b = read_raw(p), read_raw(forced)
        np.testing.assert_array_equal(a.time_ns, b.time_ns)
        np.testing.assert_array_equal(a.acc, b.acc)
        np.testing.assert_array_equal(a.mag, b.mag)
        assert [f.kind for f in b.qc.findings if f.kind != "mag_lower_rate"] == ["blank_line"]


def test_slow_path_matches_reference_on_faulty_lines(tmp_path):
    """The slow path (regex pre-check + pandas for good lines) classifies exactly like the reference."""
    rec = quantized_recording(120, seed=11, mag_nan_every=5)
    for v in (RawVariant(extra_columns=True), RawVariant(delimiter=";", decimal_comma=True)):
        p = write_raw(rec, tmp_path / "f.txt", v, overwrite=True)
        d = v.delimiter
        text = p.read_text().split("\n")
        first = next(i for i, ln in enumerate(text) if ln.startswith("time_ms")) + 1
        text[first + 3] = text[first + 3].replace(d, d + "x", 1)  # non-numeric time... acc_x
        text[first + 7] += d + "1"  # a field too many
        text[first + 9] = ""  # blank
        text[first + 11] = "# pause"
        fields = text[first + 13].split(d)
        fields[8] = "nan"  # mag_y
        text[first + 13] = d.join(fields)
        fields = text[first + 15].split(d)
        fields[2] = "1e999"  # overflow in acc_y
        text[first + 15] = d.join(fields)
        fields = text[first + 17].split(d)
        fields[1] = ""  # empty acc_x
        text[first + 17] = d.join(fields)
        p.write_text("\n".join(text))
        fast_ish, f1 = _slow(p, reference=False, dc=v.decimal_comma)
        ref, f2 = _slow(p, reference=True, dc=v.decimal_comma)
        # the overflow row: the reference drops it at once, the bulk parse leaves inf for read_raw to drop
        finite = ~np.isinf(fast_ish.table[:, :7]).any(axis=1)
        assert (~finite).sum() == 1
        np.testing.assert_array_equal(fast_ish.lines[finite], ref.lines)
        np.testing.assert_array_equal(fast_ish.table[finite], ref.table)
        assert fast_ish.rows_read == ref.rows_read == 119
        kinds1 = {f.kind: f.lines for f in f1}
        kinds2 = {f.kind: f.lines for f in f2}
        assert kinds2.pop("nan_value") == (first + 14, first + 16)
        assert kinds1.pop("nan_value") == (first + 14,)
        assert kinds1 == kinds2
        r = read_raw(p, max_bad_row_fraction=0.5)
        got = {f.kind: f.lines for f in r.qc.findings if f.kind not in ("gap", "mag_lower_rate")}
        assert got == {
            "non_numeric": (first + 4,),
            "wrong_field_count": (first + 8,),
            "blank_line": (first + 10,),
            "comment_line": (first + 12,),
            "nan_value": (first + 14, first + 16),
            "missing_value": (first + 18,),
        }


def test_units_from_profile_and_options(tmp_path):
    header = "\n".join(ln for ln in HEADER.splitlines() if "_unit" not in ln) + "\n"
    p = literal(tmp_path, rows(5), header=header)
    r = read_raw(p)  # o-motion profile: g, dps, uT
    assert r.acc[0, 2] == pytest.approx(1.0012 * STANDARD_GRAVITY)
    r2 = read_raw(p, acc_unit="m/s2", gyr_unit="rad/s", mag_unit="nT")
    assert r2.acc[0, 2] == pytest.approx(1.0012) and r2.gyr[0, 2] == pytest.approx(0.33)
    assert r2.mag[0, 0] == pytest.approx(0.0213)
    # an option that agrees with the header is fine
    read_raw(literal(tmp_path, rows(5), name="b.txt"), acc_unit="G".lower(), sample_rate_hz=100)


def test_unknown_option_is_an_error(tmp_path):
    p = literal(tmp_path, rows(5))
    with pytest.raises(ConfigError, match=r"unknown field\(s\) in device profile: acc_units; expected some"):
        read_raw(p, acc_units="g")


def test_profile_field_override_changes_saturation(tmp_path):
    body = rows(5)
    body[2] = "20.00,2.0000,-0.0044,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1"
    p = literal(tmp_path, body)
    assert not read_raw(p).qc.by_kind("saturation")
    (f,) = read_raw(p, acc_range_g=2.0).qc.by_kind("saturation")
    assert f.lines == (FIRST_DATA_LINE + 2,) and f.sample_range == (2, 3)


def test_generic_csv_profile(tmp_path):
    p = tmp_path / "phone.csv"
    p.write_text(
        "t_s,ax,ay,az,gx,gy,gz,mx,my,mz,pressure\n"
        + "".join(f"{i * 0.02:.3f},0.1,0.2,9.8,0.01,0.02,0.03,20,-5,-40,1013.{i}\n" for i in range(10))
    )
    r = read_raw(p, "generic-csv", start_time="2026-01-02T03:04:05Z")
    assert r.sample_rate_hz == pytest.approx(50.0)
    assert r.acc[0].tolist() == [0.1, 0.2, 9.8] and r.gyr[0, 2] == 0.03
    assert r.time_ns[0] == parse_iso8601_ns("2026-01-02T03:04:05Z")[0]
    assert r.info.source_format == "generic-csv"
    assert "pressure" in r.extra and r.qc.by_kind("extra_column")
    assert r.info.nominal_rate_hz is None


def test_iso8601_helpers():
    assert parse_iso8601_ns("1970-01-01T00:00:00Z") == (0, True)
    assert parse_iso8601_ns("1970-01-01T03:00:00.000000001+03:00") == (1, True)
    assert parse_iso8601_ns("1970-01-01 00:00:01.5") == (1_500_000_000, False)
    assert parse_iso8601_ns("1969-12-31T23:59:59-0100")[0] == 3599 * 10**9
    assert format_iso8601_ns(START_NS, 3 * 3600) == START
    assert format_iso8601_ns(1) == "1970-01-01T00:00:00.000000001Z"
    for bad in ("2026-02-30T00:00:00Z", "yesterday", "2026-03-14T25:00:00Z"):
        with pytest.raises(ValueError):
            parse_iso8601_ns(bad)


def test_write_raw_refuses_to_overwrite(tmp_path):
    rec = quantized_recording(5)
    p = write_raw(rec, tmp_path / "o.txt")
    with pytest.raises(OutputExistsError, match="output exists"):
        write_raw(rec, p)
    write_raw(rec, p, overwrite=True)
    assert not [q for q in tmp_path.iterdir() if q.name.startswith(".")]


def test_write_raw_variant_validation():
    with pytest.raises(ValueError, match="decimal_comma: only allowed with delimiter ';'"):
        RawVariant(decimal_comma=True)
    with pytest.raises(ValueError, match="delimiter"):
        RawVariant(delimiter="|")
    with pytest.raises(ConfigError, match="unknown acc_unit"):
        RawVariant(acc_unit="furlong")


def test_write_raw_without_mag(tmp_path):
    rec = quantized_recording(8, mag=False)
    p = write_raw(rec, tmp_path / "nomag.txt")
    assert "mag_x" not in p.read_text()
    r = read_raw(p)
    assert r.mag is None and r.qc.by_kind("no_magnetometer")
    with pytest.raises(IngestError, match="missing mag columns mag_x, mag_y, mag_z"):
        read_raw(p, mag_required=True)


@pytest.mark.parametrize("vname", list(VARIANTS))
def test_clean_variants_take_the_fast_path(tmp_path, monkeypatch, vname):
    """Every normal variant (truncated last line included) is parsed without the line-by-line path."""
    v = VARIANTS[vname]
    rec = quantized_recording(40, seed=6, mag_nan_every=3)
    p = write_raw(rec, tmp_path / "c.txt", RawVariant(**{**v.__dict__, "truncate_last_line": True}))

    def boom(*args, **kwargs):
        raise AssertionError("slow path taken for a clean file")

    monkeypatch.setattr(rawmod, "_parse_slow", boom)
    assert len(read_raw(p)) == 39


def test_count_byte_matches_bytes_count():
    rng = np.random.default_rng(3)
    data = bytes(rng.choice(list(b"0123456789,;\n."), size=100_003))
    for lo, hi in ((0, len(data)), (17, 99_000), (5, 5), (40_000, 40_001)):
        for b in (b",", b"\n"):
            assert rawmod._count_byte(data, b, lo, hi, chunk=4096) == data.count(b, lo, hi)
