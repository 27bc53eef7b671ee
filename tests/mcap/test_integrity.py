"""Issue 16, MCAP part: the reader verifies chunk CRCs on every read (fast and plain path) and names
the damaged chunk, its topic and time span with `omotion recover` as the way out; a recovered file's
QC says what was lost.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from mcap_helpers import make_recording

from omotion.cli.main import cli
from omotion.errors import McapFormatError
from omotion.mcap import SessionWriter, read_fused, read_session, recover, write_session
from omotion.mcap import session as mcap_session


def _chunk_indexes(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    return s, sorted(s.chunk_indexes, key=lambda c: c.chunk_start_offset)


def _imu_chunks(path):
    s, cis = _chunk_indexes(path)
    imu = next(cid for cid, c in s.channels.items() if c.topic == "/imu/data_raw")
    return [c for c in cis if set(c.message_index_offsets) == {imu}]


def _flip(src: Path, dst: Path, offset: int, bit: int = 0) -> Path:
    data = bytearray(src.read_bytes())
    data[offset] ^= 1 << bit
    dst.write_bytes(bytes(data))
    return dst


@pytest.fixture
def session(tmp_path, monkeypatch):
    monkeypatch.setattr(mcap_session, "CHUNK_TARGET_BYTES", 20_000)
    rec = make_recording(2000, seed=31)
    return rec, write_session(rec, tmp_path / "s.mcap", compression="")


@pytest.mark.parametrize("reader", ["fast", "plain", "auto"])
def test_bit_flip_in_chunk_data_is_refused_with_the_chunk_named(tmp_path, session, reader):
    rec, p = session
    ci = _imu_chunks(p)[3]
    # a bit in the records of an uncompressed chunk: only the CRC can tell
    bad = _flip(p, tmp_path / "bad.mcap", ci.chunk_start_offset + ci.chunk_length - 100, bit=3)
    with pytest.raises(McapFormatError) as e:
        read_session(bad, reader=reader)
    msg = str(e.value)
    assert "chunk CRC mismatch" in msg and f"offset {ci.chunk_start_offset}" in msg
    assert "/imu/data_raw" in msg and "`omotion recover`" in msg
    assert "2026-03-14T09:2" in msg  # the chunk's time span, UTC
    assert msg.startswith(str(bad))


def test_every_chunk_kind_is_checked_by_read_fused(tmp_path, monkeypatch):
    """A flip in any chunk the reader decodes is an error, whatever the topic (fused files too)."""
    from mcap_helpers import make_calibration, make_orientation

    monkeypatch.setattr(mcap_session, "CHUNK_TARGET_BYTES", 20_000)
    rec = make_recording(600, seed=32)
    p = write_session(
        rec,
        tmp_path / "f.mcap",
        calibration=make_calibration(),
        orientations=[make_orientation(rec)],
        compression="",
    )
    s, cis = _chunk_indexes(p)
    seen = set()
    for ci in cis:
        (cid,) = ci.message_index_offsets
        topic = s.channels[cid].topic
        if topic in seen:
            continue
        seen.add(topic)
        bad = _flip(p, tmp_path / "bad.mcap", ci.chunk_start_offset + ci.chunk_length - 8)
        with pytest.raises(McapFormatError, match="chunk CRC mismatch") as e:
            read_fused(bad)
        assert topic in str(e.value)
    assert len(seen) >= 7


def test_bit_flip_in_a_zstd_chunk_is_refused(tmp_path, monkeypatch):
    """In a compressed chunk the flip breaks decompression or the CRC: either way an error naming
    the chunk, never fewer samples.
    """
    monkeypatch.setattr(mcap_session, "CHUNK_TARGET_BYTES", 20_000)
    rec = make_recording(2000, seed=33)
    p = write_session(rec, tmp_path / "z.mcap")
    for k, ci in enumerate(_imu_chunks(p)[:6]):
        for frac in (0.3, 0.7):
            at = ci.chunk_start_offset + int(ci.chunk_length * frac)
            bad = _flip(p, tmp_path / "bad.mcap", at, bit=k % 8)
            for reader in ("fast", "plain"):
                with pytest.raises(McapFormatError, match="`omotion recover`") as e:
                    read_session(bad, reader=reader)
                assert f"offset {ci.chunk_start_offset}" in str(e.value)


def test_commands_refuse_a_damaged_session(tmp_path, session):
    """calibrate and fuse exit 1 with the message instead of working on a shorter session."""
    _, p = session
    ci = _imu_chunks(p)[2]
    bad = _flip(p, tmp_path / "bad.mcap", ci.chunk_start_offset + ci.chunk_length - 64)
    r = CliRunner().invoke(cli, ["fuse", str(bad), "-o", str(tmp_path / "fused.mcap")])
    assert r.exit_code == 1, r.output
    assert "chunk CRC mismatch" in r.output and "omotion recover" in r.output
    assert not (tmp_path / "fused.mcap").exists()


def test_recovered_file_qc_states_the_loss(tmp_path, session):
    rec, p = session
    ci = _imu_chunks(p)[5]
    bad = _flip(p, tmp_path / "bad.mcap", ci.chunk_start_offset + ci.chunk_length - 64)
    rep = recover(bad, tmp_path / "fixed.mcap")
    assert rep.status == "partial" and rep.chunks_damaged == 1
    got = read_session(tmp_path / "fixed.mcap")
    lost = len(rec) - len(got)
    assert lost > 0
    assert got.qc.rows_read == rec.qc.rows_read and got.qc.rows_kept == len(got)
    (f,) = got.qc.by_kind("recovered_partial")
    assert f.severity == "error" and f.count == lost
    assert f"{len(got)} of {len(rec)} samples kept, {lost} lost" in f.message
    assert "1 damaged chunk(s)" in f.message and "samples kept from 2026-03-14T09:2" in f.message
    # and `omotion info` says it too
    r = CliRunner().invoke(cli, ["info", str(tmp_path / "fixed.mcap")])
    assert r.exit_code == 0
    assert f"{len(got)} of {rec.qc.rows_read} rows kept" in r.output
    assert "recovered_partial" in r.output


def test_recovered_unfinished_stream_says_the_count_is_unknown(tmp_path):
    """A streamed file whose writer stopped after a flush (no QC, no statistics yet)."""
    rec = make_recording(1000, seed=34, truth=False, extra=False)
    w = SessionWriter(tmp_path / "live.mcap", rec.info)
    w.append(rec)
    w.flush()
    unfinished = tmp_path / "copy.mcap.partial"
    unfinished.write_bytes(w.partial_path.read_bytes())
    w.close()
    omotion = str(Path(sys.executable).with_name("omotion"))
    r = subprocess.run(
        [omotion, "recover", str(unfinished), "-o", str(tmp_path / "r.mcap")],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")},
    )
    assert r.returncode == 0, r.stderr  # nothing that was written is lost
    got = read_session(tmp_path / "r.mcap")
    assert len(got) == 1000
    (f,) = got.qc.by_kind("recovered_partial")
    assert f.severity == "warning"
    assert "1000 samples kept, how many were lost is not known" in f.message
    assert "not finished" in f.message


@pytest.mark.parametrize("fused", [False, True])
def test_a_bit_flip_anywhere_is_refused_never_read_as_good(tmp_path, monkeypatch, fused):
    """Any single bit flipped at a seeded random offset of a session or fused file — chunk, message
    index, metadata, attachment, summary or footer — makes every reader refuse the file: the chunk
    CRCs cover the messages, the data-section and summary CRCs everything else (before, a flip in
    the metadata could change the session's subject or calibration silently).
    """
    import random

    from mcap_helpers import make_calibration, make_orientation

    from omotion.errors import OmotionError
    from omotion.mcap import read_metadata

    monkeypatch.setattr(mcap_session, "CHUNK_TARGET_BYTES", 20_000)
    rec = make_recording(800, seed=34)
    kw = {"calibration": make_calibration(), "orientations": [make_orientation(rec)]} if fused else {}
    good = write_session(rec, tmp_path / "g.mcap", **kw)
    size = good.stat().st_size
    rng = random.Random(16 + fused)
    offsets = sorted(rng.sample(range(size), 40)) + [size - 20, size - 40, 4, 10]  # footer, header
    read = read_fused if fused else read_session
    for at in offsets:
        bad = _flip(good, tmp_path / "bad.mcap", at, bit=rng.randrange(8))
        with pytest.raises(OmotionError):
            read(bad)
        with pytest.raises(OmotionError):
            read_metadata(bad)
