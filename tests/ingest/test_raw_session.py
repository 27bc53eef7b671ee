"""The streamed ingest (``ingest_raw``: raw text → session.mcap block by block) writes the file that
``write_session(read_raw(path))`` writes, byte for byte, whatever the block size; or fails with the
same error, word for word, leaving nothing at the output.

The corpus is test_raw_blocks.py's: one file per clean variant and per fault of the fault table, read
in blocks of about one line, a few lines, 4 kB and the whole file, plus random faults and
block sizes.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from raw_helpers import COLUMNS, HEADER, literal, quantized_recording, rows
from test_raw_blocks import GOOD, WHOLE, _files

from omotion.errors import IngestError, McapFormatError, OmotionError, OutputExistsError
from omotion.ingest import RawVariant, raw_stream, read_raw, write_raw
from omotion.ingest.raw_session import ingest_raw
from omotion.mcap import read_session, write_session
from omotion.mcap.session import SessionWriter

PROV = {"command": "omotion ingest test", "config_hashes": {}}
LINE = len(rows(1)[0]) + 1


def _whole(path, out, monkeypatch, **options):
    """The reference: read_raw in one block, then write_session (bytes, or the error's text)."""
    monkeypatch.setattr(raw_stream, "BLOCK_BYTES", WHOLE)
    try:
        rec = read_raw(path, **options)
        return write_session(rec, out, provenance=PROV).read_bytes()
    except OmotionError as exc:
        return f"{type(exc).__name__}: {exc}"


def _streamed(path, out, block, monkeypatch, **options):
    monkeypatch.setattr(raw_stream, "BLOCK_BYTES", block)
    try:
        res = ingest_raw(path, out, provenance=PROV, truth=False, **options)
    except OmotionError as exc:
        assert not out.exists() and not out.with_name(out.name + ".partial").exists(), "a failure left a file"
        assert not list(out.parent.glob(".omotion-spool-*")), "a failure left its spool"
        return f"{type(exc).__name__}: {exc}"
    assert res.path == out
    return out.read_bytes()


def test_every_fault_streams_to_the_same_bytes_in_blocks_of_any_size(tmp_path, monkeypatch):
    files = _files(tmp_path)
    n_written = n_refused = 0
    for p in files:
        ref = _whole(p, tmp_path / f"{p.stem}.ref.mcap", monkeypatch)
        for block in (LINE - 1, 3 * LINE + 7, 4096, WHOLE):
            out = tmp_path / f"{p.stem}.{block}.mcap"
            got = _streamed(p, out, block, monkeypatch)
            assert got == ref, f"{p.name} block {block}: " + (got if isinstance(got, str) else "bytes differ")
            out.unlink(missing_ok=True)
        if isinstance(ref, bytes):
            n_written += 1
        else:
            n_refused += 1
    assert n_written >= 15 and n_refused >= 3, (n_written, n_refused)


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
            st.sampled_from(
                ["", "# c", "x,1", f"1e999,{GOOD}", "5.0,,,,,,,,,", "10.00," + GOOD, "9999," + GOOD]
            ),
        ),
        max_size=6,
    ),
    crlf=st.booleans(),
    end=st.sampled_from(["", "\n", "\n\n", "\n0.5,1"]),
)
def test_random_faults_and_block_sizes_stream_to_the_same_bytes(tmp_path, monkeypatch, block, bad, crlf, end):
    body = rows(60)
    for i, text in bad:
        body[i] = text
    sep = "\r\n" if crlf else "\n"
    p = tmp_path / "r.txt"
    p.write_bytes((HEADER + COLUMNS + "\n" + sep.join(body) + end).encode())
    ref = _whole(p, tmp_path / "ref.mcap", monkeypatch)
    got = _streamed(p, tmp_path / "s.mcap", block, monkeypatch)
    (tmp_path / "ref.mcap").unlink(missing_ok=True)
    (tmp_path / "s.mcap").unlink(missing_ok=True)
    assert got == ref, f"block {block}"


def test_a_longer_session_streams_in_many_chunks_to_the_same_bytes(tmp_path, monkeypatch):
    """20,000 samples (several chunks of every channel) with a lower-rate magnetometer, extra columns,
    a gap and saturated samples, in blocks of 50 kB: the same file, read back the same samples.
    """
    from omotion.conventions import STANDARD_GRAVITY

    rec = quantized_recording(20_000, seed=9)
    acc = rec.acc.copy()
    acc[[100, 15_000], 0] = 16 * STANDARD_GRAVITY  # at the ±16 g range limit: saturation
    t = rec.time_ns.copy()
    t[12_000:] += 2_000_000_000  # a 2 s gap
    import dataclasses

    rec = dataclasses.replace(rec, acc=acc, time_ns=t)
    p = write_raw(rec, tmp_path / "long.txt", RawVariant(mag_every=4, extra_columns=True))
    ref = _whole(p, tmp_path / "ref.mcap", monkeypatch)
    assert isinstance(ref, bytes)
    got = _streamed(p, tmp_path / "s.mcap", 50_000, monkeypatch)
    assert got == ref
    back = read_session(tmp_path / "s.mcap")
    whole = read_raw(p)
    assert {f.kind for f in back.qc.findings} >= {"gap", "saturation", "mag_lower_rate"}
    assert np.array_equal(back.time_ns, whole.time_ns) and np.array_equal(back.acc, whole.acc)
    assert back.info.source_sha256 == hashlib.sha256(p.read_bytes()).hexdigest()
    assert {k: v.dtype for k, v in back.extra.items()} == {k: v.dtype for k, v in whole.extra.items()}


def _late_failure(tmp_path):
    """A file whose fault is known only at its end: a rate that disagrees with the header's, every row
    sound (the blocks before the end were written when it is found).
    """
    body = rows(3000, period_ms=12.5)  # 80 Hz rows under a 100 Hz header
    return literal(tmp_path, body, name="late.txt")


def test_failure_at_the_end_leaves_no_file_and_the_same_message(tmp_path, monkeypatch):
    p = _late_failure(tmp_path)
    appended = []
    real = SessionWriter.append

    def count(self, block, **kw):
        appended.append(len(block))
        return real(self, block, **kw)

    monkeypatch.setattr(SessionWriter, "append", count)
    out = tmp_path / "out" / "s.mcap"
    out.parent.mkdir()
    msg = _streamed(p, out, 8 * LINE, monkeypatch)
    assert sum(appended) > 2000, "the samples before the end were not streamed to the writer"
    assert "sample rate disagrees with the timestamps" in msg and "late.txt:5" in msg
    assert msg == _whole(p, tmp_path / "ref.mcap", monkeypatch)
    assert list(out.parent.iterdir()) == []  # no session, no .partial, no spool


@pytest.mark.parametrize("n, block", [(3000, 8 * LINE), (30_000, 1 << 16)])
def test_failure_mid_file_leaves_no_file_and_the_same_message(tmp_path, monkeypatch, n, block):
    """A NUL byte deep in the file: refused when its block is read, after earlier blocks were written
    (30,000 rows: with chunks on the writer's threads, dropped when the writer aborts).
    """
    p = literal(tmp_path, rows(n), name="nul.txt")
    data = bytearray(p.read_bytes())
    data[len(data) - 500] = 0
    p.write_bytes(bytes(data))
    out = tmp_path / "out" / "s.mcap"
    out.parent.mkdir()
    msg = _streamed(p, out, block, monkeypatch)
    line = data[: len(data) - 500].count(b"\n") + 1  # 3006 for 3000 rows
    assert msg.startswith(f"IngestError: nul.txt:{line}: binary file") and "NUL byte at byte offset" in msg
    assert msg == _whole(p, tmp_path / "ref.mcap", monkeypatch)
    assert list(out.parent.iterdir()) == []


_WRITE_FAILS = r"""
import errno, resource, signal, sys, traceback
from pathlib import Path
from omotion.ingest import raw_stream
from omotion.ingest.raw_session import ingest_raw
raw_stream.BLOCK_BYTES = 1 << 16
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead
resource.setrlimit(resource.RLIMIT_FSIZE, (1 << 19, resource.RLIM_INFINITY))
try:
    ingest_raw(sys.argv[1], sys.argv[2], truth=False)
except OSError as exc:
    tb = "".join(traceback.format_tb(exc.__traceback__))
    print(errno.errorcode[exc.errno], exc.filename, "emitter" if "in _run" in tb else "caller")
    sys.exit(3)
"""


def test_a_write_failing_on_the_writers_thread_is_raised_and_leaves_nothing(tmp_path):
    """A real failed write (the file size limit, EFBIG) of a chunk written by the writer's thread
    while the caller parses the next block: raised to the caller with the output named, the
    writer aborted, nothing left (no session, no .partial, no spool). 60,000 rows in 64 kB blocks;
    the data section passes 512 kB after ~20,000 samples.
    """
    import subprocess
    import sys

    p = literal(tmp_path, rows(60_000), name="big.txt")
    out = tmp_path / "out" / "s.mcap"
    out.parent.mkdir()
    res = subprocess.run(
        [sys.executable, "-c", _WRITE_FAILS, str(p), str(out)], capture_output=True, text=True, timeout=300
    )
    assert res.returncode == 3, res.stdout + res.stderr
    assert res.stdout.split() == ["EFBIG", str(out), "emitter"]
    assert list(out.parent.iterdir()) == []


def test_existing_output_is_refused_after_the_read_as_before(tmp_path, monkeypatch):
    p = literal(tmp_path, rows(100))
    out = tmp_path / "s.mcap"
    out.write_bytes(b"keep")
    with pytest.raises(OutputExistsError, match="output exists"):
        ingest_raw(p, out, provenance=PROV, truth=False)
    assert out.read_bytes() == b"keep"
    bad = literal(tmp_path, rows(100, period_ms=12.5), name="bad.txt")  # the reader's error comes first
    with pytest.raises(IngestError, match="sample rate disagrees"):
        ingest_raw(bad, out, provenance=PROV, truth=False)
    # overwrite: written, the same bytes as write_session
    res = ingest_raw(p, out, provenance=PROV, truth=False, overwrite=True)
    assert res.streamed and out.read_bytes() == _whole(p, tmp_path / "ref.mcap", monkeypatch)


def test_negative_time_is_refused_with_write_sessions_message(tmp_path, monkeypatch):
    """No start_time and times before 0: write_session's check_times error, the same text."""
    header = "".join(line + "\n" for line in HEADER.splitlines() if "start_time" not in line)
    p = literal(tmp_path, rows(100, start_ms=-300.0), header=header, name="neg.txt")
    out = tmp_path / "o" / "s.mcap"
    out.parent.mkdir()
    msg = _streamed(p, out, 4 * LINE, monkeypatch)
    assert msg.startswith(f"{McapFormatError.__name__}: {out} sample 0: sample times must be UTC epoch ns")
    assert msg == _whole(p, out, monkeypatch)


def test_whole_file_decisions_fall_back_to_reading_whole(tmp_path, monkeypatch):
    """An extra column found not numeric only in a late block (its earlier samples were already
    handed on), and an integer extra column with a -0: read again whole, the same bytes.
    """
    rec = quantized_recording(400, seed=2)
    p = write_raw(rec, tmp_path / "x.txt", RawVariant(extra_columns=True))
    lines = p.read_text().splitlines()
    cols = next(line for line in lines if line.startswith("time")).split(",")
    j = cols.index("status")
    fields = lines[-5].split(",")
    fields[j] = "ERR"
    lines[-5] = ",".join(fields)
    p.write_text("\n".join(lines) + "\n")
    ref = _whole(p, tmp_path / "ref.mcap", monkeypatch)
    assert isinstance(ref, bytes)
    monkeypatch.setattr(raw_stream, "BLOCK_BYTES", 2000)
    res = ingest_raw(p, tmp_path / "s.mcap", provenance=PROV, truth=False)
    assert not res.streamed and (tmp_path / "s.mcap").read_bytes() == ref
    assert "extra_ignored" in {f.kind for f in res.qc.findings}

    fields = lines[3 + len(lines) // 2].split(",")
    fields[j] = "-0"
    lines[3 + len(lines) // 2] = ",".join(fields)
    lines[-5] = lines[-6]  # the text value gone again
    p.write_text("\n".join(lines) + "\n")
    (tmp_path / "ref.mcap").unlink()
    (tmp_path / "s.mcap").unlink()
    ref = _whole(p, tmp_path / "ref.mcap", monkeypatch)
    monkeypatch.setattr(raw_stream, "BLOCK_BYTES", 2000)
    res = ingest_raw(p, tmp_path / "s.mcap", provenance=PROV, truth=False)
    assert read_raw(p).extra["status"].dtype == np.int64
    assert not res.streamed and (tmp_path / "s.mcap").read_bytes() == ref


def test_many_rows_out_of_order_fall_back_to_reading_whole(tmp_path, monkeypatch):
    """More than 10,000 steps back in time: the lone-spike rule is off for the whole file, which the
    stream learns only on the way: it reads the file again whole (the same bytes, the same error).
    """
    body = rows(44_000)
    for i in range(8, 43_990, 4):  # a pair swapped every 4 rows: 10,996 steps back
        body[i], body[i + 1] = body[i + 1], body[i]
    body[101] = "5000.00," + GOOD  # a lone later row (a time_jump, were the rule on)
    p = literal(tmp_path, body, name="swapped.txt")
    ref = _whole(p, tmp_path / "ref.mcap", monkeypatch)
    got = _streamed(p, tmp_path / "s.mcap", 64 * LINE, monkeypatch)
    assert got == ref
    assert isinstance(ref, str) and "too many bad rows" in ref
    # allowed that many bad rows: written, with no lone-spike removal anywhere
    ref = _whole(p, tmp_path / "ref.mcap", monkeypatch, max_bad_row_fraction=0.9)
    monkeypatch.setattr(raw_stream, "BLOCK_BYTES", 64 * LINE)
    res = ingest_raw(p, tmp_path / "s.mcap", provenance=PROV, truth=False, max_bad_row_fraction=0.9)
    assert not res.streamed and (tmp_path / "s.mcap").read_bytes() == ref
    kinds = {f.kind: f.count for f in res.qc.findings}
    assert "time_jump" not in kinds and kinds["backwards_time"] > 10_996  # the rows after 5000 ms too


def test_truth_sidecar_is_attached_as_open_recording_does(tmp_path):
    from click.testing import CliRunner

    from omotion.cli.main import cli

    sim = tmp_path / "sim"
    res = CliRunner().invoke(cli, ["simulate", "--motion", "static", "--duration", "20", "-o", str(sim)])
    assert res.exit_code == 0, res.output
    raw = next(sim.glob("*.txt"))
    got = ingest_raw(raw, tmp_path / "s.mcap", provenance=PROV)
    from omotion.ingest import open_recording

    rec = open_recording(raw)
    ref = write_session(rec, tmp_path / "ref.mcap", provenance=PROV)
    assert got.has_truth and not got.streamed
    assert (tmp_path / "s.mcap").read_bytes() == ref.read_bytes()
