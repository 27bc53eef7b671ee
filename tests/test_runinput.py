"""``omotion run``'s first stage streams a raw export into session.mcap and reads the recording back
(:mod:`omotion.runinput`, issue 15 item 1): the same recording and the same session file bytes as the
whole-file path (``open_recording`` then ``write_session``), a plan refused leaves no session file,
and a provenance decided by the plan rewrites the file as the whole-file path writes it.

Fixtures: the simulator's sessions written as raw exports (without a truth sidecar: with one the run
reads whole, also tested).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from omotion.errors import CalibrationError
from omotion.ingest import open_recording
from omotion.ingest.rawwrite import RawVariant, write_raw
from omotion.mcap import provenance as mcap_provenance
from omotion.mcap import read_session, write_session
from omotion.runinput import open_for_run, streams
from omotion.simulation import save_truth, simulate
from smaps_helpers import resident_kb


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def raw(tmp_path_factory) -> Path:
    """A 60 s simulated export at 100 Hz with a lower-rate magnetometer (empty mag fields)."""
    d = tmp_path_factory.mktemp("raw")
    rec = simulate("knee-flexion", duration_s=60.0, sample_rate_hz=100.0, seed=3, session="RI-1")
    return write_raw(rec, d / "RI-1.txt", RawVariant(mag_every=4))


def _prov(planned) -> dict:
    return mcap_provenance({"command": "test", **({"location": planned} if planned else {})})


def test_stream_gives_the_whole_file_path_recording_and_bytes(raw: Path, tmp_path: Path) -> None:
    assert streams(raw, None)
    seen = []
    rec, planned = open_for_run(
        raw, tmp_path / "s.mcap", profile=None, plan=lambda r: seen.append(len(r)) or None, provenance=_prov
    )
    assert planned is None and seen == [len(rec)]
    ref = open_recording(raw)
    for name in ("time_ns", "acc", "gyr", "mag"):
        a, b = getattr(rec, name), getattr(ref, name)
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
    assert rec.info == ref.info and rec.qc == ref.qc
    whole = write_session(ref, tmp_path / "w.mcap", provenance=_prov(None))
    assert _sha(tmp_path / "s.mcap") == _sha(whole)


def test_plan_refused_leaves_no_session_file(raw: Path, tmp_path: Path) -> None:
    def refuse(rec):
        raise CalibrationError("segment calibration refused", where=rec.info.session)

    with pytest.raises(CalibrationError, match="segment calibration refused"):
        open_for_run(raw, tmp_path / "s.mcap", profile=None, plan=refuse, provenance=_prov)
    assert not (tmp_path / "s.mcap").exists()
    assert list(tmp_path.iterdir()) == []  # no partial file or spool either


def test_plan_changing_the_provenance_rewrites_the_file(raw: Path, tmp_path: Path) -> None:
    s = tmp_path / "s.mcap"
    rec, planned = open_for_run(raw, s, profile=None, plan=lambda r: "thigh", provenance=_prov)
    assert planned == "thigh"
    whole = write_session(open_recording(raw), tmp_path / "w.mcap", provenance=_prov("thigh"))
    assert _sha(tmp_path / "s.mcap") == _sha(whole)
    assert read_session(tmp_path / "s.mcap").info == rec.info


def test_truth_sidecar_and_mcap_input_read_whole(raw: Path, tmp_path: Path) -> None:
    rec = simulate("arm-raise", duration_s=10.0, sample_rate_hz=50.0, seed=4, session="RI-2")
    p = write_raw(rec, tmp_path / "RI-2.txt")
    save_truth(rec, p)
    assert not streams(p, None)  # the truth is matched on the whole time column
    got, _ = open_for_run(p, tmp_path / "s.mcap", profile=None, plan=lambda r: None, provenance=_prov)
    assert got.truth is not None
    assert not streams(tmp_path / "s.mcap", None)  # a session MCAP: read whole, written again
    again, _ = open_for_run(tmp_path / "s.mcap", tmp_path / "t.mcap", profile=None, plan=lambda r: None,
                            provenance=_prov)  # fmt: skip
    assert np.array_equal(again.acc, got.acc)


def _same_recording(rec, ref) -> None:
    for name in ("time_ns", "acc", "gyr", "mag"):
        a, b = getattr(rec, name), getattr(ref, name)
        assert (a is None) == (b is None), name
        if a is not None:
            assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
    assert rec.extra.keys() == ref.extra.keys()
    for k in ref.extra:
        assert rec.extra[k].dtype == ref.extra[k].dtype and np.array_equal(rec.extra[k], ref.extra[k]), k
    assert rec.info == ref.info and rec.qc == ref.qc


def test_small_blocks_and_extra_columns(tmp_path: Path, monkeypatch) -> None:
    """Blocks of ~2 kB (many blocks), extra columns (temp_c, status): the same recording."""
    from omotion.ingest import raw_stream

    rec = simulate("arm-raise", duration_s=20.0, sample_rate_hz=50.0, seed=5, session="RI-3")
    p = write_raw(rec, tmp_path / "RI-3.txt", RawVariant(extra_columns=True, mag_every=3))
    monkeypatch.setattr(raw_stream, "BLOCK_BYTES", 2000)
    got, _ = open_for_run(p, tmp_path / "s.mcap", profile=None, plan=lambda r: None, provenance=_prov)
    ref = open_recording(p)
    assert ref.extra  # the case is exercised
    _same_recording(got, ref)
    # the arrays sized too small for the session (a hint of 10 rows): they grow, same recording
    import omotion.runinput as runinput

    monkeypatch.setattr(runinput, "_rows_hint", lambda src: 10)
    grown, _ = open_for_run(p, tmp_path / "t.mcap", profile=None, plan=lambda r: None, provenance=_prov)
    _same_recording(grown, ref)
    # the same spilled (every array in a memory-mapped file, released block by block as written)
    from omotion import _spill

    monkeypatch.setattr(_spill, "SPILL_BYTES", 0)
    spilled, _ = open_for_run(p, tmp_path / "u.mcap", profile=None, plan=lambda r: None, provenance=_prov)
    assert _spill._mapping(spilled.gyr) is not None
    _same_recording(spilled, ref)


def test_fallback_to_the_whole_file_after_blocks_were_given(tmp_path: Path, monkeypatch) -> None:
    """An extra column found not numeric in a late block: ingest reads the file again whole and
    hands the whole recording over (index 0): the blocks given before are dropped, not joined.
    """
    from omotion.ingest import raw_stream

    rec = simulate("arm-raise", duration_s=20.0, sample_rate_hz=50.0, seed=6, session="RI-4")
    p = write_raw(rec, tmp_path / "RI-4.txt", RawVariant(extra_columns=True))
    lines = p.read_text().splitlines()
    j = next(line for line in lines if line.startswith("time")).split(",").index("status")
    fields = lines[-5].split(",")
    fields[j] = "ERR"
    lines[-5] = ",".join(fields)
    p.write_text("\n".join(lines) + "\n")
    monkeypatch.setattr(raw_stream, "BLOCK_BYTES", 2000)
    got, _ = open_for_run(p, tmp_path / "s.mcap", profile=None, plan=lambda r: None, provenance=_prov)
    _same_recording(got, open_recording(p))
    assert "extra_ignored" in {f.kind for f in got.qc.findings}


def test_fused_results_of_the_stream_equal_the_whole_path(raw: Path, tmp_path: Path) -> None:
    from omotion.fusion import fuse

    rec, _ = open_for_run(raw, tmp_path / "s.mcap", profile=None, plan=lambda r: None, provenance=_prov)
    got = fuse(rec, filter=["smoother", "paper"])
    want = fuse(open_recording(raw), filter=["smoother", "paper"])
    for name in want:
        np.testing.assert_array_equal(got[name].quat, want[name].quat)
        np.testing.assert_array_equal(got[name].sigma_deg, want[name].sigma_deg)


def test_a_spilled_recording_is_the_same_and_leaves_memory_between_stages(
    raw: Path, tmp_path: Path, monkeypatch
) -> None:
    """Above ``omotion._spill.SPILL_BYTES`` (here 0) the recording's arrays live in an unlinked
    memory-mapped file: the same values as in memory, nothing named in the spill folder, and
    ``trim()`` (between the run's stages) drops their pages from the process while the values stay.
    """
    from omotion import _spill
    from omotion._memory import trim

    spill_dir = tmp_path / "spill"
    spill_dir.mkdir()
    monkeypatch.setattr(_spill, "SPILL_BYTES", 0)
    monkeypatch.setattr(_spill, "SPILL_DIR", str(spill_dir))
    rec, _ = open_for_run(raw, tmp_path / "s.mcap", profile=None, plan=lambda r: None, provenance=_prov)
    ref = open_recording(raw)
    for name in ("acc", "gyr", "mag"):
        a = getattr(rec, name)
        assert _spill._mapping(a) is not None, f"{name} not spilled"
        assert a.dtype == getattr(ref, name).dtype and np.array_equal(a, getattr(ref, name), equal_nan=True)
    assert list(spill_dir.iterdir()) == []
    resident = resident_kb(rec.acc.__array_interface__["data"][0])
    assert resident > 0
    trim()
    assert resident_kb(rec.acc.__array_interface__["data"][0]) < resident  # the pages left the process
    assert np.array_equal(rec.acc, ref.acc) and np.array_equal(rec.mag, ref.mag, equal_nan=True)


def test_omotion_run_spilled_and_in_memory_write_the_same_files(
    raw: Path, tmp_path: Path, monkeypatch
) -> None:
    """``omotion run`` with every store spilled (the recording, the smoother's prepared inputs,
    passes and per-epoch results: a threshold of 0 bytes) writes the same session.mcap, fused.mcap
    and calibration.json bytes, and the same report but its generation minute, as in memory; the
    spill folder stays empty. The same output folder both times (its path is in the provenance).
    """
    import shutil

    from click.testing import CliRunner

    from omotion import _spill
    from omotion.cli.main import cli

    out, spill_dir = tmp_path / "out", tmp_path / "spill"
    spill_dir.mkdir()
    monkeypatch.setattr(_spill, "SPILL_DIR", str(spill_dir))

    def run() -> dict[str, bytes]:
        shutil.rmtree(out, ignore_errors=True)
        res = CliRunner().invoke(cli, ["run", str(raw), "-o", str(out), "--no-pdf"], catch_exceptions=False)
        assert res.exit_code == 0, res.output
        files = {f: (out / f).read_bytes() for f in ("session.mcap", "fused.mcap", "calibration.json")}
        page = (out / "report.html").read_text(encoding="utf-8").splitlines()
        files["report.html"] = "\n".join(x for x in page if "generated" not in x).encode()
        return files

    want = run()
    stores = []
    real = _spill._Store.__init__

    def watching(self, *a, **k):
        real(self, *a, **k)
        stores.append(self.spilled)

    monkeypatch.setattr(_spill, "SPILL_BYTES", 0)
    monkeypatch.setattr(_spill._Store, "__init__", watching)
    got = run()
    assert len(stores) >= 10 and all(stores)  # the recording (3), the smoother (1 + 3 a pass)
    for name in want:
        assert got[name] == want[name], f"{name} differs with the stores spilled"
    assert list(spill_dir.iterdir()) == []
