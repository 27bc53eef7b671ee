"""Row integrity (issue 16): every row is held to the header's field count, the rate is checked along
the file, and lines are bounded. One test per fault of the reader's table; files generated here.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from raw_helpers import COLUMNS, FIRST_DATA_LINE, literal, rows

from omotion.errors import IngestError
from omotion.ingest import read_raw
from omotion.ingest.raw import MAX_LINE_BYTES

L0 = FIRST_DATA_LINE


def _read_no_warning(path, **kw):
    """read_raw with every Python warning an error (no pandas ParserWarning may leak)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return read_raw(path, **kw)


def _insert_after_time(row: str, value: str = "0.5") -> str:
    t, rest = row.split(",", 1)
    return f"{t},{value},{rest}"


# ---------------------------------------------------------------- shifted or extra fields in every row


@pytest.mark.parametrize(
    "change, found",
    [
        (_insert_after_time, 11),  # acc_x would become the inserted value, mag_z dropped
        (lambda r: r + ",7", 11),  # extra trailing field
        (lambda r: r + ",7,8", 12),
        (lambda r: r.rsplit(",", 1)[0], 9),  # the last field missing everywhere
    ],
)
def test_every_row_misaligned_is_an_error(tmp_path, change, found):
    p = literal(tmp_path, [change(r) for r in rows(2000)])
    with pytest.raises(IngestError) as ei:
        _read_no_warning(p)
    msg = str(ei.value)
    assert msg.startswith(f"rec.txt:{L0}: rows do not match the column header row (line {L0 - 1})")
    assert "never re-aligned" in msg
    assert f"expected 10 fields per row, as in the column header row, found {found} fields" in msg


def test_first_row_with_extra_field_is_not_cut_to_the_header(tmp_path):
    """pandas' C parser keeps a longer first row's first fields with only a ParserWarning."""
    body = rows(30)
    body[0] = _insert_after_time(body[0])
    r = _read_no_warning(literal(tmp_path, body))
    f = r.qc.by_kind("wrong_field_count")[0]
    assert f.lines == (L0,) and "expected 10 fields, found 11" in f.message
    assert len(r) == 29 and r.acc[0, 0] == pytest.approx(0.0123 * 9.80665)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("kind", ["missing", "extra", "inserted"])
def test_some_rows_misaligned_are_skipped_with_their_lines(tmp_path, seed, kind):
    rng = np.random.default_rng(seed)
    body = rows(3000)
    bad = np.sort(rng.choice(len(body), size=12, replace=False))
    for i in bad:
        fields = body[i].split(",")
        if kind == "missing":
            del fields[int(rng.integers(1, len(fields)))]
        elif kind == "extra":
            fields.append("7")
        else:
            fields.insert(1, "0.5")
        body[i] = ",".join(fields)
    r = _read_no_warning(literal(tmp_path, body))
    f = r.qc.by_kind("wrong_field_count")[0]
    assert f.lines == tuple(int(L0 + i) for i in bad) and f.count == 12
    assert len(r) == 3000 - 12
    # the kept rows are the clean ones, unchanged (no re-alignment)
    assert np.allclose(r.mag[:, 2], -40.1) and np.allclose(r.acc[:, 0] / 9.80665, 0.0123)
    with pytest.raises(IngestError, match=rf"rec.txt:{L0 + bad[0]}: strict mode: rows with the wrong number"):
        read_raw(literal(tmp_path, body), strict=True)


def test_misaligned_file_stops_early(tmp_path):
    """The slow path stops at the first row beyond the limit (max(10, 1 %) of 2000 = 20 -> 21st)."""
    p = literal(tmp_path, [r + ",7" for r in rows(2000)])
    with pytest.raises(IngestError, match=r"found 11 fields in 21 of the first 21 skipped rows"):
        read_raw(p)


# ---------------------------------------------------------------- rate change


@pytest.mark.parametrize("first_n, second_n", [(1200, 1000), (3000, 500)])
def test_rate_change_is_a_finding(tmp_path, first_n, second_n):
    body = rows(first_n) + rows(second_n, period_ms=5.0, start_ms=first_n * 10.0)
    r = _read_no_warning(literal(tmp_path, body))
    f = r.qc.by_kind("rate_change")[0]
    # the first row reached by a 5 ms step is row first_n + 1 (row first_n is 10 ms after the one before)
    assert f.severity == "warning" and f.lines == (L0 + first_n + 1,)
    assert f"200 Hz from line {L0 + first_n + 1} to line {L0 + first_n + second_n - 1}" in f.message
    assert "100 Hz (the median rate) elsewhere" in f.message
    assert f.sample_range == (first_n + 1, first_n + second_n)
    assert r.info.measured_rate_hz == pytest.approx(100.0)


def test_rate_change_in_the_middle_and_back(tmp_path):
    body = rows(1000) + rows(400, period_ms=20.0, start_ms=10_000.0) + rows(1000, start_ms=18_000.0)
    f = _read_no_warning(literal(tmp_path, body)).qc.by_kind("rate_change")[0]
    assert f"50 Hz from line {L0 + 1001} to line {L0 + 1400} (400 samples)" in f.message
    assert f.sample_range == (1001, 1401)


def test_jitter_and_a_lone_gap_are_no_rate_change(tmp_path):
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(9.99, 10.01, 3000))
    t[1500:] += 30.0  # one gap
    body = [f"{x:.3f}" + r[r.index(",") :] for x, r in zip(t, rows(3000), strict=True)]
    r = _read_no_warning(literal(tmp_path, body))
    assert not r.qc.by_kind("rate_change") and r.qc.by_kind("gap")


def test_majority_at_another_rate_error_names_the_change(tmp_path):
    body = rows(500) + rows(2000, period_ms=5.0, start_ms=5000.0)
    with pytest.raises(IngestError, match=r"sample rate disagrees.*found 200 Hz.*the sample rate changes"):
        read_raw(literal(tmp_path, body))


# ---------------------------------------------------------------- line length


@pytest.mark.parametrize("newline", [False, True])
def test_line_longer_than_the_bound_is_refused_early(tmp_path, newline):
    p = literal(tmp_path, rows(5))
    with open(p, "ab") as fh:
        tail = b"\n" + "\n".join(rows(5)).encode() if newline else b""
        fh.write(b"1" * (2 * MAX_LINE_BYTES) + tail)
    with pytest.raises(IngestError) as ei:
        read_raw(p)
    msg = str(ei.value)
    assert msg.startswith(f"rec.txt:{L0 + 5}: line too long")
    assert f"expected lines of at most {MAX_LINE_BYTES:,} bytes" in msg
    assert f"found {2 * MAX_LINE_BYTES:,} bytes" in msg
    assert ("without a newline" in msg) != newline


def test_long_header_line_is_refused(tmp_path):
    p = literal(tmp_path, rows(5), header="# subject: " + "x" * (MAX_LINE_BYTES + 1) + "\n")
    with pytest.raises(IngestError, match=r"rec.txt:1: line too long"):
        read_raw(p)


def test_line_at_the_bound_is_accepted(tmp_path):
    """A line of exactly MAX_LINE_BYTES bytes passes the check (it is then an ordinary bad row)."""
    body = rows(30)
    body[3] = "30.00," + "1" * (MAX_LINE_BYTES - 6)
    assert len(body[3]) == MAX_LINE_BYTES
    r = read_raw(literal(tmp_path, body, columns=COLUMNS))
    assert r.qc.by_kind("wrong_field_count")[0].lines == (L0 + 3,)
