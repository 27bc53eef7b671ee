"""Online filters in blocks in the run (issue 15 item 1): ``api.run_filter_blocks`` joined equals the
whole run bit for bit (the paper filter's field reference taken from the whole recording), and
``fuse_to_file`` writing an online filter block by block (``SessionWriter.add_orientation_blocks``)
gives the same fused file, byte for byte, and the same slim records as the whole estimate written at
once. Fixtures from the simulator.
"""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np
import pytest

from omotion.errors import McapFormatError
from omotion.fusion import api
from omotion.fusion.base import registry
from omotion.mcap import SessionWriter, write_session
from omotion.simulation import simulate

ONLINE = sorted(n for n, s in registry().items() if s.run_online is not None)


@pytest.fixture(scope="module")
def rec():
    r = simulate("knee-flexion", duration_s=40.0, sample_rate_hz=100.0, seed=11, session="BLK")
    mag = r.mag.copy()
    mag[np.arange(len(mag)) % 3 != 0] = np.nan  # a slower magnetometer: blocks start on rows without one
    return dataclasses.replace(r, mag=mag)


def _fields(o):
    out = {"time_ns": o.time_ns, "quat": o.quat, "euler_deg": o.euler_deg}
    for k in ("sigma_deg", "cov_rad2", "gyro_bias_rad_s"):
        if getattr(o, k) is not None:
            out[k] = getattr(o, k)
    out.update({f"flag.{k}": v for k, v in o.flags.items()})
    out.update({f"diag.{k}": v for k, v in o.diagnostics.items()})
    return out


@pytest.mark.parametrize("name", ONLINE)
@pytest.mark.parametrize("block", [1, 7, 1000, 3999])
def test_blocks_joined_equal_the_whole_run(rec, name, block):
    if block == 1 and name not in ("paper", "madgwick"):
        pytest.skip("one-sample blocks: the contract suite covers them; here the run path's filters")
    inputs = api.prepare_inputs(rec)
    whole = _fields(api.run_filter(name, inputs))
    parts = list(api.run_filter_blocks(name, inputs, block=block))
    assert len(parts) == -(-len(rec) // block)
    got = {k: np.concatenate([_fields(p)[k] for p in parts]) for k in whole}
    for k, want in whole.items():
        np.testing.assert_array_equal(got[k], want, err_msg=f"{name}: {k}, blocks of {block}")


def test_paper_blocks_take_the_field_reference_of_the_whole_recording(rec):
    """Without it the first block's median field norm would gate the whole run (another result)."""
    inputs = api.prepare_inputs(rec)
    spec = registry()["paper"]
    whole = api.run_filter("paper", inputs)
    first_only = []
    state = None
    for lo in range(0, len(rec), 500):
        o, state = spec.run_online(api._slice_inputs(inputs, lo, lo + 500), api.filter_params("paper"), state)
        first_only.append(o.euler_deg)
    assert state.mag_ref != spec.block_inputs(inputs).mag_field_ut
    assert not np.array_equal(np.concatenate(first_only), whole.euler_deg)  # the case is real


def test_heading_decided_by_the_whole_recording(rec):
    """No magnetometer sample in the first block but later: the filter runs whole (one block)."""
    mag = rec.mag.copy()
    mag[:1500] = np.nan
    inputs = api.prepare_inputs(dataclasses.replace(rec, mag=mag))
    parts = list(api.run_filter_blocks("madgwick", inputs, block=1000))
    assert len(parts) == 1 and parts[0].heading_available
    np.testing.assert_array_equal(parts[0].quat, api.run_filter("madgwick", inputs).quat)


def _sha(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_fuse_to_file_in_blocks_is_byte_identical(rec, tmp_path, monkeypatch):
    session = write_session(rec, tmp_path / "session.mcap")
    filters = ["smoother", "paper", "madgwick"]
    out = {}
    real = api.run_filter_blocks
    for label, block in (("whole", 10**9), ("blocks", 1)):  # 1: one writer chunk per block
        monkeypatch.setattr(api, "BLOCK_SAMPLES", block)
        seen = []

        def counting(*a, seen=seen, **k):
            for o in real(*a, **k):
                seen.append((a[0], len(o.time_ns)))
                yield o

        monkeypatch.setattr(api, "run_filter_blocks", counting)
        f = api.fuse_to_file(rec, tmp_path / f"{label}.mcap", filters=filters, source_session=session)
        out[label] = (f, seen)
    whole, blocks = out["whole"][0], out["blocks"][0]
    assert _sha(whole.path) == _sha(blocks.path)
    n_paper = [m for name, m in out["blocks"][1] if name == "paper"]
    assert len(n_paper) >= 2 and sum(n_paper) == len(rec)  # it did run in blocks (one writer chunk each)
    assert [m for name, m in out["whole"][1] if name == "paper"] == [len(rec)]
    for name in filters:
        a, b = _fields(whole.orientations[name]), _fields(blocks.orientations[name])
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{name}: {k}")
        assert blocks.orientations[name].cov_rad2 is None and not blocks.orientations[name].diagnostics
    # what the report uses: the main filter's flags and σ; the others' σ only with truth (this one has)
    assert whole.orientations["smoother"].flags and whole.orientations["smoother"].sigma_deg is not None
    assert rec.truth is not None
    for f in (whole, blocks):
        assert not f.orientations["paper"].flags and not f.orientations["madgwick"].flags
        assert f.orientations["paper"].sigma_deg is not None
    no_truth = dataclasses.replace(rec, truth=None)
    nt = tmp_path / "nt.mcap"
    f = api.fuse_to_file(no_truth, nt, filters=["madgwick", "paper"], source_session=session)
    assert f.orientations["madgwick"].flags and f.orientations["paper"].sigma_deg is None
    np.testing.assert_array_equal(f.orientations["paper"].quat, whole.orientations["paper"].quat)


def test_add_orientation_blocks_refuses_blocks_off_the_chunks(rec, tmp_path):
    session = write_session(rec, tmp_path / "session.mcap")
    o = api.run_filter("madgwick", api.prepare_inputs(rec))
    times = dataclasses.replace(rec, mag=None, truth=None, extra={})

    def part(lo, hi):
        return dataclasses.replace(
            o,
            time_ns=o.time_ns[lo:hi],
            quat=o.quat[lo:hi],
            euler_deg=o.euler_deg[lo:hi],
            sigma_deg=None if o.sigma_deg is None else o.sigma_deg[lo:hi],
            flags={k: v[lo:hi] for k, v in o.flags.items()},
            diagnostics={k: v[lo:hi] for k, v in o.diagnostics.items()},
        )

    with SessionWriter(tmp_path / "f.mcap", rec.info, with_mag=False, source_session=session) as w:
        w.append(times, last=True)
        b = w.orientation_block
        with pytest.raises(McapFormatError, match="not cut on chunk boundaries"):
            w.add_orientation_blocks([part(0, b + 1), part(b + 1, len(o.time_ns))], state=False)
        w.abort()
    with SessionWriter(tmp_path / "g.mcap", rec.info, with_mag=False, source_session=session) as w:
        w.append(times, last=True)
        with pytest.raises(McapFormatError, match="do not cover the samples"):
            w.add_orientation_blocks([part(0, w.orientation_block)], state=False)
        w.abort()
    with SessionWriter(tmp_path / "h.mcap", rec.info, with_mag=False, source_session=session) as w:
        w.append(times, last=True)
        b = w.orientation_block
        other = dataclasses.replace(part(b, len(o.time_ns)), heading_available=not o.heading_available)
        with pytest.raises(McapFormatError, match="differs from the first in its metadata"):
            w.add_orientation_blocks([part(0, b), other], state=False)
        w.abort()
