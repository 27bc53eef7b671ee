"""The raw reader in blocks: the result does not depend on where the blocks end.

``read_raw`` reads the file in blocks of :data:`omotion.ingest.raw_stream.BLOCK_BYTES` (1 MiB); with a
block larger than the file it is the whole-file reader it replaced (one fast-path parse of the whole
body, else one slow-path pass). Every file here — clean variants and one of each fault of the fault
table — is read with that one block and with blocks of 1 byte, of about one line, of a few lines and of
random sizes (so block ends fall inside lines, inside CRLF pairs, on blank lines and on the bad rows),
and the two must agree bit for bit: the arrays, the findings (kinds, order, counts, line numbers,
messages), the session info and the hash; or the same error, word for word.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from raw_helpers import COLUMNS, FIRST_DATA_LINE, HEADER, literal, quantized_recording, rows

from omotion.errors import IngestError
from omotion.ingest import RawVariant, raw_stream, read_raw, write_raw

WHOLE = 1 << 40  # one block: the whole-file reader
GOOD = "0.0123,-0.0044,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1"


def _rows_with(n: int, **bad: str) -> list[str]:
    body = rows(n)
    for k, v in bad.items():
        body[int(k[1:])] = v
    return body


#: (name, header, columns, body rows, end): one file per clean variant and per fault
FAULTS: list[tuple[str, list[str], str]] = [
    ("clean", rows(60), "\n"),
    ("non_numeric", _rows_with(60, r5="50.00,0.0123,abc,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1"), "\n"),
    ("non_numeric_mag", _rows_with(60, r40=f"400.00,{GOOD[:38]}21.3,x,-40.1"), "\n"),
    ("wrong_field_count", _rows_with(60, r7=f"70.00,{GOOD},7", r50="500.00,0.1,0.2"), "\n"),
    ("nan_value", _rows_with(60, r9=f"90.00,nan,{GOOD[7:]}", r55="550.00,1e999," + GOOD[7:]), "\n"),
    ("missing_value", _rows_with(60, r11="110.00,,-0.0044,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1"), "\n"),
    ("partial_mag", _rows_with(60, r13="130.00,0.0123,-0.0044,1.0012,0.12,-0.05,0.33,21.3,,-40.1"), "\n"),
    ("duplicate_time", _rows_with(60, r20=f"190.00,{GOOD}"), "\n"),
    ("backwards_time", _rows_with(60, r30=f"100.00,{GOOD}", r31=f"100.50,{GOOD}"), "\n"),
    ("time_jump", _rows_with(60, r40=f"99999.00,{GOOD}"), "\n"),
    ("truncated_line", rows(60) + ["600.00,0.0123,-0.00"], ""),
    ("truncated_after_blanks", rows(60) + ["", "", "600.00,0.01"], "\n\n"),
    ("comment_and_blank", _rows_with(60, r45="# a note", r46="", r47="   "), "\n"),
    ("gap", rows(30) + rows(30, start_ms=2000.0), "\n"),
    ("trailing_blank_lines", rows(60), "\n\n\n  \n"),
    ("too_many_bad", _rows_with(60, **{f"r{i}": "x,y" for i in range(3, 60, 5)}), "\n"),
    ("mostly_misaligned", [f"{r},1" for r in rows(60)], "\n"),
    ("no_rows", [], ""),
    ("only_truncated", ["0.00,0.1"], "\n"),
]


def _files(tmp_path):
    out = []
    for name, body, end in FAULTS:
        out.append(literal(tmp_path, body, name=f"{name}.txt", end=end))
    # the export's variants (decimal comma, tab, CRLF, BOM, lower-rate mag, extra columns, µs counter)
    variants = {
        "semicolon_comma": RawVariant(delimiter=";", decimal_comma=True),
        "tab_crlf_bom": RawVariant(delimiter="\t", crlf=True, bom=True, trailing_blank_lines=2),
        "mag_every_4": RawVariant(mag_every=4, extra_columns=True),
        "counter_wrap": RawVariant(time_column="timestamp_us", timestamp_us_start=2**32 - 300_000),
    }
    rec = quantized_recording(80, seed=4)
    for name, v in variants.items():
        out.append(write_raw(rec, tmp_path / f"{name}.txt", v))
    return out


def _read(path, block: int, monkeypatch):
    monkeypatch.setattr(raw_stream, "BLOCK_BYTES", block)
    try:
        return read_raw(path)
    except IngestError as exc:
        return exc


def bits(a):
    return None if a is None else np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def assert_same(a, b, label: str) -> None:
    if isinstance(a, IngestError) or isinstance(b, IngestError):
        assert str(a) == str(b), label
        return
    assert np.array_equal(a.time_ns, b.time_ns), label
    for f in ("acc", "gyr", "mag"):
        x, y = getattr(a, f), getattr(b, f)
        assert (x is None) == (y is None) and (x is None or np.array_equal(bits(x), bits(y))), f"{label} {f}"
    assert a.info == b.info, label  # source_sha256 included
    assert a.qc == b.qc, label  # kinds in order, counts, lines, messages
    assert list(a.extra) == list(b.extra), label
    for k in a.extra:
        assert a.extra[k].dtype == b.extra[k].dtype and np.array_equal(a.extra[k], b.extra[k]), label


def test_every_fault_reads_the_same_in_blocks_of_any_size(tmp_path, monkeypatch):
    files = _files(tmp_path)
    kinds_seen: set[str] = set()
    for p in files:
        whole = _read(p, WHOLE, monkeypatch)
        if not isinstance(whole, IngestError):
            kinds_seen |= {f.kind for f in whole.qc.findings}
        line = len(rows(1)[0]) + 1
        for block in (1, line - 1, 3 * line + 7, 4096):
            assert_same(_read(p, block, monkeypatch), whole, f"{p.name} block {block}")
    # the corpus covers the row faults of the fault table (and the errors above)
    assert {
        "non_numeric",
        "wrong_field_count",
        "nan_value",
        "missing_value",
        "partial_mag",
        "duplicate_time",
        "backwards_time",
        "time_jump",
        "truncated_line",
        "comment_line",
        "blank_line",
        "gap",
        "time_wrap",
        "mag_lower_rate",
    } <= kinds_seen


@settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    block=st.integers(1, 3000),
    bad=st.lists(
        st.tuples(
            st.integers(0, 59),
            st.sampled_from(["", "# c", "x,1", f"1e999,{GOOD}", "5.0,,,,,,,,,", "10.00," + GOOD]),
        ),
        max_size=6,
    ),
    crlf=st.booleans(),
    end=st.sampled_from(["", "\n", "\n\n", "\n0.5,1"]),
)
def test_random_faults_and_block_sizes(tmp_path, monkeypatch, block, bad, crlf, end):
    body = rows(60)
    for i, text in bad:
        body[i] = text
    sep = "\r\n" if crlf else "\n"
    p = tmp_path / "r.txt"
    p.write_bytes((HEADER + COLUMNS + "\n" + sep.join(body) + end).encode())
    assert_same(_read(p, block, monkeypatch), _read(p, WHOLE, monkeypatch), f"block {block}")


def test_blocks_are_bounded_by_the_block_size(tmp_path, monkeypatch):
    """The parse sees blocks of about BLOCK_BYTES, never the whole body (the memory bound)."""
    p = literal(tmp_path, rows(5000))
    seen: list[int] = []
    real = raw_stream.RawFile.blocks

    def spy(self, *args, **kwargs):
        for b, line, at in real(self, *args, **kwargs):
            seen.append(len(b))
            yield b, line, at

    monkeypatch.setattr(raw_stream.RawFile, "blocks", spy)
    monkeypatch.setattr(raw_stream, "BLOCK_BYTES", 20_000)
    r = read_raw(p)
    assert len(r) == 5000 and len(seen) > 10
    assert max(seen) <= 2 * 20_000 + len(rows(1)[0]), max(seen)
    assert r.qc.rows_read == 5000 and FIRST_DATA_LINE == 14


@pytest.mark.parametrize("block", [1, 100, WHOLE])
def test_hash_covers_the_whole_file(tmp_path, monkeypatch, block):
    import hashlib

    p = literal(tmp_path, rows(50) + ["60.0,0.1"], end="\n\n")  # a cut-short last line and blank lines
    r = _read(p, block, monkeypatch)
    assert r.info.source_sha256 == hashlib.sha256(p.read_bytes()).hexdigest()
