"""End to end against the emulator, over TCP and a pseudo-terminal: the MCAP holds the emulator's
samples bit for bit, and the journal ingests to the same samples.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from record_helpers import assert_same_samples, journal_recording, record, running_emulator, sent_recording

from omotion.ingest import read_raw
from omotion.mcap import read_metadata, read_session


@pytest.mark.parametrize("transport", ["tcp", "pty"])
def test_samples_bit_for_bit(tmp_path: Path, transport: str) -> None:
    out = tmp_path / "out"
    # the device holds the line after its last sample until the test ends (hold_s; stopped at the
    # block's exit): the recorder stops on its duration, not on the device closing (with the default
    # 0.3 s, a loaded machine's recorder reached its 950th sample after the close: a "lost" event)
    with running_emulator(transport, speed=25.0, hold_s=60.0) as (emu, addr):
        s = record(addr, out, duration_s=9.5, session="e2e")
    assert s.stop_reason.startswith("duration")
    assert [seg.samples for seg in s.segments] == [950]
    mcap = Path(s.segments[0].mcap)
    assert mcap.name == "e2e.mcap" and not Path(str(mcap) + ".partial").exists()
    got = read_session(mcap)
    sent = sent_recording(emu, tmp_path)
    # the first 950 samples the emulator sent (the recording stopped after 9.5 s of samples)
    assert len(sent) == 1000
    first = type(sent)(sent.time_ns[:950], sent.acc[:950], sent.gyr[:950], sent.mag[:950], sent.info)
    assert_same_samples(got, first)
    # the journal is a raw export that ingests to the same samples
    journal = Path(s.segments[0].journal)
    assert journal.name == "e2e.raw.txt"
    assert_same_samples(journal_recording(journal, tmp_path), got)
    # its header is the device's, byte for byte
    sent_header = bytes(emu.sent[0]).split(b"\ntimestamp_us")[0]
    assert journal.read_bytes().startswith(sent_header)
    meta = read_metadata(mcap)
    assert meta["omotion.session"]["start_time"] == read_raw(journal).info.start_time
    assert got.qc.rows_kept == 950
    rec_meta = meta["omotion.record"]
    assert rec_meta["source"] == addr and rec_meta["journal"] == "e2e.raw.txt"
    assert [e["kind"] for e in rec_meta["connection_events"]] == ["connected"]
    assert rec_meta["clock"]["points"] > 10


def test_cli_record_json(tmp_path: Path) -> None:
    import json

    from record_helpers import run_cli

    out = tmp_path / "out"
    with running_emulator("tcp", speed=25.0) as (emu, addr):
        p = run_cli(
            tmp_path, "record", addr, "-o", str(out), "--duration", "5", "--json", "-q", "--session", "cli"
        )
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout)
    assert summary["samples"] == 500 and summary["stop_reason"].startswith("duration")
    assert (out / "cli.mcap").exists() and (out / "cli.raw.txt").exists()
    got = read_session(out / "cli.mcap")
    assert np.all(np.diff(got.time_ns) == 10_000_000)


def test_simulate_serve_cli_streams_to_record(tmp_path: Path) -> None:
    import subprocess

    from record_helpers import cli, cli_env, record

    emu = subprocess.Popen(
        cli(
            "simulate",
            "--motion",
            "figure8",
            "--duration",
            "10",
            "--serve",
            "tcp://127.0.0.1:0",
            "--speed",
            "25",
            "--faults",
            "drop",
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=cli_env(tmp_path),
    )
    try:
        addr = emu.stdout.readline().strip()
        assert addr.startswith("tcp://127.0.0.1:"), emu.stderr.read()
        s = record(addr, tmp_path / "out", duration_s=9.0, session="cli-emu", reconnect_timeout_s=5.0)
        emu.wait(timeout=60)
    finally:
        if emu.poll() is None:
            emu.kill()
            emu.wait(timeout=30)
    assert emu.returncode == 0
    got = read_session(s.segments[0].mcap)
    assert 850 <= len(got) < 900  # about 1 % of the lines dropped by the emulator
    assert any(f.kind == "gap" for f in got.qc.findings)
    assert_same_samples(journal_recording(s.segments[0].journal, tmp_path), got)
