"""The reader's own parser of the data rows (:mod:`omotion.ingest.raw_numbers`) against pandas.

pandas' C parser (``_parse_pandas``, what the fast path used alone before) is the reference: on every
block here the reader's fast path (``_parse_fast``: the own parser, pandas where it declines) gives
pandas' table bit for bit (compared as ``view(np.uint64)``, so -0.0 and NaN's bits count) or pandas'
None; and wherever the own parser accepts a block, its table is pandas'. Blocks: every export layout
the raw writer and ``omotion simulate`` produce, BROAD's trials written as exports (skipped when the
data is absent), and generated hostile numbers (seeded random and hypothesis).
"""

from __future__ import annotations

import dataclasses
import os
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from raw_helpers import literal, rows

from omotion.ingest import RawVariant, read_raw, write_raw
from omotion.ingest.raw_numbers import parse_numbers
from omotion.ingest.raw_parse import _parse_fast, _parse_pandas

DATA = Path(os.environ.get("OMOTION_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))
BROAD = DATA / "broad" / "data_hdf5"
ROOT = Path(__file__).resolve().parents[2]


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def _same(got: np.ndarray | None, ref: np.ndarray | None, what: str) -> None:
    if ref is None:
        assert got is None, f"{what}: pandas refused the block, the fast path gave a table"
        return
    assert got is not None, f"{what}: pandas gave a table, the fast path refused the block"
    assert got.shape == ref.shape, what
    diff = np.argwhere(_bits(got) != _bits(ref))
    assert not len(diff), (
        f"{what}: first difference at {diff[0]}: {got[tuple(diff[0])]!r} vs {ref[tuple(diff[0])]!r}"
    )


def _check(block: bytes, ncols: int, delim: str, dc: bool, what: str) -> bool:
    """The fast path equals pandas on ``block``; whether the own parser accepted it."""
    ref = _parse_pandas(block, ncols, delim, dc)
    own = parse_numbers(block, ncols, delim, dc)
    if own is not None:
        _same(own, ref, what + " (own parser)")
    _same(_parse_fast(block, ncols, delim, dc), ref, what)
    return own is not None


def _body(path: Path) -> tuple[bytes, int, str, bool]:
    """The data rows of an export (trailing blank lines dropped), its field count, delimiter and decimal
    comma, as the reader finds them.
    """
    data = path.read_bytes()
    pos = 3 if data.startswith(b"\xef\xbb\xbf") else 0
    while data[pos : pos + 1] == b"#":
        pos = data.index(b"\n", pos) + 1
    end = data.index(b"\n", pos)
    cols = data[pos:end].rstrip(b"\r")
    delim = next(d for d in ("\t", ";", ",") if d.encode() in cols)
    body = data[end + 1 :].rstrip(b" \r\n")
    sample = body[:65536]
    dc = delim != "," and sample.count(b",") > sample.count(b".")
    return body, cols.count(delim.encode()) + 1, delim, dc


def _blocks(body: bytes, size: int) -> list[bytes]:
    out, i = [], 0
    while i < len(body):
        j = body.rfind(b"\n", i, i + size) + 1 if i + size < len(body) else len(body)
        j = j if j > i else len(body)
        out.append(body[i:j])
        i = j
    return out


def _check_file(path: Path, size: int = 1 << 16) -> tuple[int, int]:
    """(blocks the own parser accepted, blocks) of ``path``'s rows in blocks of ~``size`` bytes."""
    body, ncols, delim, dc = _body(path)
    blocks = _blocks(body, size)
    took = sum(_check(b, ncols, delim, dc, f"{path.name} block {k}") for k, b in enumerate(blocks))
    return took, len(blocks)


# --------------------------------------------------------------------------------------------------
# exports
# --------------------------------------------------------------------------------------------------

VARIANTS = {
    "default": RawVariant(),
    "semicolon": RawVariant(delimiter=";"),
    "decimal_comma": RawVariant(delimiter=";", decimal_comma=True),
    "tab": RawVariant(delimiter="\t"),
    "crlf_bom": RawVariant(crlf=True, bom=True, trailing_blank_lines=2),
    "timestamp_us_wrap": RawVariant(time_column="timestamp_us", timestamp_us_start=2**32 - 3_000_000),
    "mag_lower_rate": RawVariant(mag_every=4),
    "extra_columns": RawVariant(extra_columns=True),
    "lsb": RawVariant(acc_unit="lsb", gyr_unit="lsb", mag_unit="lsb"),
    "si_units": RawVariant(acc_unit="m/s2", gyr_unit="rad/s", mag_unit="nT"),
    "decimals_0": RawVariant(decimals=0),
    "decimals_12": RawVariant(decimals=12),
    "truncated": RawVariant(truncate_last_line=True),
}


@pytest.fixture(scope="module")
def knee():
    from omotion.simulation import simulate

    return simulate("knee-flexion", duration_s=30.0, seed=11)


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_every_export_layout_parses_to_pandas_bits(tmp_path, knee, name):
    path = write_raw(knee, tmp_path / f"{name}.txt", VARIANTS[name])
    took, n = _check_file(path)
    if name not in ("decimals_12", "truncated"):  # 12 decimals of nT pass 2**53; a cut last row
        assert took == n, f"{name}: the own parser declined {n - took} of {n} blocks of a clean export"
    assert took, f"{name}: the own parser declined every block"


def test_omotion_simulate_exports_parse_to_pandas_bits(tmp_path):
    from click.testing import CliRunner

    from omotion.cli.main import cli

    for motion in ("static", "knee-flexion", "jog"):
        out = tmp_path / motion
        res = CliRunner().invoke(cli, ["simulate", "--motion", motion, "--duration", "20", "-o", str(out)])
        assert res.exit_code == 0, res.output
        took, n = _check_file(next(out.glob("*.txt")), size=4096)
        assert took == n, f"{motion}: the own parser declined {n - took} of {n} blocks"


@pytest.mark.dataset
def test_broad_trials_written_as_exports_parse_to_pandas_bits(tmp_path):
    if not BROAD.is_dir():
        pytest.skip(f"BROAD data not found at {BROAD}: dataset test skipped")
    from omotion.ingest import read_broad

    trials = sorted(BROAD.glob("*.hdf5"))[:3]
    assert trials, f"no BROAD trial in {BROAD}"
    for trial in trials:
        rec = read_broad(trial)
        rec = dataclasses.replace(rec, truth=None)
        for variant in (RawVariant(acc_unit="m/s2", gyr_unit="rad/s"), RawVariant(decimals=12)):
            path = write_raw(rec, tmp_path / f"{trial.stem}-{variant.decimals}.txt", variant, overwrite=True)
            took, n = _check_file(path, size=1 << 18)
            assert took, f"{trial.name}: the own parser declined every block"


# --------------------------------------------------------------------------------------------------
# hostile numbers
# --------------------------------------------------------------------------------------------------


def _number(rng: random.Random, dec: str) -> str:
    """A number in any form pandas might read: long mantissas, exponents near ±22 and ±308,
    subnormals, signs, leading zeros, '.5' and '5.'.
    """
    kind = rng.random()
    if kind < 0.15:  # a double's shortest repr, or 17 significant digits, scaled anywhere
        x = rng.choice([rng.uniform(-1e3, 1e3), rng.gauss(0, 1) * 10 ** rng.randint(-320, 308)])
        s = rng.choice([repr(x), f"{x:.17g}", f"{x:.16e}", f"{x:.20e}"]).replace("inf", "1e309")
        return s.replace(".", dec)
    if kind < 0.2:
        return rng.choice(["4.9e-324", "2.2250738585072014e-308", "1.7976931348623157e308", "1e-320",
                           "2.4703282292062328e-324", "9007199254740993", "9007199254740992",
                           "-0", "+0", "-0.0", "0e999", "-0e-999", "1e23", "8.5e-23", "1e22", "1e-22"]
                          ).replace(".", dec)  # fmt: skip
    sign = rng.choice(["", "", "-", "+"])
    n_int = rng.choice([0, 1, 1, 2, 3, 5, 9, 16, 17, 18, 25])
    n_frac = rng.choice([0, 1, 3, 6, 6, 9, 15, 20])
    if n_int == 0 and n_frac == 0:
        n_int = 1
    lead = "0" * rng.choice([0, 0, 0, 1, 4, 20])
    ip = lead + "".join(rng.choice("0123456789") for _ in range(n_int))
    fp = "".join(rng.choice("0123456789") for _ in range(n_frac))
    s = sign + (ip if n_int else "") + (dec + fp if n_frac or rng.random() < 0.2 else "")
    if rng.random() < 0.35:
        e = rng.choice([rng.randint(-30, 30), rng.randint(-330, -280), rng.randint(280, 330),
                        rng.choice([-23, -22, 22, 23, -308, 308, -324, -325])])  # fmt: skip
        s += rng.choice("eE") + (rng.choice(["", "+"]) if e >= 0 else "") + str(e)
    return s


def _row(rng: random.Random, ncols: int, delim: str, dec: str) -> str:
    fields = []
    for _ in range(ncols):
        f = "" if rng.random() < 0.05 else _number(rng, dec)
        if f and rng.random() < 0.1:
            f = " " * rng.randint(1, 3) + f + " " * rng.randint(0, 2)
        fields.append(f)
    return delim.join(fields)


@pytest.mark.parametrize(("delim", "dc"), [(",", False), (";", True), ("\t", False)])
def test_hostile_numbers_give_pandas_bits(delim, dc):
    rng = random.Random(20261217)
    dec = "," if dc else "."
    for k in range(400):
        ncols = rng.choice([1, 3, 10])
        lines = [_row(rng, ncols, delim, dec) for _ in range(rng.randint(1, 12))]
        eol = rng.choice(["\n", "\r\n"])
        block = (eol.join(lines) + rng.choice([eol, ""])).encode()
        _check(block, ncols, delim, dc, f"block {k} {block[:200]!r}")
    # one number a block: the easy ones (up to 15 digits, exponents within ±22) are accepted
    singles = [_number(rng, dec) for _ in range(2000)]
    accepted = sum(_check(f"{x}\n".encode(), 1, delim, dc, repr(x)) for x in singles)
    assert 0.3 * len(singles) < accepted < 0.9 * len(singles), f"{accepted} of {len(singles)} accepted"


@pytest.mark.parametrize("text", ["0.003337", "-0.381045", "29.460842", "3600000.000000", "4294967295",
                                  "-0", "+.5", "5.", "1e22", "1E-22", "9007199254740992", "  -1.5e3 ",
                                  "000000000000000000001.25", "0e999999999", ""])  # fmt: skip
def test_numbers_in_the_language_are_accepted(text):
    block = f"{text},1\n".encode()
    got = parse_numbers(block, 2, ",", False)
    assert got is not None, f"{text!r} declined"
    _same(got, _parse_pandas(block, 2, ",", False), text)


@pytest.mark.parametrize(
    "block",
    [b"inf,1\n", b"nan,1\n", b"1e400,1\n", b"1e-400,1\n", b"4.9e-324,1\n", b"1e23,1\n",
     b"9007199254740993,1\n", b"0.12345678901234567,1\n",
     b"1,2\n\n3,4\n", b"1,2,3\n", b"1\n", b"1,2\r3,4\n", b"1,2\r", b" ,1\n",
     b'"1",2\n', b"#1,2\n", b"1e,2\n", b"1e+,2\n", b"-,2\n", b".,2\n", b"1.5.5,2\n", b"1,2 3\n",
     b"\xef\xbb\xbf1,2\n", b"1\t,2\n", b"0x1p3,2\n", b"1_000,2\n", b"1e1234567890,2\n", b""],
)  # fmt: skip
def test_text_outside_the_language_is_declined_and_pandas_decides(block):
    assert parse_numbers(block, 2, ",", False) is None
    _same(_parse_fast(block, 2, ",", False), _parse_pandas(block, 2, ",", False), repr(block))


_FIELD = st.one_of(
    st.just(""),
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.floats(allow_nan=False, allow_infinity=False, width=32).map(lambda x: f"{x:.9g}"),
    st.integers(-(10**20), 10**20).map(str),
    st.tuples(st.integers(0, 10**18), st.integers(0, 30), st.integers(-330, 330)).map(
        lambda t: f"{t[0]}e{t[2]}" if t[1] == 0 else f"{str(t[0])[: t[1]]}.{str(t[0])[t[1] :]}e{t[2]}"
    ),
    st.from_regex(r"\A *[+-]?(\d{1,20}(\.\d{0,20})?|\.\d{1,20})([eE][+-]?\d{1,3})? *\Z"),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.lists(_FIELD, min_size=4, max_size=4), min_size=1, max_size=6), st.booleans())
def test_generated_rows_give_pandas_bits(table, crlf):
    eol = "\r\n" if crlf else "\n"
    block = (eol.join(",".join(r) for r in table) + eol).encode()
    _check(block, 4, ",", False, repr(block))


# --------------------------------------------------------------------------------------------------
# the reader with it
# --------------------------------------------------------------------------------------------------


def test_a_field_of_spaces_is_an_empty_field_not_an_internal_error(tmp_path):
    """The slow path's line check took a field of spaces for a good one and handed the line to pandas,
    which refuses it ("internal error: pandas refused lines the line check accepted"); the classifier
    takes it for an empty field, as the line check now leaves it.
    """
    body = rows(60)
    body[10] = "100.00,0.0123,-0.0044,1.0012,0.12,-0.05,0.33, ,-3.2,-40.1"
    body[20] = "200.00,0.0123,  ,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1"
    rec = read_raw(literal(tmp_path, body))
    kinds = {f.kind: f for f in rec.qc.findings}
    assert kinds["partial_mag"].count == 1 and kinds["missing_value"].count == 1
    assert np.isnan(rec.mag[10]).all() and len(rec) == 59


_NO_PANDAS = r"""
import sys
from click.testing import CliRunner
from omotion.cli.main import cli
res = CliRunner().invoke(cli, ["ingest", sys.argv[1], "-o", sys.argv[2]])
assert res.exit_code == 0, res.output
print(sorted(m for m in sys.modules if m.split(".")[0] == "pandas")[:3])
"""


def test_omotion_ingest_of_a_plain_export_does_not_import_pandas(tmp_path, knee):
    raw = write_raw(knee, tmp_path / "plain.txt", RawVariant(delimiter=";", decimal_comma=True, crlf=True))
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    r = subprocess.run(
        [sys.executable, "-c", _NO_PANDAS, str(raw), str(tmp_path / "out")],
        capture_output=True, text=True, env=env, timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]", f"omotion ingest imported pandas: {r.stdout}"


_SESSION_NO_PANDAS = r"""
import sys
from omotion.batch import run_session
r = run_session(sys.argv[1], sys.argv[2])
assert r.status == "ok", r.error
print(sorted(m for m in sys.modules if m.split(".")[0] == "pandas")[:3])
"""


@pytest.mark.slow
def test_a_whole_session_does_not_import_pandas(tmp_path):
    from omotion.simulation import simulate

    raw = write_raw(simulate("static", duration_s=12.0, seed=2), tmp_path / "plain.txt")
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    r = subprocess.run(
        [sys.executable, "-c", _SESSION_NO_PANDAS, str(raw), str(tmp_path / "run")],
        capture_output=True, text=True, env=env, timeout=900,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.strip().splitlines()[-1] == "[]", f"a session imported pandas: {r.stdout}"


def test_an_error_in_the_block_read_ahead_comes_after_the_blocks_before_it(tmp_path, monkeypatch):
    """The parse runs one block ahead on a thread, so block k+1 is read while block k is checked: a NUL
    byte in block k+1 must not hide block k's own error (too many bad rows), nor come before the rows
    of block k are handed over when block k is good. Blocks of ~one row here.
    """
    from omotion.errors import IngestError
    from omotion.ingest import raw_stream
    from omotion.ingest.raw_session import ingest_raw

    monkeypatch.setattr(raw_stream, "BLOCK_BYTES", 60)
    body = rows(60)
    for i in range(3, 34, 3):  # the 11th row with the wrong field count (row 33) stops the reading
        body[i] = "x" * 50 + ",y"
    body[34] = "340.00,0.0123,-0.0044,1.0012,0.12,-0.05,0.33,21.3,-3.2,\x00"
    with pytest.raises(IngestError, match="rows do not match the column header row"):
        read_raw(literal(tmp_path, body, name="bad_then_nul.txt"))
    good = rows(60)
    good[50] = good[50][:-1] + "\x00"
    seen: list[int] = []
    with pytest.raises(IngestError, match="binary file"):
        ingest_raw(
            literal(tmp_path, good, name="good_then_nul.txt"),
            tmp_path / "s.mcap",
            truth=False,
            on_block=lambda blk, i: seen.append(len(blk)),
        )
    # rows 0-49 were read before the NUL's block; the last two wait for the next block (time spikes)
    assert sum(seen) == 48, seen
    assert not list(tmp_path.glob("s.mcap*"))
