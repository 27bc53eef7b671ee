"""The smoother's output stage in blocks (issue 15 item 1): ``FilterSpec.run_blocks`` joined equals
the whole record bit for bit (the same bytes of every array, the same keys in the same order), for
blocks cut anywhere, with and without a magnetometer, smoothed and forward only; and the σ rule split
into its whole-estimate terms and its per-sample part gives the rule's numbers.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omotion.fusion import api
from omotion.fusion.base import registry
from omotion.simulation import simulate


@pytest.fixture(scope="module")
def rec():
    r = simulate("knee-flexion", duration_s=30.0, sample_rate_hz=100.0, seed=4, session="SBLK")
    mag = r.mag.copy()
    mag[np.arange(len(mag)) % 2 == 1] = np.nan  # a magnetometer at half the rate
    return dataclasses.replace(r, mag=mag)


def _arrays(o):
    out = {"time_ns": o.time_ns, "quat": o.quat, "euler_deg": o.euler_deg}
    for k in ("sigma_deg", "cov_rad2", "gyro_bias_rad_s"):
        out[k] = getattr(o, k)
    out.update({f"flag.{k}": v for k, v in o.flags.items()})
    out.update({f"diag.{k}": v for k, v in o.diagnostics.items()})
    return out


def _assert_same_record(parts, whole, what):
    w = _arrays(whole)
    got = [_arrays(p) for p in parts]
    assert all(list(g) == list(w) for g in got), f"{what}: keys or their order differ"
    for k, want in w.items():
        if want is None:
            assert all(g[k] is None for g in got), f"{what}: {k}"
            continue
        joined = np.concatenate([np.asarray(g[k]) for g in got])
        assert joined.dtype == np.asarray(want).dtype and joined.shape == np.shape(want), f"{what}: {k}"
        assert joined.tobytes() == np.ascontiguousarray(want).tobytes(), f"{what}: {k} differs"
    for p in parts:
        assert p.params == whole.params and p.heading_available == whole.heading_available
        assert p.filter == whole.filter


@pytest.mark.parametrize("name", ["smoother", "ekf"])
@pytest.mark.parametrize("block", [1000, 2999, 1237])
@pytest.mark.parametrize("with_mag", [True, False])
def test_blocks_joined_equal_the_whole_record(rec, name, block, with_mag):
    r = rec if with_mag else dataclasses.replace(rec, mag=None)
    inputs = api.prepare_inputs(r)
    whole = api.run_filter(name, inputs)
    parts = list(api.run_filter_blocks(name, inputs, block=block))
    assert len(parts) == -(-len(r) // block) > 1
    assert [len(p.time_ns) for p in parts[:-1]] == [block] * (len(parts) - 1)
    _assert_same_record(parts, whole, f"{name}, blocks of {block}, mag {with_mag}")
    assert whole.heading_available is with_mag


def test_the_smoother_registers_its_blocks_and_the_output_is_not_held_whole(rec):
    """Each block owns its covariance, σ, quaternion and angles (not views of one (N, ...) array):
    no whole output array is ever allocated (the default σ rule is per sample).
    """
    assert registry()["smoother"].run_blocks is not None and api.runs_in_blocks("smoother")
    inputs = api.prepare_inputs(rec)
    parts = list(api.run_filter_blocks("smoother", inputs, block=1000))
    for p in parts:
        for a in (p.cov_rad2, p.sigma_deg, p.quat, p.euler_deg):
            assert a.base is None or a.base.size == a.size


#: a σ rule with its windowed terms on (not the default): they need the whole quaternion, the
#: output stage then makes it whole first (two sweeps of the finish kernel)
WINDOWED = {"sigma_correction_gain": 0.5, "sigma_residual_gain": 0.2, "sigma_tilt_rate_s": 0.01}


@pytest.mark.parametrize("with_mag", [True, False])
def test_blocks_with_the_windowed_sigma_terms_equal_the_whole_record(rec, with_mag):
    r = rec if with_mag else dataclasses.replace(rec, mag=None)
    inputs = api.prepare_inputs(r)
    whole = api.run_filter("smoother", inputs, WINDOWED)
    parts = list(api.run_filter_blocks("smoother", inputs, WINDOWED, block=1237))
    _assert_same_record(parts, whole, f"windowed terms, mag {with_mag}")
    default = api.run_filter("smoother", inputs)
    assert not np.array_equal(default.sigma_deg, whole.sigma_deg)  # the terms changed the σ


@pytest.mark.parametrize("delay", [0.0, 0.003])
@pytest.mark.parametrize("chunk_epochs", [7, 16384])
def test_spilled_blocks_equal_the_in_memory_whole_record(rec, tmp_path, monkeypatch, delay, chunk_epochs):
    """The passes' per-sample arrays, per-epoch records and per-epoch results spilled to a
    memory-mapped file (a threshold of 0 bytes) and released block by block: the blocks joined equal
    the in-memory whole record bit for bit (with a sample delay: the advance is made per block), and
    nothing is left in the spill folder.
    """
    from omotion import _spill as spill

    inputs = api.prepare_inputs(rec)
    params = {"sample_delay_s": delay}
    whole = api.run_filter("smoother", inputs, params)
    spilled = []
    real_store = spill._Store.__init__

    def watching(self, *a, **k):
        real_store(self, *a, **k)
        spilled.append(self.spilled)

    monkeypatch.setattr(spill, "SPILL_BYTES", 0)
    monkeypatch.setattr(spill, "SPILL_DIR", str(tmp_path))
    monkeypatch.setattr(spill._Store, "__init__", watching)
    from omotion.fusion.smoother import passes

    monkeypatch.setattr(passes, "CHUNK_EPOCHS", chunk_epochs)
    parts = []
    for p in api.run_filter_blocks("smoother", inputs, params, block=1237):
        assert list(tmp_path.iterdir()) == []  # unlinked at creation: never a name in the folder
        parts.append(p)
    assert spilled and all(spilled)
    _assert_same_record(parts, whole, f"spilled, delay {delay}")
    assert list(tmp_path.iterdir()) == []


def test_a_rule_that_is_off_keeps_the_kernels_sigma_in_blocks(rec):
    from omotion.fusion.uncertainty import RULE_OFF

    inputs = api.prepare_inputs(rec)
    whole = api.run_filter("smoother", inputs, RULE_OFF)
    parts = list(api.run_filter_blocks("smoother", inputs, RULE_OFF, block=777))
    _assert_same_record(parts, whole, "rule off")


def test_sigma_rule_terms_and_blocks_give_the_rule(rec):
    """apply_sigma_model (terms of the whole estimate, then the per-sample rule in blocks of its own)
    equals sigma_block over any other cut, bit for bit.
    """
    from omotion.fusion.smoother import SmootherParams, sigma_model
    from omotion.fusion.uncertainty import apply_sigma_model, sigma_block, sigma_terms

    inputs = api.prepare_inputs(rec)
    o = api.run_filter("smoother", inputs)
    sm = sigma_model(SmootherParams())
    assert not sm.identity
    mag = np.asarray(inputs.mag)
    ruled = apply_sigma_model(o, mag, inputs.sample_rate_hz, sm, gyr=inputs.gyr)
    terms = sigma_terms(
        o.quat, o.diagnostics, o.gyro_bias_rad_s, mag, inputs.sample_rate_hz, sm, gyr=inputs.gyr
    )
    n = len(o.quat)
    cuts = [0, 1, 250, 1999, n]
    cov = np.concatenate(
        [
            sigma_block(terms, a, o.cov_rad2[a:b], o.quat[a:b], o.euler_deg[a:b], sm)[0]
            for a, b in zip(cuts[:-1], cuts[1:], strict=True)
        ]
    )
    assert cov.tobytes() == ruled.cov_rad2.tobytes()
    assert not np.array_equal(ruled.cov_rad2, o.cov_rad2)  # the rule changed something


def test_fuse_to_file_keeps_one_time_array_for_every_filter(rec, tmp_path, monkeypatch):
    """The slim records fuse_to_file returns share the recording's times (equal to the file's log
    times) instead of a copy each; the smoother written in blocks of one writer chunk.
    """
    from omotion.mcap import read_fused, write_session

    session = write_session(rec, tmp_path / "session.mcap")
    monkeypatch.setattr(api, "BLOCK_SAMPLES", 1)
    f = api.fuse_to_file(rec, tmp_path / "f.mcap", filters=["smoother", "paper"], source_session=session)
    for o in f.orientations.values():
        assert o.time_ns is rec.time_ns
    back = read_fused(f.path)
    for name, o in f.orientations.items():
        assert np.array_equal(back.orientations[name].time_ns, o.time_ns)
        assert back.orientations[name].quat.tobytes() == o.quat.tobytes()
        assert back.orientations[name].sigma_deg.tobytes() == o.sigma_deg.tobytes()
