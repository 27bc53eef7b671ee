"""The writer's time base of the orientation topics by reference (issue 15 item 1, session 10):
a read-only ``time_ns`` given to ``append`` (``fuse_to_file``'s) is kept itself, a writeable one is
copied (as before); the file is the same bytes either way.
"""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np

from omotion.fusion import api
from omotion.mcap import SessionWriter, write_session
from omotion.simulation import simulate


def _sha(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_a_read_only_time_base_is_kept_by_reference_with_the_same_bytes(tmp_path):
    rec = simulate("knee-flexion", duration_s=20.0, sample_rate_hz=100.0, seed=2, session="TBASE")
    rec = dataclasses.replace(rec, truth=None)
    session = write_session(rec, tmp_path / "session.mcap")
    o = api.run_filter("madgwick", api.prepare_inputs(rec))
    shas = {}
    for label, writeable in (("copy", True), ("shared", False)):
        t = rec.time_ns.copy()
        t.flags.writeable = writeable
        times = dataclasses.replace(rec, time_ns=t, mag=None, truth=None, extra={})
        path = tmp_path / f"{label}.mcap"
        with SessionWriter(path, rec.info, with_mag=False, source_session=session) as w:
            w.append(times, last=True)
            assert len(w._times) == 1
            assert (w._times[0] is t) is (not writeable)  # the caller's array, or its own copy
            assert not np.shares_memory(w._times[0], t) or not writeable
            w.add_orientation(o)
        shas[label] = _sha(path)
    assert shas["copy"] == shas["shared"]


def test_fuse_to_file_gives_its_time_base_read_only_and_leaves_the_recording_writeable(tmp_path, monkeypatch):
    rec = simulate("knee-flexion", duration_s=20.0, sample_rate_hz=100.0, seed=3, session="TBASE2")
    session = write_session(rec, tmp_path / "session.mcap")
    seen = []
    real = SessionWriter.append

    def spy(self, block, **kw):
        seen.append(block.time_ns)
        return real(self, block, **kw)

    monkeypatch.setattr(SessionWriter, "append", spy)
    api.fuse_to_file(rec, tmp_path / "fused.mcap", filters=["madgwick"], source_session=session)
    assert len(seen) == 1 and not seen[0].flags.writeable and np.shares_memory(seen[0], rec.time_ns)
    assert rec.time_ns.flags.writeable  # a read-only view: the caller's array is as it was
