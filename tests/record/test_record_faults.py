"""One test per fault the recorder must survive (the emulator injects them): disconnect and
reconnect, device restart, garbage bytes, counter wrap, clock drift, a stream without header, a full
output disk.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from record_helpers import (
    assert_same_samples,
    emulator_samples,
    journal_recording,
    record,
    rows,
    run_cli,
    running_emulator,
    sent_recording,
)

from omotion.mcap import read_metadata, read_session
from omotion.record.clock import ClockModel
from omotion.record.recorder import DiskFullError


def _kinds(rec) -> dict[str, int]:
    return {f.kind: f.count for f in rec.qc.findings}


def test_disconnect_reconnect_continues_with_the_gap_recorded(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with running_emulator("tcp", faults="disconnect", speed=10.0) as (emu, addr):
        s = record(addr, out, duration_s=9.0, session="d", reconnect_timeout_s=5.0)
    assert len(s.segments) == 1 and s.stop_reason.startswith("duration")
    kinds = [e["kind"] for e in s.events]
    assert kinds[:3] == ["connected", "lost", "connected"]
    got = read_session(s.segments[0].mcap)
    k = _kinds(got)
    assert k.get("gap", 0) >= 1 and k.get("partial_line", 0) >= 1  # the new connection's first line
    gap = max(np.diff(got.time_ns))
    assert gap > 0.5e9  # the session time that passed while the connection was down
    # the samples are the emulator's, before and after the reconnect (minus the distrusted first line)
    sent = sorted(emu.truth_ns)
    first_of_second = min(i for i in sent if i > 0.4 * 1000)
    expected = [i for i in sent if i != first_of_second and i < 900]
    assert_same_samples(got, rows(emulator_samples(emu, tmp_path), expected))
    assert_same_samples(journal_recording(s.segments[0].journal, tmp_path), got)
    meta = read_metadata(s.segments[0].mcap)["omotion.record"]
    assert [e["kind"] for e in meta["connection_events"]][:3] == ["connected", "lost", "connected"]


def test_device_restart_starts_a_second_segment(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with running_emulator("tcp", faults="restart", speed=20.0) as (emu, addr):
        s = record(addr, out, session="r", duration_s=9.9)
    assert [seg.samples for seg in s.segments] == [600, 390]
    assert s.segments[0].reason_end == "device restart (new header)"
    assert Path(s.segments[1].mcap).name == "r-002.mcap"
    sent = emulator_samples(emu, tmp_path)  # the samples before the restart
    a, b = read_session(s.segments[0].mcap), read_session(s.segments[1].mcap)
    assert_same_samples(a, rows(sent, range(600)))
    assert np.array_equal(b.acc, emulator_acc(emu, tmp_path)[600:990])
    for seg, rec in ((s.segments[0], a), (s.segments[1], b)):
        assert_same_samples(journal_recording(seg.journal, tmp_path), rec)
    # the second journal starts with the device's second header, as sent
    j2 = Path(s.segments[1].journal).read_bytes()
    assert j2.startswith(b"# omotion_format: 1\n") and b"timestamp_us,acc_x" in j2[:2000]
    assert b.time_ns[0] > a.time_ns[-1]


def emulator_acc(emu, tmp: Path) -> np.ndarray:
    """acc of every emulated sample (both sides of a restart), as the MCAP holds it."""
    from record_helpers import via_mcap

    from omotion.ingest import read_raw

    parts = []
    h1, h2 = emu.headers_sent
    for hdr, lines in ((h1, emu._lines[: emu._restart_at]), (h2, emu._lines[emu._restart_at :])):
        if not lines:
            continue
        p = tmp / f"part{len(parts)}.txt"
        p.write_bytes(b"\n".join(hdr + lines) + b"\n")
        parts.append(via_mcap(read_raw(p), tmp / f"part{len(parts)}.mcap").acc)
    return np.concatenate(parts)


def test_garbage_bytes_are_skipped_and_recorded(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with running_emulator("tcp", faults="garbage", speed=20.0, seed=3) as (emu, addr):
        s = record(addr, out, duration_s=9.5, session="g")
    got = read_session(s.segments[0].mcap)
    k = _kinds(got)
    assert k.get("garbage_bytes", 0) >= 1  # noise with a NUL byte: kept escaped in the journal
    assert sum(k.get(x, 0) for x in ("non_numeric", "wrong_field_count", "comment_line")) >= 1
    # every sample kept is the emulator's sample of that time, bit for bit; only hit lines are missing
    ref = emulator_samples(emu, tmp_path)
    idx = np.searchsorted(ref.time_ns, got.time_ns)
    assert np.array_equal(ref.time_ns[idx], got.time_ns)
    assert_same_samples(got, rows(ref, idx))
    assert 900 <= len(got) < 950
    journal = Path(s.segments[0].journal)
    assert b"\x00" not in journal.read_bytes()
    assert_same_samples(journal_recording(journal, tmp_path), got)


def test_counter_wrap_is_unwrapped(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with running_emulator("tcp", faults="wrap", speed=25.0) as (emu, addr):
        s = record(addr, out, duration_s=9.5, session="w")
    got = read_session(s.segments[0].mcap)
    assert _kinds(got).get("time_wrap") == 1
    assert np.all(np.diff(got.time_ns) == 10_000_000)
    sent = sent_recording(emu, tmp_path)
    assert_same_samples(got, rows(sent, range(950)))
    assert_same_samples(journal_recording(s.segments[0].journal, tmp_path), got)


@pytest.mark.parametrize("ppm", [300.0, 5000.0])
def test_drift_times_follow_the_counter_utc_follows_the_fit(tmp_path: Path, ppm: float) -> None:
    out = tmp_path / "out"
    with running_emulator("tcp", faults=f"drift={ppm:g}ppm", speed=1.0) as (emu, addr):
        s = record(addr, out, duration_s=6.0, session="c")
        emu.stop_event.set()
    got = read_session(s.segments[0].mcap)
    n = len(got)
    step = round(10_000 * (1 + ppm * 1e-6)) * 1000
    assert n == int(np.ceil(6e9 / step))  # 6 s of device time
    # sample times are the device counter's: its steps, no host jitter
    sent = sent_recording(emu, tmp_path)
    assert_same_samples(got, rows(sent, range(n)))
    assert abs(np.median(np.diff(got.time_ns)) - step) <= 1000
    # UTC of each sample from the clock model, against the emulator's truth (the instant it was sent)
    c = s.segments[0].clock
    model = ClockModel(
        c["device_ref_ns"], float(c["host_ref_ns"]), c["slope"], c["rms_residual_ms"], c["points"]
    )
    truth = np.array([emu.truth_ns[i] for i in range(n)])
    err_ms = (model.utc_ns(got.time_ns) - truth) / 1e6
    assert np.max(np.abs(err_ms)) < 10.0, f"UTC mapping off by up to {np.max(np.abs(err_ms)):.2f} ms"
    assert abs(model.device_clock_error_ppm - ppm) < 150.0  # 6 s of a busy shared machine: see decisions
    raw_err_ms = (got.time_ns - got.time_ns[0]) / 1e6 - (truth - truth[0]) / 1e6
    if ppm >= 5000:  # without the fit the device times would be off by more than 10 ms
        assert np.max(np.abs(raw_err_ms)) > 10.0


def test_no_header_uses_profile_and_options(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with running_emulator("tcp", faults="noheader", speed=25.0) as (emu, addr):
        s = record(addr, out, duration_s=9.0, session="nh", sample_rate_hz=100.0)
    got = read_session(s.segments[0].mcap)
    journal = Path(s.segments[0].journal)
    text = journal.read_text()
    # the first line of the connection (it may be cut) kept escaped, then the synthesized header
    assert text.startswith("#! first bytes of connection 1")
    assert text.splitlines()[1].startswith("#! omotion record: the device sent no header here")
    assert "# sample_rate_hz: 100\n" in text and "# acc_unit: g\n" in text
    assert "timestamp_us,acc_x,acc_y,acc_z,gyr_x,gyr_y,gyr_z,mag_x,mag_y,mag_z\n" in text
    ref = emulator_samples(emu, tmp_path)
    # the first line of a connection is distrusted (it may be cut): samples 1..900
    assert len(got) == 900
    assert_same_samples(got, rows(ref, range(1, 901)), times=False)
    assert np.array_equal(np.diff(got.time_ns), np.diff(ref.time_ns[1:901]))
    assert got.info.nominal_rate_hz == 100.0
    assert_same_samples(journal_recording(journal, tmp_path), got)


def test_sample_rate_option_contradicting_the_header_is_an_error(tmp_path: Path) -> None:
    from omotion.errors import OmotionError

    with running_emulator("tcp", speed=25.0) as (emu, addr):
        with pytest.raises(OmotionError, match="contradicts the option sample_rate_hz"):
            record(addr, tmp_path / "out", duration_s=2.0, sample_rate_hz=200.0)
        emu.stop_event.set()


def test_split_makes_segments_that_join_to_the_session(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with running_emulator("tcp", speed=25.0) as (emu, addr):
        s = record(addr, out, duration_s=9.5, split_s=3.0, session="sp")
    assert [seg.samples for seg in s.segments] == [300, 300, 300, 50]
    recs = [read_session(seg.mcap) for seg in s.segments]
    sent = sent_recording(emu, tmp_path)
    joined = type(sent)(
        np.concatenate([r.time_ns for r in recs]),
        np.concatenate([r.acc for r in recs]),
        np.concatenate([r.gyr for r in recs]),
        np.concatenate([r.mag for r in recs]),
        sent.info,
    )
    assert_same_samples(joined, rows(sent, range(950)))
    for seg, rec in zip(s.segments, recs, strict=True):
        assert_same_samples(journal_recording(seg.journal, tmp_path), rec)


@pytest.fixture
def small_disk(tmp_path: Path):
    d = tmp_path / "disk"
    d.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("no mount command: cannot make a small tmpfs")
    p = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(d)], capture_output=True, text=True, timeout=30
    )
    if p.returncode != 0:
        pytest.skip(
            f"cannot mount a 2 MB tmpfs here ({p.stderr.strip() or p.returncode}): needs root and "
            "mount permission"
        )
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True, timeout=30)


def test_full_disk_stops_with_a_clear_message_and_a_recoverable_file(
    tmp_path: Path, small_disk: Path
) -> None:
    filler = small_disk / "filler"
    with open(filler, "wb") as fh:  # leave about 150 kB
        fh.write(b"\0" * (2 * 1024 * 1024 - 150 * 1024))
    out = small_disk / "out"
    # the emulator streams long enough to fill the disk and the recorder waits out a starved emulator
    # (a busy machine: the emulator's thread silent 1.8 s was once taken for a lost source)
    with running_emulator("tcp", speed=50.0, duration_s=600.0) as (emu, addr):
        with pytest.raises(DiskFullError, match="output not writable") as ei:
            record(addr, out, session="full", reconnect_timeout_s=10.0)
        emu.stop_event.set()
    assert "No space left" in str(ei.value) and "omotion recover" in str(ei.value)
    journal = out / "full.raw.txt"
    assert journal.exists() and journal.stat().st_size > 0
    filler.unlink()  # the user frees space; running record again finishes the file
    p = run_cli(tmp_path, "record", "tcp://127.0.0.1:9", "-o", str(out), "-q")
    assert p.returncode == 3, p.stderr
    got = read_session(out / "full.mcap")
    assert len(got) > 100
    jr = journal_recording(journal, tmp_path)
    assert_same_samples(got, rows(jr, range(len(got))))
