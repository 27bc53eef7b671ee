"""Clipping below the profile's range (``omotion.ingest.clipping``): found on a clipped export, the
same over any blocks, and never on unclipped simulated motions, quantised or not.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omotion.ingest import RawVariant, raw_stream, read_raw, write_raw
from omotion.ingest.clipping import MIN_PLATEAUS, Plateaus
from omotion.ingest.raw_session import ingest_raw
from omotion.simulation import simulate

LIMIT_DPS = 90.0


def _clipped(motion: str, limit_dps: float, seed: int = 0):
    rec = simulate(motion, seed=seed)
    lim = np.deg2rad(limit_dps)
    return rec, dataclasses.replace(rec, gyr=np.clip(np.asarray(rec.gyr, float), -lim, lim))


def _saturation(rec):
    return rec.qc.by_kind("saturation")


def test_a_knee_swing_clipped_at_90_dps_is_reported(tmp_path):
    raw, rec = _clipped("knee-flexion", LIMIT_DPS)
    assert np.abs(np.rad2deg(raw.gyr[:, 0])).max() > 110  # the true swing goes beyond the clip
    got = read_raw(write_raw(rec, tmp_path / "S.txt"))
    (f,) = _saturation(got)
    x = np.rad2deg(np.asarray(got.gyr[:, 0]))
    at = np.flatnonzero(np.abs(np.abs(x) - LIMIT_DPS) < 1e-9)
    assert f.severity == "warning" and f.message.startswith("gyr clipped: flat at its extreme below")
    assert "gyr_x at +90 °/s" in f.message and "gyr_x at -90 °/s" in f.message and "±2000 °/s" in f.message
    assert f.count == len(at) and f.sample_range == (int(at[0]), int(at[-1]) + 1)
    assert len(got) == len(rec)  # kept as they are
    # unclipped, the same session has none
    assert not _saturation(read_raw(write_raw(raw, tmp_path / "R.txt")))


@pytest.mark.parametrize("block_bytes", [600, 5_000, 10**9])
def test_the_same_finding_over_any_read_blocks(tmp_path, monkeypatch, block_bytes):
    _, rec = _clipped("knee-flexion", LIMIT_DPS)
    p = write_raw(rec, tmp_path / "S.txt")
    whole = _saturation(read_raw(p))
    monkeypatch.setattr(raw_stream, "BLOCK_BYTES", block_bytes)  # ~7 rows a block at 600 bytes
    assert _saturation(read_raw(p)) == whole
    sess = ingest_raw(p, tmp_path / "s.mcap")  # the streamed ingest into a session MCAP
    assert sess.qc.by_kind("saturation") == whole


@pytest.mark.parametrize("block", [1, 7, 1000, None])
def test_plateaus_over_any_blocks(block):
    rng = np.random.default_rng(4)
    x = np.round(rng.normal(0, 1, 20_000), 3)
    top = 2.5
    x = np.minimum(x, top)  # clipped: runs at 2.5, some across the blocks' edges
    x[[100, 101, 102, 7000, 7001, 13998, 13999, 14000]] = top  # runs of 3, 2, 3 (one over 14000)
    want_count = int(np.count_nonzero(x == top))
    d = np.diff(np.concatenate(([0], (x == top).astype(np.int8), [0])))
    want_plateaus = int(np.count_nonzero((np.flatnonzero(d == -1) - np.flatnonzero(d == 1)) >= 2))
    assert want_plateaus >= MIN_PLATEAUS
    p = Plateaus(max_lines=5)
    n = len(x)
    b = n if block is None else block
    a = np.column_stack([x, -x, np.zeros(n)]) * np.deg2rad(40.0)  # gyr_x up, gyr_y down: both clipped
    for lo in range(0, n, b):
        hi = min(n, lo + b)
        p.feed("gyr", a[lo:hi], np.arange(lo, hi) + 10, lo)
    c = p.clipped("gyr", np.deg2rad(2000.0))
    assert c is not None
    names = [ax[0] for ax in c.axes]
    assert names == ["gyr_x", "gyr_y"]
    for ax in c.axes:
        assert (ax[2], ax[3]) == (want_count, want_plateaus)
    at = np.flatnonzero(x == top)
    assert (c.first, c.last) == (int(at[0]), int(at[-1])) and c.lines == tuple(int(v) + 10 for v in at[:5])
    # the same extreme at the profile's limit is the saturation check's, not this one's
    assert p.clipped("gyr", top * np.deg2rad(40.0)) is None


MOTIONS = ["static", "rest", "paper-protocol", "slow-rotation", "fast-rotation", "figure8", "knee-flexion",
           "arm-raise", "jog"]  # fmt: skip


@pytest.mark.parametrize("motion", MOTIONS)
@pytest.mark.parametrize("lsb", [False, True], ids=["decimal", "lsb"])
def test_no_clipping_found_on_unclipped_motions(tmp_path, motion, lsb):
    """Every simulated motion, as decimals and quantised to the O-Motion's 16-bit steps (2048 LSB/g,
    16.4 LSB/(°/s): a still sensor's noise repeats its extremes, a swing's peak can repeat once).
    """
    rec = simulate(motion, seed=1)
    v = RawVariant(acc_unit="lsb", gyr_unit="lsb") if lsb else RawVariant()
    got = read_raw(write_raw(rec, tmp_path / "S.txt", v))
    assert not _saturation(got), _saturation(got)
