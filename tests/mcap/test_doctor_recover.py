"""doctor on good and damaged files, recover on files cut at many points, session_summary."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap_helpers import T0_NS, make_calibration, make_orientation, make_recording

from omotion.errors import McapFormatError, OutputExistsError
from omotion.mcap import doctor, read_fused, read_session, recover, session_summary, write_session
from omotion.mcap import session as mcap_session


@pytest.fixture
def small_chunks(monkeypatch):
    monkeypatch.setattr(mcap_session, "CHUNK_TARGET_BYTES", 20_000)


@pytest.fixture
def good(tmp_path, small_chunks):
    rec = make_recording(2000, seed=21)
    return rec, write_session(
        rec, tmp_path / "good.mcap", calibration=make_calibration(), orientations=[make_orientation(rec)]
    )


def _summary(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def _damage(src, dst, offset, *, xor=0xFF):
    data = bytearray(src.read_bytes())
    data[offset] ^= xor
    dst.write_bytes(bytes(data))
    return dst


def test_doctor_good_file(good):
    _, p = good
    rep = doctor(p)
    assert rep.ok, [str(f) for f in rep.findings]
    assert rep.findings == ()
    assert set(rep.checks.values()) == {"pass"}
    s = _summary(p)
    assert rep.counts["messages"] == s.statistics.message_count
    assert rep.counts["chunks"] == len(s.chunk_indexes)
    assert rep.header["profile"] == "ros2"


def test_doctor_accepts_a_file_of_the_plain_mcap_writer(tmp_path):
    """doctor is not tied to omotion's layout: a valid file of another writer passes (with a warning)."""
    from mcap.writer import Writer

    p = tmp_path / "other.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh, chunk_size=500)
        w.start(profile="ros2", library="someone-else/1.0")
        sid = w.register_schema("x/msg/Y", "ros2msg", b"int32 a\n")
        c1 = w.register_channel("/a", "cdr", sid)
        c2 = w.register_channel("/b", "cdr", sid)
        for i in range(300):
            w.add_message(
                c1 if i % 3 else c2,
                log_time=1000 + i,
                data=b"\x00\x01\x00\x00" + struct.pack("<i", i),
                publish_time=1000 + i,
            )
        w.add_metadata("m", {"k": "v"})
        w.add_attachment(0, 5, "a.txt", "text/plain", b"hello")
        w.finish()
    rep = doctor(p)
    assert rep.ok, [str(f) for f in rep.findings]
    assert rep.verdict("header") == "warn"
    assert "not written by omotion" in str(rep.findings[0])


def test_doctor_flipped_byte_in_chunk_fails_crc(tmp_path, small_chunks):
    rec = make_recording(1500, seed=22)
    p = write_session(rec, tmp_path / "raw.mcap", compression="")  # uncompressed: the CRC must catch it
    ci = _summary(p).chunk_indexes[3]
    bad = _damage(p, tmp_path / "bad.mcap", ci.chunk_start_offset + ci.chunk_length - 100, xor=0x01)
    rep = doctor(bad)
    assert not rep.ok
    assert rep.verdict("chunks") == "fail"
    msg = str(rep.errors("chunks")[0])
    assert "chunk CRC mismatch" in msg and f"offset {ci.chunk_start_offset}" in msg
    assert rep.verdict("data_crc") == "fail"
    assert rep.verdict("header") == "pass"


def test_doctor_flipped_byte_in_zstd_chunk(tmp_path, good):
    _, p = good
    ci = _summary(p).chunk_indexes[2]
    bad = _damage(p, tmp_path / "bad.mcap", ci.chunk_start_offset + ci.chunk_length // 2)
    rep = doctor(bad)
    assert not rep.ok
    assert rep.verdict("chunks") == "fail"
    assert rep.verdict("data_crc") == "fail"


@pytest.mark.parametrize("frac", [0.05, 0.5, 0.97])
def test_doctor_truncated(tmp_path, good, frac):
    _, p = good
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * frac)])
    rep = doctor(cut)
    assert not rep.ok
    assert rep.verdict("magic") == "fail"
    assert rep.verdict("summary") == "fail"
    assert any("truncated" in f.message for f in rep.findings)


def _summary_records(data: bytes):
    footer = len(data) - 8 - (9 + 20)
    summary_start, _offsets, _crc = struct.unpack_from("<QQI", data, footer + 9)
    pos, out = summary_start, []
    while pos < footer:
        op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        out.append((op, pos))
        pos += 9 + length
    return out


def test_doctor_wrong_statistics(tmp_path, good):
    _, p = good
    data = bytearray(p.read_bytes())
    stats_at = next(pos for op, pos in _summary_records(bytes(data)) if op == 0x0B)
    count = struct.unpack_from("<Q", data, stats_at + 9)[0]
    struct.pack_into("<Q", data, stats_at + 9, count + 5)
    bad = tmp_path / "stats.mcap"
    bad.write_bytes(bytes(data))
    rep = doctor(bad)
    assert rep.verdict("statistics") == "fail"
    assert f"message_count = {count + 5}, the data has {count}" in str(rep.errors("statistics")[0])
    assert rep.verdict("summary") == "fail"  # and the summary CRC no longer matches
    assert "summary CRC mismatch" in str(rep.errors("summary")[0])
    assert rep.verdict("chunks") == "pass"


def test_doctor_wrong_chunk_index(tmp_path, good):
    _, p = good
    data = bytearray(p.read_bytes())
    ci_at = next(pos for op, pos in _summary_records(bytes(data)) if op == 0x08)
    start = struct.unpack_from("<Q", data, ci_at + 9)[0]
    struct.pack_into("<Q", data, ci_at + 9, start + 1)  # message_start_time off by one
    bad = tmp_path / "ci.mcap"
    bad.write_bytes(bytes(data))
    rep = doctor(bad)
    assert rep.verdict("chunk_indexes") == "fail"
    assert "times" in str(rep.errors("chunk_indexes")[0])


def test_doctor_order_and_references(tmp_path):
    from mcap.writer import Writer

    p = tmp_path / "bad_refs.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="test")
        cid = w.register_channel("/orphan", "cdr", schema_id=7)  # no schema 7
        for t in (10, 30, 20):  # backwards in time on one channel
            w.add_message(cid, log_time=t, data=b"\x00\x01\x00\x00", publish_time=t)
        w.finish()
    rep = doctor(p)
    assert rep.verdict("schemas_channels") == "fail"
    assert "references schema 7" in str(rep.errors("schemas_channels")[0])
    assert rep.verdict("log_time_order") == "fail"
    assert "log_time goes backwards on channel 1 (/orphan)" in str(rep.errors("log_time_order")[0])


def test_doctor_not_mcap(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello world, not mcap at all")
    rep = doctor(p)
    assert not rep.ok and rep.verdict("magic") == "fail"
    with pytest.raises(McapFormatError, match="file not found"):
        doctor(tmp_path / "nope.mcap")


# --------------------------------------------------------------------------------------------------
# recover
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("frac", [0.03, 0.2, 0.41, 0.5, 0.77, 0.93, 0.999])
def test_recover_cut_at_several_points(tmp_path, good, frac):
    rec, p = good
    data = p.read_bytes()
    total = _summary(p).statistics.message_count
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * frac)])
    rep = recover(cut, tmp_path / "fixed.mcap")
    fixed = tmp_path / "fixed.mcap"
    assert doctor(fixed).ok
    got = read_session(fixed)
    k = len(got)
    # what is recovered is exactly a prefix of the original samples
    assert 0 < k <= len(rec)
    assert np.array_equal(got.time_ns, rec.time_ns[:k])
    assert np.array_equal(got.acc.view(np.uint64), rec.acc[:k].view(np.uint64))
    assert got.info == rec.info  # metadata is written before the data
    # the QC says what was lost (issue 16: it used to repeat "2000 of 2000 rows kept")
    assert got.qc.rows_read == rec.qc.rows_read and got.qc.rows_kept == k
    assert got.qc.findings[: len(rec.qc.findings)] == rec.qc.findings
    last = got.qc.findings[-1]
    if k < len(rec):
        assert last.kind == "recovered_partial" and last.severity == "error"
        assert f"{k} of {len(rec)} samples kept, {len(rec) - k} lost" in last.message
        assert last.count == len(rec) - k
    else:  # cut inside the summary: every sample kept
        assert rep.status == "complete" and last.kind == "recovered_complete" and last.severity == "info"
    assert rep.messages_recovered == _summary(fixed).statistics.message_count
    assert rep.messages_recovered <= total
    if frac < 0.99:
        assert rep.status == "partial" and not rep.data_intact
        assert rep.messages_recovered < total
    # the messages known lost never exceed what is really missing
    assert rep.messages_lost <= total - rep.messages_recovered


def test_recover_cut_in_summary_loses_nothing(tmp_path, good):
    _, p = good
    data = p.read_bytes()
    total = _summary(p).statistics.message_count
    data_end = data.rfind(b"\x0f\x04\x00\x00\x00\x00\x00\x00\x00", 0, len(data) - 8)  # DataEnd record
    for cut_at in (data_end + 13, data_end + 13 + 50, len(data) - 20):
        cut = tmp_path / "cut.mcap"
        cut.write_bytes(data[:cut_at])
        rep = recover(cut, tmp_path / "fixed.mcap", overwrite=True)
        assert rep.status == "complete", rep
        assert rep.messages_recovered == total and rep.messages_lost == 0
    # an unfinished file that ends on a record boundary (before DataEnd): everything written kept
    cut.write_bytes(data[:data_end])
    rep = recover(cut, tmp_path / "fixed.mcap", overwrite=True)
    assert rep.status == "complete" and rep.messages_recovered == total
    assert any("unfinished" in n for n in rep.notes)


def test_recover_intact_file_is_identity(tmp_path, good):
    rec, p = good
    rep = recover(p, tmp_path / "copy.mcap")
    assert rep.status == "complete" and rep.ended_cleanly and rep.lost_exact
    assert rep.messages_lost == 0 and rep.messages_recovered == _summary(p).statistics.message_count
    got = read_fused(tmp_path / "copy.mcap")
    assert np.array_equal(got.recording.time_ns, rec.time_ns)
    assert np.array_equal(got.recording.gyr, rec.gyr)
    assert np.array_equal(got.recording.acc, rec.acc)
    assert "paper" in got.orientations
    assert got.calibration is not None


def test_recover_damaged_chunk_counts_its_messages(tmp_path, good):
    _, p = good
    s = _summary(p)
    ci = s.chunk_indexes[4]
    bad = _damage(p, tmp_path / "bad.mcap", ci.chunk_start_offset + ci.chunk_length // 2)
    rep = recover(bad, tmp_path / "fixed.mcap")
    assert rep.chunks_damaged == 1 and rep.status == "partial"
    fixed_stats = _summary(tmp_path / "fixed.mcap").statistics
    lost_here = s.statistics.message_count - fixed_stats.message_count
    assert lost_here > 0
    assert rep.messages_lost == lost_here and rep.lost_exact
    assert doctor(tmp_path / "fixed.mcap").ok


def test_recover_nothing_readable(tmp_path, good):
    _, p = good
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x00" * 100)
    with pytest.raises(McapFormatError, match="nothing recoverable: not an MCAP file"):
        recover(junk, tmp_path / "out.mcap")
    head = tmp_path / "head.mcap"
    head.write_bytes(p.read_bytes()[:200])
    with pytest.raises(McapFormatError, match="nothing recoverable: no complete message"):
        recover(head, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()


def test_recover_no_clobber(tmp_path, good):
    _, p = good
    out = tmp_path / "o.mcap"
    out.write_bytes(b"keep")
    with pytest.raises(OutputExistsError, match="output exists"):
        recover(p, out)
    assert out.read_bytes() == b"keep"


def test_recover_generic_file_with_mixed_chunks(tmp_path):
    from mcap.writer import Writer

    p = tmp_path / "mixed.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh, chunk_size=600)
        w.start(profile="ros2", library="x")
        sid = w.register_schema("x/msg/Y", "ros2msg", b"int32 a\n")
        c1, c2 = w.register_channel("/a", "cdr", sid), w.register_channel("/b", "cdr", sid)
        for i in range(400):
            w.add_message(
                c1 if i % 2 else c2, log_time=i, data=b"\x00\x01\x00\x00" + bytes(i % 13), publish_time=i
            )
        w.finish()
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    rep = recover(cut, tmp_path / "fixed.mcap")
    assert rep.status == "partial" and 0 < rep.messages_recovered < 400
    assert doctor(tmp_path / "fixed.mcap").ok
    from mcap.reader import make_reader

    with open(tmp_path / "fixed.mcap", "rb") as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages()]
    assert times == list(range(rep.messages_recovered))


def test_session_summary(good):
    rec, p = good
    s = session_summary(p)
    assert s["session"] == "S012-knee-01" and s["subject"] == "S012"
    assert s["device"] == "O-Motion 9DOF AHRS" and s["serial"] == "OM9-00421"
    assert s["samples"] == len(rec)
    assert s["duration_s"] == pytest.approx((rec.time_ns[-1] - rec.time_ns[0]) / 1e9)
    assert s["start_time_ns"] == T0_NS
    topics = {c["topic"]: c["messages"] for c in s["channels"]}
    assert topics["/imu/mag"] == 1000 and topics["/orientation/paper/state"] == 2000
    assert s["rates_hz"]["imu"] == pytest.approx(100.0, rel=0.01)
    assert s["rates_hz"]["mag"] == pytest.approx(50.0, rel=0.01)
    assert [f["kind"] for f in s["qc"]["findings"]] == ["gap", "skipped_row"]
    assert s["attachments"] == ["calibration.json"]
    assert "omotion.calibration" in s["metadata"]


def test_doctor_chunk_header_times(tmp_path, good):
    _, p = good
    ci = _summary(p).chunk_indexes[1]
    data = bytearray(p.read_bytes())
    struct.pack_into("<Q", data, ci.chunk_start_offset + 9, ci.message_start_time - 1)
    bad = tmp_path / "times.mcap"
    bad.write_bytes(bytes(data))
    rep = doctor(bad)
    assert rep.verdict("chunks") == "fail"
    assert "chunk header times" in str(rep.errors("chunks")[0])
    assert rep.verdict("chunk_indexes") == "fail"  # the index no longer matches the chunk either
    assert rep.verdict("data_crc") == "fail"


def test_read_after_losing_an_imu_chunk(tmp_path, good):
    """A salvaged file whose middle IMU chunk was lost still reads; the magnetometer messages of
    that block are dropped and reported in the QC record.
    """
    rec, p = good
    s = _summary(p)
    imu_id = next(c for c, ch in s.channels.items() if ch.topic == "/imu/data_raw")
    imu_chunks = [ci for ci in s.chunk_indexes if list(ci.message_index_offsets) == [imu_id]]
    ci = imu_chunks[len(imu_chunks) // 2]
    bad = _damage(p, tmp_path / "bad.mcap", ci.chunk_start_offset + ci.chunk_length // 2)
    recover(bad, tmp_path / "fixed.mcap")
    got = read_session(tmp_path / "fixed.mcap")
    lost = (rec.time_ns >= ci.message_start_time) & (rec.time_ns <= ci.message_end_time)
    assert lost.sum() > 0
    assert np.array_equal(got.time_ns, rec.time_ns[~lost])
    assert np.array_equal(got.gyr, rec.gyr[~lost])
    orphan = got.qc.by_kind("orphan_messages")
    mag_lost = int((lost & ~np.isnan(rec.mag).all(axis=1)).sum())
    assert [f.count for f in orphan if "/imu/mag " in f.message] == [mag_lost]


@settings(max_examples=20, deadline=None)
@given(frac=st.floats(min_value=0.0, max_value=1.0))
def test_recover_any_cut_property(tmp_path_factory, frac):
    """Wherever a file is cut, recover either says nothing is recoverable or writes a valid file
    holding a prefix of every channel's samples, never more than the original.
    """
    tmp = tmp_path_factory.mktemp("cut")
    rec = make_recording(800, seed=23, extra=False)
    old = mcap_session.CHUNK_TARGET_BYTES
    mcap_session.CHUNK_TARGET_BYTES = 20_000
    try:
        p = write_session(rec, tmp / "s.mcap")
    finally:
        mcap_session.CHUNK_TARGET_BYTES = old
    data = p.read_bytes()
    cut = tmp / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * frac)])
    try:
        rep = recover(cut, tmp / "fixed.mcap")
    except McapFormatError as exc:
        assert "nothing recoverable" in str(exc)
        assert not (tmp / "fixed.mcap").exists()
        return
    assert doctor(tmp / "fixed.mcap").ok
    got = read_session(tmp / "fixed.mcap")
    k = len(got)
    assert np.array_equal(got.time_ns, rec.time_ns[:k])
    assert rep.status in ("complete", "partial")
    if rep.status == "complete":
        assert k == len(rec)
