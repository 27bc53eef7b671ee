"""Every fault of DESIGN §4: an IngestError that says expected/found/file:line, or a recorded repair."""

from __future__ import annotations

import numpy as np
import pytest
from raw_helpers import COLUMNS, FIRST_DATA_LINE, HEADER, literal, rows

from omotion.errors import IngestError
from omotion.ingest import read_raw

L0 = FIRST_DATA_LINE  # file line of data row 0
ROW = "0.0123,-0.0044,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1"


def _with(n: int, **bad: str) -> list[str]:
    """n clean rows with some rows (by index) replaced."""
    r = rows(n)
    for k, v in bad.items():
        r[int(k[1:])] = v
    return r


def _one(rec, kind):
    found = rec.qc.by_kind(kind)
    assert len(found) == 1, rec.qc.findings
    return found[0]


# ---------------------------------------------------------------- repaired or skipped rows


def test_non_numeric_field_row_skipped(tmp_path):
    r = read_raw(literal(tmp_path, _with(30, r5="50.00,0.0123,abc,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1")))
    f = _one(r, "non_numeric")
    assert f.lines == (L0 + 5,) and f.count == 1
    assert "expected a number in column acc_y, found 'abc' at line" in f.message
    assert len(r) == 29 and r.qc.rows_read == 30 and r.qc.rows_skipped == 1
    assert 50_000_000 not in (r.time_ns - r.time_ns[0])


def test_non_numeric_mag_sets_mag_nan(tmp_path):
    r = read_raw(literal(tmp_path, _with(30, r4="40.00,0.0123,-0.0044,1.0012,0.12,-0.05,0.33,21.3,x,-40.1")))
    f = _one(r, "non_numeric")
    assert f.lines == (L0 + 4,) and "column mag_y" in f.message
    assert len(r) == 30 and np.isnan(r.mag[4]).all() and np.isfinite(r.mag[3]).all()


@pytest.mark.parametrize(
    "row, found",
    [
        ("50.00,0.0123,-0.0044,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1,7", 11),
        ("50.00,0.0123,-0.0044,1.0012,0.12,-0.05,0.33,21.3", 8),
    ],
)
def test_wrong_field_count_row_skipped(tmp_path, row, found):
    r = read_raw(literal(tmp_path, _with(30, r5=row)))
    f = _one(r, "wrong_field_count")
    assert f.lines == (L0 + 5,)
    assert f"expected 10 fields, found {found} at line {L0 + 5}" in f.message
    assert len(r) == 29


@pytest.mark.parametrize("token", ["nan", "NaN", "inf", "-Infinity", "1e999"])
def test_nan_inf_in_acc_row_skipped(tmp_path, token):
    r = read_raw(
        literal(tmp_path, _with(30, r7=f"70.00,0.0123,{token},1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1"))
    )
    f = _one(r, "nan_value")
    assert f.lines == (L0 + 7,) and len(r) == 29
    assert np.isfinite(r.acc).all()


def test_nan_in_mag_sets_mag_nan(tmp_path):
    r = read_raw(
        literal(tmp_path, _with(30, r7="70.00,0.0123,-0.0044,1.0012,0.12,-0.05,0.33,NaN,-3.2,-40.1"))
    )
    f = _one(r, "nan_value")
    assert "mag set to NaN" in f.message and f.lines == (L0 + 7,)
    assert len(r) == 30 and np.isnan(r.mag[7]).all()


def test_empty_acc_field_row_skipped(tmp_path):
    r = read_raw(literal(tmp_path, _with(30, r3="30.00,0.0123,,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1")))
    f = _one(r, "missing_value")
    assert f.lines == (L0 + 3,) and "expected a number in column acc_y, found an empty field" in f.message
    assert len(r) == 29


def test_partial_mag_row_set_nan(tmp_path):
    r = read_raw(literal(tmp_path, _with(30, r3="30.00,0.0123,-0.0044,1.0012,0.12,-0.05,0.33,21.3,,-40.1")))
    f = _one(r, "partial_mag")
    assert f.lines == (L0 + 3,) and np.isnan(r.mag[3]).all() and len(r) == 30


def test_duplicate_timestamp_row_skipped(tmp_path):
    r = read_raw(literal(tmp_path, _with(30, r6="50.00," + ROW)))
    f = _one(r, "duplicate_time")
    assert f.lines == (L0 + 6,) and "found the same time 50 ms" in f.message
    assert len(r) == 29 and (np.diff(r.time_ns) > 0).all()


def test_backwards_timestamp_row_skipped(tmp_path):
    r = read_raw(literal(tmp_path, _with(30, r6="15.00," + ROW)))
    f = _one(r, "backwards_time")
    assert f.lines == (L0 + 6,) and "expected a time after 50 ms, found 15 ms" in f.message
    assert len(r) == 29 and (np.diff(r.time_ns) > 0).all()


def test_timestamp_us_small_step_back_is_not_a_wrap(tmp_path):
    body = [f"{1000 + 10_000 * i}," + ROW for i in range(30)]
    body[10] = f"{1000 + 10_000 * 9 - 500}," + ROW
    r = read_raw(literal(tmp_path, body, columns=COLUMNS.replace("time_ms", "timestamp_us")))
    assert _one(r, "backwards_time").lines == (L0 + 10,)
    assert not r.qc.by_kind("time_wrap") and len(r) == 29


def test_gap_reported_not_repaired(tmp_path):
    body = rows(20) + rows(20, start_ms=250.0)  # 200..250 ms missing
    r = read_raw(literal(tmp_path, body))
    f = _one(r, "gap")
    assert f.lines == (L0 + 20,) and f.sample_range == (19, 21)
    assert "longest 60 ms" in f.message and "about 5 samples missing" in f.message
    assert len(r) == 40 and f.severity == "warning"


def test_saturation_reported(tmp_path):
    body = _with(
        30,
        r2="20.00,16.0000,-0.0044,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1",
        r9="90.00,0.0123,-16.0000,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1",
        r4="40.00,0.0123,-0.0044,1.0012,2000.0,-0.05,0.33,21.3,-3.2,-40.1",
    )
    r = read_raw(literal(tmp_path, body))
    sat = r.qc.by_kind("saturation")
    assert len(sat) == 2
    acc = next(f for f in sat if f.message.startswith("acc"))
    gyr = next(f for f in sat if f.message.startswith("gyr"))
    assert acc.lines == (L0 + 2, L0 + 9) and acc.count == 2 and acc.sample_range == (2, 10)
    assert "±16 g" in acc.message
    assert gyr.lines == (L0 + 4,) and "±2000 °/s" in gyr.message
    assert len(r) == 30  # kept as they are


def test_truncated_last_line(tmp_path):
    body = rows(10) + ["100.00,0.0123,-0.00"]
    r = read_raw(literal(tmp_path, body, end=""))
    f = _one(r, "truncated_line")
    assert f.lines == (L0 + 10,) and "expected 10 fields, found 3" in f.message and len(r) == 10


@pytest.mark.parametrize("cut", ["-40", "-40.", "-4", "-"])
def test_last_line_cut_inside_its_last_field(tmp_path, cut):
    """Every field there, but no line end and the last number's decimals cut (-40.1 → -40): read as a
    number it would be a wrong value; dropped like a line with too few fields. Also the streamed ingest.
    """
    from omotion.ingest.raw_session import ingest_raw
    from omotion.mcap import read_session

    body = rows(10) + ["100.00,0.0123,-0.0044,1.0012,0.12,-0.05,0.33,21.3,-3.2," + cut]
    p = literal(tmp_path, body, end="")
    r = read_raw(p)
    f = _one(r, "truncated_line")
    assert f.lines == (L0 + 10,) and "fewer decimals than the row before" in f.message, f.message
    assert len(r) == 10
    done = ingest_raw(p, tmp_path / "s.mcap")
    assert done.streamed and len(read_session(done.path)) == 10 and done.qc.by_kind("truncated_line")
    with pytest.raises(IngestError, match="strict mode: last line cut short"):
        read_raw(p, strict=True)


@pytest.mark.parametrize(
    "last, end",
    [
        ("100.00,0.0123,-0.0044,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1", ""),  # whole, no line end
        ("100.00,0.0123,-0.0044,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.125", ""),  # more decimals
        ("100.00,0.0123,-0.0044,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40", "\n"),  # a line end: written whole
    ],
)
def test_a_whole_last_line_without_a_line_end_is_kept(tmp_path, last, end):
    r = read_raw(literal(tmp_path, rows(10) + [last], end=end))
    assert len(r) == 11 and not r.qc.by_kind("truncated_line")


def test_blank_and_comment_lines_among_rows(tmp_path):
    body = rows(10)
    body.insert(4, "")
    body.insert(7, "# marker: pause")
    r = read_raw(literal(tmp_path, body))
    assert _one(r, "blank_line").lines == (L0 + 4,)
    assert _one(r, "comment_line").lines == (L0 + 7,)
    assert len(r) == 10


def test_extra_columns_kept_or_ignored(tmp_path):
    cols = COLUMNS + ",temp_c,status,note"
    body = [r + f",25.{i},{i % 2},ok" for i, r in enumerate(rows(10))]
    r = read_raw(literal(tmp_path, body, columns=cols))
    assert r.extra["temp_c"][3] == 25.3 and r.extra["status"].tolist() == [0, 1] * 5
    assert "note" not in r.extra
    assert "'note' is not numeric: ignored" in _one(r, "extra_ignored").message
    assert not r.qc.by_kind("non_numeric")


def test_rate_mismatch_warning(tmp_path):
    r = read_raw(literal(tmp_path, rows(30, period_ms=10.2)))
    f = _one(r, "rate_mismatch")
    assert "measured sample rate 98.0392 Hz differs from the nominal 100 Hz (header)" in f.message


def test_bad_rows_below_limit_pass_above_fail(tmp_path):
    body = rows(2000)
    for i in range(100, 120):  # 20 bad rows of 2000: 1 %, limit max(10, 20) = 20
        body[i] = body[i].replace("0.12", "?")
    assert len(read_raw(literal(tmp_path, body))) == 1980
    body[500] = body[500].replace("0.12", "?")
    with pytest.raises(
        IngestError,
        match=rf"rec.txt:{L0 + 100}: too many bad rows: at least 21 of 2000 rows would be skipped.*"
        r"expected at most 20",
    ):
        read_raw(literal(tmp_path, body))


def test_max_bad_fraction_override(tmp_path):
    body = rows(100)
    for i in range(20, 40):
        body[i] = body[i].replace("0.12", "?")
    with pytest.raises(IngestError, match="too many bad rows"):
        read_raw(literal(tmp_path, body))
    assert len(read_raw(literal(tmp_path, body), max_bad_row_fraction=0.5)) == 80


# ---------------------------------------------------------------- strict mode


@pytest.mark.parametrize(
    "kind, row",
    [
        ("non_numeric", "50.00,0.0123,abc,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1"),
        ("wrong_field_count", "50.00,0.0123"),
        ("nan_value", "50.00,0.0123,nan,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1"),
        ("missing_value", "50.00,,-0.0044,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1"),
        ("partial_mag", "50.00,0.0123,-0.0044,1.0012,0.12,-0.05,0.33,,-3.2,-40.1"),
        ("duplicate_time", "40.00," + ROW),
        ("backwards_time", "10.00," + ROW),
    ],
)
def test_strict_turns_repairs_into_errors(tmp_path, kind, row):
    p = literal(tmp_path, _with(30, r5=row))
    assert read_raw(p).qc.by_kind(kind)  # repaired when not strict
    with pytest.raises(
        IngestError,
        match=rf"rec.txt:{L0 + 5}: strict mode: .*expected a file that needs no "
        rf"repair, found 1 kind\(s\) of repair: {kind}",
    ):
        read_raw(p, strict=True)


def test_strict_truncated_line_is_an_error(tmp_path):
    p = literal(tmp_path, rows(10) + ["100.00,0.01"], end="")
    with pytest.raises(IngestError, match=rf"rec.txt:{L0 + 10}: strict mode: last line cut short"):
        read_raw(p, strict=True)


def test_strict_keeps_findings_that_are_not_repairs(tmp_path):
    r = read_raw(literal(tmp_path, rows(20) + rows(20, start_ms=250.0)), strict=True)
    assert r.qc.by_kind("gap")


# ---------------------------------------------------------------- errors


def test_missing_file(tmp_path):
    with pytest.raises(IngestError, match="raw file not found; expected an existing O-Motion export"):
        read_raw(tmp_path / "nope.txt")


def test_directory(tmp_path):
    with pytest.raises(IngestError, match="not a regular file"):
        read_raw(tmp_path)


@pytest.mark.parametrize(
    "content, found", [(b"", "found 0 bytes"), (b"\n \r\n", "found 4 bytes of whitespace")]
)
def test_empty_file(tmp_path, content, found):
    p = tmp_path / "e.txt"
    p.write_bytes(content)
    with pytest.raises(IngestError, match=f"e.txt: empty file; expected an O-Motion text export .*, {found}"):
        read_raw(p)


def test_binary_file(tmp_path):
    p = tmp_path / "b.bin"
    p.write_bytes(b"# omotion_format: 1\nPK\x03\x04\x00\x00garbage")
    with pytest.raises(
        IngestError,
        match=r"b.bin:2: binary file; expected a text export \(UTF-8\), "
        "found a NUL byte at byte offset 24",
    ):
        read_raw(p)


def test_only_header(tmp_path):
    p = tmp_path / "h.txt"
    p.write_text(HEADER)
    with pytest.raises(IngestError, match="no column header row.*found end of file"):
        read_raw(p)
    p.write_text(HEADER + COLUMNS + "\n\n")
    with pytest.raises(IngestError, match=f"h.txt:{L0 - 1}: no data rows"):
        read_raw(p)


def test_data_without_column_header(tmp_path):
    p = tmp_path / "d.txt"
    p.write_text(HEADER + "\n".join(rows(5)) + "\n")
    with pytest.raises(
        IngestError,
        match=rf"d.txt:{L0 - 1}: no column header row; expected a row of column "
        "names .*, found a data row '0.00,0.0123",
    ):
        read_raw(p)


@pytest.mark.parametrize(
    "drop, msg",
    [
        ("acc_z", "missing acc column acc_z; expected columns acc_x,acc_y,acc_z"),
        ("time_ms", "missing time column; expected one of time_ms, timestamp_us"),
        ("mag_y", "missing mag column mag_y; expected columns mag_x,mag_y,mag_z"),
    ],
)
def test_missing_column(tmp_path, drop, msg):
    cols = COLUMNS.split(",")
    k = cols.index(drop)
    body = [",".join(f for j, f in enumerate(r.split(",")) if j != k) for r in rows(5)]
    p = literal(tmp_path, body, columns=",".join(c for c in cols if c != drop))
    with pytest.raises(IngestError, match=rf"rec.txt:{L0 - 1}: {msg}, found "):
        read_raw(p)


def test_duplicate_column(tmp_path):
    with pytest.raises(
        IngestError, match="duplicate column names; expected unique column names, found acc_x"
    ):
        read_raw(literal(tmp_path, rows(3), columns=COLUMNS.replace("acc_y", "acc_x")))


def test_unknown_unit(tmp_path):
    p = literal(tmp_path, rows(5), header=HEADER.replace("acc_unit: g", "acc_unit: furlong/s2"))
    with pytest.raises(
        IngestError,
        match=r"rec.txt:6: unknown acc_unit; expected one of g, m/s2, lsb, "
        "found 'furlong/s2'",
    ):
        read_raw(p)


def test_unknown_unit_option(tmp_path):
    header = HEADER.replace("# gyr_unit: dps\n", "")
    with pytest.raises(IngestError, match=r"rec.txt: unknown gyr_unit; expected one of dps, rad/s, lsb"):
        read_raw(literal(tmp_path, rows(5), header=header), gyr_unit="rpm")


def test_lsb_without_scale(tmp_path):
    p = literal(tmp_path, rows(5), header=HEADER.replace("acc_unit: g", "acc_unit: lsb"))
    with pytest.raises(
        IngestError, match="acc_unit is lsb but acc_lsb_per_g is not given; expected a positive acc_lsb_per_g"
    ):
        read_raw(p)
    assert read_raw(p, acc_lsb_per_g=1.0).acc[0, 0] == pytest.approx(0.0123 * 9.80665)


@pytest.mark.parametrize(
    "opt, line, msg",
    [
        (
            {"acc_unit": "m/s2"},
            6,
            "expected acc_unit: m/s2 \\(given as an option\\), found acc_unit: g in the header",
        ),
        (
            {"sample_rate_hz": 200.0},
            5,
            "expected sample_rate_hz: 200.0 .*, found sample_rate_hz: 100 in the header",
        ),
        ({"start_time": "2026-03-14T10:22:05Z"}, 9, "the header contradicts the option start_time"),
        ({"subject": "S099"}, 10, "the header contradicts the option subject"),
    ],
)
def test_header_contradicts_option(tmp_path, opt, line, msg):
    with pytest.raises(IngestError, match=rf"rec.txt:{line}: .*{msg}"):
        read_raw(literal(tmp_path, rows(5)), **opt)


def test_rate_disagrees_badly_with_header(tmp_path):
    with pytest.raises(
        IngestError,
        match=r"rec.txt:5: sample rate disagrees with the timestamps; expected "
        r"100 Hz ± 10 % \(header\), found 50 Hz from the median time step",
    ):
        read_raw(literal(tmp_path, rows(30, period_ms=20.0)))
    # the same file without the header's rate: only the profile's nominal, a warning
    header = HEADER.replace("# sample_rate_hz: 100\n", "")
    r = read_raw(literal(tmp_path, rows(30, period_ms=20.0), header=header))
    assert "(profile)" in _one(r, "rate_mismatch").message
    assert r.info.nominal_rate_hz is None and r.info.measured_rate_hz == pytest.approx(50.0)


@pytest.mark.parametrize(
    "key, value, msg",
    [
        ("sample_rate_hz", "fast", "invalid sample_rate_hz; expected a positive number, found 'fast'"),
        ("start_time", "last tuesday", "invalid start_time; expected an ISO 8601 date-time"),
        (
            "omotion_format",
            "2",
            "unsupported export format version; expected omotion_format: 1, found omotion_format: 2",
        ),
    ],
)
def test_bad_header_values(tmp_path, key, value, msg):
    header = "".join(
        f"# {key}: {value}\n" if ln.startswith(f"# {key}:") else ln + "\n" for ln in HEADER.splitlines()
    )
    with pytest.raises(IngestError, match=rf"rec.txt:\d+: {msg}"):
        read_raw(literal(tmp_path, rows(5), header=header))


def test_header_key_twice(tmp_path):
    with pytest.raises(
        IngestError,
        match="rec.txt:13: header key 'serial' given twice with different values; "
        "expected 'OM9-00421' \\(line 3\\), found 'OM9-99999'",
    ):
        read_raw(literal(tmp_path, rows(5), header=HEADER + "# serial: OM9-99999\n"))


def test_invalid_counter(tmp_path):
    body = [f"{1000 + 10_000 * i}," + ROW for i in range(10)]
    body[3] = "-5," + ROW
    with pytest.raises(
        IngestError,
        match=rf"rec.txt:{L0 + 3}: invalid timestamp_us; expected an unsigned "
        "32-bit integer",
    ):
        read_raw(literal(tmp_path, body, columns=COLUMNS.replace("time_ms", "timestamp_us")))


def test_decimal_point_in_decimal_comma_file(tmp_path):
    body = [r.replace(",", ";").replace(".", ",") for r in rows(30)]
    body[8] = body[8].replace("21,3", "21.3")
    r = read_raw(literal(tmp_path, body, columns=COLUMNS.replace(",", ";")))
    f = _one(r, "non_numeric")
    assert f.lines == (L0 + 8,)
    assert "expected a number with a decimal comma in column mag_x, found '21.3'" in f.message


def test_no_start_time_and_naive_start_time(tmp_path):
    header = HEADER.replace("# start_time: 2026-03-14T10:22:05.120+03:00\n", "")
    r = read_raw(literal(tmp_path, rows(5), header=header))
    assert r.time_ns[0] == 0 and _one(r, "no_start_time")
    header2 = HEADER.replace("10:22:05.120+03:00", "10:22:05.120")
    r2 = read_raw(literal(tmp_path, rows(5), header=header2, name="b.txt"))
    assert _one(r2, "start_time_no_offset").lines == (9,)


def test_too_few_samples(tmp_path):
    with pytest.raises(
        IngestError, match="too few valid samples; expected at least 2 valid sample rows, found 1"
    ):
        read_raw(literal(tmp_path, rows(1)))


def test_lone_time_jump_drops_only_that_row(tmp_path):
    r = read_raw(literal(tmp_path, _with(30, r6="99999.00," + ROW)))
    f = _one(r, "time_jump")
    assert f.lines == (L0 + 6,) and "expected a time before 70 ms, found 99999 ms" in f.message
    assert len(r) == 29 and not r.qc.by_kind("backwards_time")
    with pytest.raises(
        IngestError, match=rf"rec.txt:{L0 + 6}: strict mode: rows with a timestamp out of sequence"
    ):
        read_raw(literal(tmp_path, _with(30, r6="99999.00," + ROW)), strict=True)


def test_device_reset_is_too_many_backwards_rows(tmp_path):
    body = rows(20) + rows(20)  # the clock restarts at 0 after 20 rows
    with pytest.raises(
        IngestError,
        match=rf"rec.txt:{L0 + 20}: too many bad rows: 20 of 40 .*rows with a timestamp "
        "before an earlier row skipped",
    ):
        read_raw(literal(tmp_path, body))


def test_option_equal_to_header_in_another_spelling_is_no_contradiction(tmp_path):
    p = literal(tmp_path, rows(5), header=HEADER.replace("acc_unit: g", "acc_unit: m/s^2"))
    r = read_raw(p, acc_unit="m/s2", start_time="2026-03-14T07:22:05.120Z")
    assert r.acc[0, 2] == pytest.approx(1.0012)
    assert r.info.start_time_ns == read_raw(p).info.start_time_ns


@pytest.mark.parametrize("extra", [False, True])
def test_short_row_among_empty_mag_rows(tmp_path, extra):
    """Rows with fewer fields look like empty mag fields to a parser: the field count tells them apart."""
    cols = COLUMNS + (",temp_c" if extra else "")
    body = [
        r.rsplit(",", 3)[0] + ",,," + (",25.0" if extra else "") if i % 2 else r + (",25.0" if extra else "")
        for i, r in enumerate(rows(30))
    ]
    body[7] = body[7].split(",,,")[0] if not extra else body[7].replace(",,,,25.0", ",25.0")
    r = read_raw(literal(tmp_path, body, columns=cols))
    f = _one(r, "wrong_field_count")
    assert f.lines == (L0 + 7,) and len(r) == 29


def test_tab_file_with_trailing_empty_column(tmp_path):
    cols = COLUMNS.replace(",", "\t") + "\t"
    body = [r.replace(",", "\t") + "\t" for r in rows(10)]
    r = read_raw(literal(tmp_path, body, columns=cols))
    assert len(r) == 10 and r.extra == {} and r.mag[0, 2] == -40.1


def test_utf16_file(tmp_path):
    p = tmp_path / "u.txt"
    p.write_bytes((HEADER + COLUMNS + "\n" + "\n".join(rows(3))).encode("utf-16"))
    with pytest.raises(IngestError, match="u.txt: UTF-16 text .*expected UTF-8 text: save the export again"):
        read_raw(p)
