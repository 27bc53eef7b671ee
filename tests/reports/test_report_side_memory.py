"""The report side in bounded memory (issue 15 item 1, session 9): each function that now reads its
records block by block, from a spilled store, or per repetition equals the whole-array code it
replaced (kept here verbatim as the slow reference), bit for bit: blocks of 1, 7, 1000 and the
whole, NaN rows, float32 and float64 records; and the fused file's report data made from spilled
records is the same bytes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math

import numpy as np
import pytest

from omotion import _spill
from omotion.conventions import EULER_SINGULAR_PITCH_DEG, NS_PER_S
from omotion.fusion import api
from omotion.mcap import write_session
from omotion.records import Orientation, periods_ns
from omotion.reports import figures as F
from omotion.reports import motion, reduced
from omotion.reports.analysis import gyro_rate_of
from omotion.reports.analysis_types import AXES, AxisRange, _row, _t_s, _unwrap_deg
from omotion.simulation import simulate
from smaps_helpers import resident_kb

BLOCKS = [1, 7, 1000, None]  # None: one block of the whole


def _bits(a, b) -> bool:
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype.kind == "f":
        return bool(np.array_equal(a.view(np.uint8), b.view(np.uint8)))
    return bool(np.array_equal(a, b))


def _whole(block, n):
    return max(1, n) if block is None else block


@pytest.fixture
def spill_all(tmp_path, monkeypatch):
    """Every store spilled (0-byte threshold) into a folder of the test's."""
    monkeypatch.setattr(_spill, "SPILL_BYTES", 0)
    monkeypatch.setattr(_spill, "SPILL_DIR", str(tmp_path))
    return tmp_path


# --------------------------------------------------------------------------------------------------
# The replaced whole-array code (c2ec9ad), verbatim but for names
# --------------------------------------------------------------------------------------------------


def _old_local_maxima(x):
    n = len(x)
    if n < 3:
        return np.zeros(0, dtype=np.intp)
    start = np.flatnonzero(np.concatenate(([True], x[1:] != x[:-1])))  # runs of equal values
    end = np.concatenate((start[1:], [n])) - 1
    v = x[start]
    peak = np.zeros(len(start), dtype=bool)
    peak[1:-1] = (v[1:-1] > v[:-2]) & (v[1:-1] > v[2:])
    return ((start[peak] + end[peak]) // 2).astype(np.intp)


def _old_envelope(t, *ys, max_buckets):
    t = np.asarray(t, dtype=float)
    n = len(t)
    if n <= 2 * max_buckets:
        return (t, *[np.asarray(y, dtype=float) for y in ys])
    bounds = np.linspace(t[0], t[-1], max_buckets + 1)  # (figures._bucket_edges, c2ec9ad)
    edges = np.append(np.searchsorted(t, bounds[:-1], side="left"), len(t))
    starts = np.unique(edges[:-1])
    ends = np.append(starts[1:], n)
    sizes = ends - starts
    t_out = np.column_stack([t[starts], t[ends - 1]]).ravel()
    pos = np.arange(n)
    widest = int(sizes.max())
    table = None
    if widest <= 2 * max(1, int(np.median(sizes))):
        table = np.minimum(starts[:, None] + np.arange(widest), (ends - 1)[:, None])
    outs = []
    for y in ys:
        y = np.asarray(y, dtype=float)
        if table is not None and np.isfinite(y).all():
            m = y[table]
            jmin, jmax = m.argmin(axis=1), m.argmax(axis=1)
            rows = np.arange(len(starts))
            lo, hi = m[rows, jmin], m[rows, jmax]
            first_is_min = jmin <= jmax
            outs.append(
                np.column_stack([np.where(first_is_min, lo, hi), np.where(first_is_min, hi, lo)]).ravel()
            )
            continue
        y = np.ascontiguousarray(y)
        lo = np.fmin.reduceat(y, starts)
        hi = np.fmax.reduceat(y, starts)
        if np.isinf(lo).any() or np.isinf(hi).any():
            y = np.where(np.isfinite(y), y, np.nan)
            lo = np.fmin.reduceat(y, starts)
            hi = np.fmax.reduceat(y, starts)
        imin = np.minimum.reduceat(np.where(y == np.repeat(lo, sizes), pos, n), starts)
        imax = np.minimum.reduceat(np.where(y == np.repeat(hi, sizes), pos, n), starts)
        first_is_min = imin <= imax
        a = np.where(first_is_min, lo, hi)
        b = np.where(first_is_min, hi, lo)
        outs.append(np.column_stack([a, b]).ravel())
    return (t_out, *outs)


def _old_range_of_motion(orientation, *, mask=None):
    e = np.asarray(orientation.euler_deg)
    t = _t_s(orientation.time_ns)
    use = np.ones(len(e), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    singular = np.abs(np.asarray(e[:, 1], dtype=float)) > EULER_SINGULAR_PITCH_DEG
    out = []
    for i, axis in enumerate(AXES):
        if axis == "yaw" and not orientation.heading_available:
            continue
        a = np.array(e[:, i], dtype=float)
        if axis != "pitch":
            a[singular] = np.nan
        a[~use] = np.nan
        u = _unwrap_deg(a)
        if not np.isfinite(u).any():
            continue
        imin, imax = int(np.nanargmin(u)), int(np.nanargmax(u))
        out.append(
            AxisRange(
                axis, float(u[imin]), float(u[imax]), float(u[imax] - u[imin]), float(t[imin]), float(t[imax])
            )
        )
    return tuple(out)


def _old_axis_angle_deg(orientation, axis):
    i = AXES.index(axis)
    e = np.asarray(orientation.euler_deg)
    a = np.array(e[:, i], dtype=float)
    if axis != "pitch":
        a[np.abs(np.asarray(e[:, 1], dtype=float)) > EULER_SINGULAR_PITCH_DEG] = np.nan
    return _unwrap_deg(a)


def _old_gyro_rate_dps(recording, calibration=None):
    g = np.asarray(recording.gyr, dtype=float)
    if calibration is not None:
        g = g - np.asarray(calibration.gyro_bias_rad_s, dtype=float).reshape(1, 3)
    return np.rad2deg(np.linalg.norm(g, axis=1))


def _old_row(err):
    e = np.abs(np.asarray(err, dtype=float))
    finite = np.isfinite(e)
    if not finite.all():
        e = e[finite]
    if not e.size:
        return ("nan",)
    mean_abs, largest = float(np.mean(e)), float(np.max(e))
    np.square(e, out=e)
    return (float(np.sqrt(np.mean(e))), mean_abs, largest)


# --------------------------------------------------------------------------------------------------
# Data
# --------------------------------------------------------------------------------------------------


def _signals(rng):
    """Angles of every kind the code meets: noisy, quantised (plateaus), a smooth movement, NaN
    rows, ±inf, constant, short.
    """
    n = 5000
    t = np.arange(n) / 100.0
    smooth = 40 * np.sin(2 * np.pi * t / 4.0) + rng.normal(0, 0.3, n)
    quant = np.round(smooth / 2.0) * 2.0
    nan = smooth.copy()
    nan[rng.random(n) < 0.05] = np.nan
    nan[100:400] = np.nan
    inf = smooth.copy()
    inf[[7, 2000, 4999]] = [np.inf, -np.inf, np.inf]
    return {
        "smooth": smooth,
        "quantised": quant,
        "nan": nan,
        "inf": inf,
        "constant": np.full(n, 3.0),
        "short": smooth[:5],
        "two": smooth[:2],
        "empty": smooth[:0],
    }


@pytest.fixture(scope="module")
def rec():
    return simulate("knee-flexion", duration_s=60.0, sample_rate_hz=100.0, seed=5, session="MEM")


def _estimate(rec, f32: bool, nan_rows: bool, singular: bool, heading: bool = True):
    o = api.run_filter("madgwick", api.prepare_inputs(rec))
    e = o.euler_deg.copy()
    if singular:
        e[1000:1100, 1] = 89.5  # pitch past the singularity
    if nan_rows:
        e[[0, 5, 2000, 2001, len(e) - 1]] = np.nan
    if f32:
        e = e.astype(np.float32)
    return dataclasses.replace(o, euler_deg=e, heading_available=heading)


# --------------------------------------------------------------------------------------------------
# Tests
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("block", BLOCKS)
def test_local_maxima_in_blocks_are_the_whole_array_ones(block):
    rng = np.random.default_rng(1)
    cases = list(_signals(rng).values())
    for _ in range(300):  # short random ones: plateaus at the ends and across blocks
        n = int(rng.integers(0, 40))
        cases.append(rng.integers(0, 3, size=n).astype(float))
    for x in cases:
        want = _old_local_maxima(x)
        got = motion._local_maxima(x, _whole(block, len(x)))
        assert _bits(got, want), (block, x)


@pytest.mark.parametrize("step", [1, 7, 1000])
def test_envelope_by_column_steps_is_the_whole_table(step):
    rng = np.random.default_rng(2)
    sig = _signals(rng)
    n = len(sig["smooth"])
    regular = np.arange(n) / 100.0
    gapped = regular.copy()
    gapped[3000:] += 7.0  # a gap: empty columns dropped
    irregular = np.cumsum(rng.exponential(0.01, n))  # columns of unequal size: the reduceat path
    for t in (regular, gapped, irregular):
        for cols in (739, 498, 30, 1, 5000):
            c = F.envelope_columns(t, cols)
            for name, y in sig.items():
                if len(y) != n:
                    continue
                for yy in (y, y.astype(np.float32)):
                    want = _old_envelope(t, yy, max_buckets=cols)
                    assert _bits(c.t_out, want[0])
                    assert _bits(F.envelope_of(c, yy, step), want[1]), (name, cols, step)
                    assert all(
                        _bits(a, b) for a, b in zip(F.envelope(t, yy, max_buckets=cols), want, strict=True)
                    )
            mask = sig["smooth"] > 30
            assert all(
                _bits(a, b)
                for a, b in zip(F.mask_envelope_of(c, mask), F._mask_envelope(t, mask, cols), strict=True)
            )


@pytest.mark.parametrize("f32", [False, True], ids=["float64", "float32"])
@pytest.mark.parametrize("nan_rows", [False, True], ids=["finite", "nan-rows"])
def test_range_of_motion_and_the_axis_angle_read_by_blocks_are_the_whole_array_ones(
    rec, f32, nan_rows, spill_all
):
    o = _estimate(rec, f32, nan_rows, singular=True)
    no_heading = dataclasses.replace(o, heading_available=False)
    mask = np.ones(len(o), dtype=bool)
    mask[3000:3500] = False
    # the record in a spilled store, as the run's gathered records are
    store = _spill._Store({"e": (o.euler_deg.shape, o.euler_deg.dtype)})
    store.arrays["e"][:] = o.euler_deg
    spilled = dataclasses.replace(o, euler_deg=store.arrays["e"])
    assert store.spilled
    for given in (o, no_heading, spilled):
        assert motion.range_of_motion(given) == _old_range_of_motion(given)
        assert motion.range_of_motion(given, mask=mask) == _old_range_of_motion(given, mask=mask)
        for axis in AXES:
            assert _bits(motion.axis_angle_deg(given, axis), _old_axis_angle_deg(given, axis)), axis
    assert (store.arrays["e"] == o.euler_deg).sum() == np.isfinite(o.euler_deg).sum()  # not modified


def test_unwrap_given_away_and_error_rows_in_place_are_the_copies():
    rng = np.random.default_rng(3)
    for name, y in _signals(rng).items():
        want = _unwrap_deg(y)
        assert _bits(_unwrap_deg(y.copy(), own=True), want), name
        y32 = y.astype(np.float32)  # a conversion: a copy, the given array untouched
        assert _bits(_unwrap_deg(y32, own=True), _unwrap_deg(y32.astype(float)))
        assert _bits(y32, y.astype(np.float32))
        row = _row("x", y)
        got = _row("x", y.copy(), own=True)
        assert got == row
        ref = _old_row(y)
        if ref != ("nan",):
            assert (row.rmse_deg, row.mean_abs_deg, row.max_deg) == ref
        else:
            assert math.isnan(row.rmse_deg)


@pytest.mark.parametrize("block", [1, 7, 1000, 1 << 16])
def test_times_and_periods_in_blocks_are_the_whole_arrays(block):
    rng = np.random.default_rng(4)
    t = 1_700_000_000_000_000_000 + np.cumsum(rng.integers(9_000_000, 11_000_000, 5001)).astype(np.int64)
    for tn in (t, t[:1], t[:2], t[:0]):
        sec = F._Seconds(None, tn)  # the seconds made per block where needed
        assert _bits(sec.whole(), _t_s(tn))
        if len(tn):
            parts = [sec.part(lo, min(len(tn), lo + block)) for lo in range(0, len(tn), block)]
            assert _bits(np.concatenate(parts), _t_s(tn))
        if len(tn) > 1:
            part, m = periods_ns(tn), len(tn) - 1
            got = np.concatenate([part(lo, min(m, lo + block)) for lo in range(0, m, block)])
            assert _bits(got, np.diff(tn).astype(float))
            assert motion._Times(None, tn).median_period(block) == float(np.median(np.diff(_t_s(tn))))
        for i in range(len(tn)):
            if i % 997 == 0:
                assert motion._t_at(tn, i) == float(_t_s(tn)[i])


@pytest.mark.parametrize("calibrated", [False, True])
def test_the_rate_per_repetition_is_the_whole_rate_and_the_repetitions_the_same(rec, calibrated):
    """``gyro_rate_of``'s rows are the rows of the whole rate (slices of 1, 7, 1000 rows and the
    whole); ``find_repetitions`` with the times from ``time_ns`` and the rate per repetition gives
    the repetitions of the times and whole rate given.
    """
    cal = None
    if calibrated:
        from types import SimpleNamespace

        cal = SimpleNamespace(gyro_bias_rad_s=np.array([0.01, -0.02, 0.003]))
    whole = _old_gyro_rate_dps(rec, cal)
    rate = gyro_rate_of(rec, cal)
    n = len(rec)
    for size in (1, 7, 1000, n):
        for lo in range(0, n, max(size, n // 13)):
            hi = min(n, lo + size)
            assert _bits(rate(lo, hi), whole[lo:hi]), (size, lo)
    o = api.run_filter("paper", api.prepare_inputs(rec))
    for axis in AXES:
        a = _old_axis_angle_deg(o, axis)
        want = motion.find_repetitions(rec.t_s, a, axis=axis, rate_dps=whole)
        got = motion.find_repetitions(None, a, axis=axis, time_ns=rec.time_ns, rate_of=rate)
        assert got == want, axis
        assert motion.find_repetitions(rec.t_s, a, axis=axis, rate_dps=whole) == want
    assert want.count > 0 or axis != "pitch"


def test_band_edges_cloud_and_field_by_blocks_are_the_whole_arrays(rec, spill_all):
    rng = np.random.default_rng(6)
    n = len(rec)
    e = rng.normal(0, 30, (n, 3)).astype(np.float32)
    s = np.abs(rng.normal(0, 2, (n, 3))).astype(np.float32)
    s[10:20, 1] = np.nan
    for i in range(3):
        ee, ss = np.asarray(e[:, i], dtype=float), np.asarray(s[:, i], dtype=float)
        for block in BLOCKS:  # the edge made per block (as envelope_of reads it) is the whole one's
            b = _whole(block, n)
            for sign, want in ((-1, ee - 2 * ss), (1, ee + 2 * ss)):
                part = reduced._edge(e, s, i, sign)
                assert _bits(np.concatenate([part(lo, min(n, lo + b)) for lo in range(0, n, b)]), want)
    mag = np.array(rec.mag, dtype=float)
    mag[rng.random(n) < 0.3] = np.nan
    store = _spill._Store({"m": (mag.shape, mag.dtype)})
    store.arrays["m"][:] = mag
    for m in (mag, store.arrays["m"], mag.astype(np.float32)):
        want = np.asarray(m, float)[F.cloud_indices(m)]
        assert _bits(reduced.reduce_cloud(m), want)
    none = dataclasses.replace(rec, mag=np.full((n, 3), np.nan))
    one = np.full((n, 3), np.nan)
    one[n - 1] = 1.0
    assert reduced.drawn_field(none) is None
    assert reduced.drawn_field(dataclasses.replace(rec, mag=one)) is not None


def test_column_and_blocks_release_a_spilled_array_and_keep_its_values(spill_all):
    a = _spill._Store({"a": ((300_000, 3), np.dtype(np.float32))}).arrays["a"]
    a[:] = np.arange(900_000, dtype=np.float32).reshape(-1, 3)
    mm = _spill._mapping(a)
    resident = lambda: resident_kb(np.frombuffer(mm, np.uint8).__array_interface__["data"][0])  # noqa: E731
    _spill.release_rows(a)
    for i in range(3):
        assert _bits(_spill.column(a, i, block=4096), np.array(a[:, i], dtype=float))
    _spill.release_rows(a)
    base = resident()
    _ = _spill.column(a, 1)
    assert resident() <= base + 2 * 4096 * 12 // 1024 + 8  # one block's pages, not every page
    seen = 0
    for lo, hi in _spill.blocks(a, None, block=50_000):
        seen += int(a[lo:hi, 0].size)
    assert seen == 300_000 and resident() <= base + 8
    assert float(a[-1, 2]) == 899_999.0


def test_the_spilled_gather_is_the_in_memory_one_and_leaves_no_page(rec, spill_all):
    """``_Gather(spill=True)`` (every part in a spilled store): the same record, bit for bit, as in
    memory, widening included; its parts live in mappings of ``_spill`` and are released as filled.
    """
    n = 1000
    o = api.run_filter("paper", api.prepare_inputs(rec))
    e = o.euler_deg[:n].copy()
    e[:400] = e[:400].astype(np.float32)  # float32 values in the first blocks only: widened later
    o = dataclasses.replace(o, time_ns=o.time_ns[:n], quat=o.quat[:n].astype(np.float32).astype(np.float64),
                            euler_deg=e, sigma_deg=o.sigma_deg[:n] if o.sigma_deg is not None else None,
                            cov_rad2=None, gyro_bias_rad_s=None,
                            flags={k: v[:n] for k, v in o.flags.items()}, diagnostics={})  # fmt: skip
    got = {}
    for spill in (False, True):
        g = api._Gather(n, True, True, time_ns=o.time_ns, float32=True, spill=spill)
        for b in api._block_views(o, 200):
            g.add(b)
        got[spill] = g.result()
    mem, sp = got[False], got[True]
    for k in ("quat", "euler_deg", "sigma_deg"):
        assert _bits(getattr(sp, k), getattr(mem, k)), k
        if getattr(sp, k) is not None:
            assert _spill._mapping(getattr(sp, k)) is not None, k
    assert sp.euler_deg.dtype == np.float64 and sp.quat.dtype == np.float32
    assert sp.flags.keys() == mem.flags.keys() and all(_bits(sp.flags[k], mem.flags[k]) for k in mem.flags)
    assert sp.time_ns is o.time_ns
    assert not list(spill_all.iterdir())  # nameless files


FILTERS = ["smoother", "paper", "madgwick"]


@pytest.mark.parametrize("truth", [True, False], ids=["truth", "no-truth"])
def test_the_report_data_from_spilled_records_is_the_same_file(rec, tmp_path, monkeypatch, truth):
    """``fuse_to_file(keep_estimates=False)`` with every gathered record spilled (a 0-byte threshold)
    writes the bytes of the file whose records were kept in memory (the default path).
    """
    r = rec if truth else dataclasses.replace(rec, truth=None)
    session = write_session(r, tmp_path / "session.mcap")
    kept = api.fuse_to_file(r, tmp_path / "kept.mcap", filters=FILTERS, source_session=session)
    monkeypatch.setattr(_spill, "SPILL_BYTES", 0)
    monkeypatch.setattr(_spill, "SPILL_DIR", str(tmp_path / "spill"))
    (tmp_path / "spill").mkdir()
    none = api.fuse_to_file(
        r, tmp_path / "none.mcap", filters=FILTERS, source_session=session, keep_estimates=False
    )
    sha = [hashlib.sha256(p.read_bytes()).hexdigest() for p in (kept.path, none.path)]
    assert sha[0] == sha[1]
    assert not list((tmp_path / "spill").iterdir())


def test_times_of_find_repetitions_must_match_the_angle():
    with pytest.raises(Exception, match="time and angle must be 1-D arrays of one length"):
        motion.find_repetitions(None, np.zeros(10), time_ns=np.arange(9, dtype=np.int64) * NS_PER_S)
    o = Orientation(filter="x", time_ns=np.arange(3), quat=np.zeros((3, 4)), euler_deg=np.zeros((3, 3)))
    assert motion.range_of_motion(o)[0].range_deg == 0.0


# --------------------------------------------------------------------------------------------------
# Session 10: the envelopes read their series a step at a time, the columns made from time_ns
# --------------------------------------------------------------------------------------------------


def _old_envelope_of(cols, y, step=64):
    """``figures.envelope_of`` of c2ec9ad..07b48e9 (the whole series converted at once; the
    path chosen on the whole series), verbatim but for names.
    """
    if cols.starts is None:
        return np.asarray(y, dtype=float)
    y = np.asarray(y, dtype=float)
    starts, ends, sizes, n = cols.starts, cols.ends, cols.sizes, cols.n
    k = len(starts)
    step = max(1, int(step))
    out = np.empty((k, 2))
    if cols.regular and np.isfinite(y).all():
        span = np.arange(cols.widest)
        for c0 in range(0, k, step):
            c1 = min(k, c0 + step)
            table = np.minimum(starts[c0:c1, None] + span, (ends[c0:c1] - 1)[:, None])
            m = y[table]
            jmin, jmax = m.argmin(axis=1), m.argmax(axis=1)
            rows = np.arange(c1 - c0)
            lo, hi = m[rows, jmin], m[rows, jmax]
            first_is_min = jmin <= jmax
            out[c0:c1, 0] = np.where(first_is_min, lo, hi)
            out[c0:c1, 1] = np.where(first_is_min, hi, lo)
        return out.ravel()
    for c0 in range(0, k, step):
        c1 = min(k, c0 + step)
        a, b = int(starts[c0]), int(ends[c1 - 1])
        part = np.ascontiguousarray(y[a:b])
        at = starts[c0:c1] - a
        lo = np.fmin.reduceat(part, at)
        hi = np.fmax.reduceat(part, at)
        if np.isinf(lo).any() or np.isinf(hi).any():
            part = np.where(np.isfinite(part), part, np.nan)
            lo = np.fmin.reduceat(part, at)
            hi = np.fmax.reduceat(part, at)
        pos = np.arange(a, b)
        imin = np.minimum.reduceat(np.where(part == np.repeat(lo, sizes[c0:c1]), pos, n), at)
        imax = np.minimum.reduceat(np.where(part == np.repeat(hi, sizes[c0:c1]), pos, n), at)
        first_is_min = imin <= imax
        out[c0:c1, 0] = np.where(first_is_min, lo, hi)
        out[c0:c1, 1] = np.where(first_is_min, hi, lo)
    return out.ravel()


def _time_bases(rng, n):
    regular = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 10_000_000
    gapped = regular.copy()
    gapped[n // 2 :] += 7 * NS_PER_S  # a gap: empty columns dropped
    irregular = regular[0] + np.cumsum(rng.integers(1, 30_000_000, n)).astype(np.int64)  # reduceat path
    return {"regular": regular, "gapped": gapped, "irregular": irregular}


def _records(rng, n):
    """(N, 3) records of every kind: finite, ±0.0 and ties, NaN and ±inf in one stretch only (the
    other steps finite: the path is the whole series'), a constant; float64 and float32.
    """
    e = np.column_stack(
        [40 * np.sin(np.arange(n) / 300.0), rng.normal(0, 20, n), np.round(rng.normal(0, 1, n))]
    )
    e[::5, 2] = -0.0  # zeros of both signs, ties
    bad = e.copy()
    bad[n // 3 : n // 3 + 50, 0] = np.nan
    bad[n // 3 + 60, 1] = np.inf
    bad[n - 1, 2] = -np.inf
    const = np.full((n, 3), 2.5)
    return {
        "finite": e,
        "bad": bad,
        "constant": const,
        "finite32": e.astype(np.float32),
        "bad32": bad.astype(np.float32),
    }


@pytest.mark.parametrize("step", [1, 7, 1000, None])
def test_envelope_read_a_step_at_a_time_is_the_whole_series_one(step, spill_all):
    """``envelope_of`` given a column of an (N, 3) record (float32 or float64, in memory or in a
    spilled store), a bool mask, or an edge made per step: the output of the replaced whole-series
    function, bit for bit, at steps of 1, 7, 1000 columns and the whole; the columns made from
    ``time_ns`` are the columns of the times.
    """
    rng = np.random.default_rng(11)
    n = 6000
    for tname, tn in _time_bases(rng, n).items():
        t = _t_s(tn)
        for ncols in (739, 498, 30, 1, 5000):
            c = F.envelope_columns(t, ncols)
            assert _bits(F.envelope_columns(None, ncols, time_ns=tn).t_out, c.t_out)
            s = _whole(step, len(c.starts) if c.starts is not None else 1)
            for rname, r in _records(rng, n).items():
                store = _spill._Store({"r": (r.shape, r.dtype)})
                store.arrays["r"][:] = r
                assert store.spilled
                for given in (r, store.arrays["r"]):
                    for i in range(3):
                        want = _old_envelope_of(c, np.asarray(r[:, i], dtype=float), s)
                        assert _bits(F.envelope_of(c, given[:, i], s), want), (tname, ncols, rname, i)
                        assert _bits(want, _old_envelope(t, r[:, i], max_buckets=ncols)[1])
                sig = np.abs(r[:, ::-1]).astype(r.dtype)
                for sign in (-1, 1):
                    edge = np.asarray(r[:, 0], float) + sign * (np.asarray(sig[:, 0], float) * 2)
                    got = F.envelope_of(c, reduced._edge(r, sig, 0, sign), s)
                    assert _bits(got, _old_envelope_of(c, edge, s)), (tname, ncols, rname, sign)
            mask = rng.random(n) < 0.01
            old_m = _old_envelope_of(c, mask.astype(float), s)
            assert _bits(F.envelope_of(c, mask, s), old_m)
            assert _bits(F.mask_envelope_of(c, mask)[1], F._mask_envelope(t, mask, ncols)[1])


@pytest.mark.parametrize("block", BLOCKS)
def test_the_columns_and_peak_samples_from_time_ns_are_those_of_the_times(block):
    """``Columns(None, time_ns=)`` counts the columns' bounds block by block: the columns of the
    (N,) times (starts, ends, output times, path), also short, one-sample and empty time bases; the
    repetitions' peak samples found the same way are the whole times' (``peak_angles``).
    """
    from omotion.reports.analysis_types import Repetition, RepetitionResult

    rng = np.random.default_rng(12)
    for tname, tn in _time_bases(rng, 5003).items():
        for cut in (tn, tn[:700], tn[:1], tn[:0]):
            t = _t_s(cut)
            for ncols in (739, 498, 1, 40):
                want = F.Columns(t, ncols)
                got = F.Columns(None, ncols, time_ns=cut, block=_whole(block, len(cut)))
                assert _bits(got.t_out, want.t_out), (tname, len(cut), ncols)
                assert (got.n, got.regular) == (want.n, want.regular)
                for k in ("starts", "ends", "sizes"):
                    assert _bits(getattr(got, k), getattr(want, k)), k
        t = _t_s(tn)
        angle = rng.normal(0, 10, len(tn))
        peaks = [float(t[0]), float(t[17]) + 1e-4, float(t[2500]), float(t[-1]), float(t[-1]) + 5.0]
        reps = RepetitionResult(
            "pitch",
            1,
            5.0,
            tuple(Repetition(k + 1, p - 0.1, p, p + 0.1, 10.0, 1.0) for k, p in enumerate(peaks)),
            "angle",
        )
        assert _bits(F.peak_angles(None, angle, reps, time_ns=tn), F.peak_angles(t, angle, reps))
    with pytest.raises(Exception, match="no time base given"):
        F.Columns(None, 10)


def test_an_envelope_of_a_spilled_column_holds_one_step_of_its_pages(spill_all):
    n = 400_000
    a = _spill._Store({"a": ((n, 3), np.dtype(np.float32))}).arrays["a"]
    a[:] = np.random.default_rng(13).normal(0, 1, (n, 3)).astype(np.float32)
    mm = _spill._mapping(a)
    resident = lambda: resident_kb(np.frombuffer(mm, np.uint8).__array_interface__["data"][0])  # noqa: E731
    c = F.envelope_columns(np.arange(n) / 100.0, 739)
    want = _old_envelope_of(c, np.asarray(a[:, 1], dtype=float))
    _spill.release_rows(a)
    base = resident()
    assert _bits(F.envelope_of(c, a[:, 1]), want)
    # one step's rows (64 columns of ~541 samples, 12 B each) and the finite pass's block at most
    assert resident() <= base + 64 * 542 * 12 // 1024 + 2 * 4


@pytest.mark.parametrize("block", BLOCKS)
def test_values_compacted_in_place_are_the_copy_and_their_rows_the_old_rows(block):
    """``_compact`` (the finite values moved to the array's start, a block at a time) gives
    ``a[keep]``'s values, and the error row of the compacted values is the replaced code's (numpy's
    pairwise mean of a view of the start = of the copy), on a long series with NaN and ±inf.
    """
    from omotion.reports.analysis_types import _compact

    rng = np.random.default_rng(14)
    n = 1_000_003
    x = rng.normal(0, 3, n)
    x[rng.random(n) < 0.02] = np.nan
    x[[5, 77_777, n - 1]] = [np.inf, -np.inf, np.inf]
    for y in (x, x[:0], np.full(9, np.nan), x[:1000]):
        keep = np.isfinite(y)
        got = _compact(y.copy(), keep, _whole(block, len(y)))
        assert _bits(got, y[keep])
        if keep.any():
            assert float(np.mean(got)) == float(np.mean(y[keep]))
    ref = _old_row(x)
    row = _row("x", x.copy(), own=True)
    assert (row.rmse_deg, row.mean_abs_deg, row.max_deg) == ref
    assert _row("x", x) == row


def test_the_broad_differences_in_a_spilled_store_are_the_in_memory_ones(rec, spill_all, monkeypatch):
    """``filter_difference`` with its three BROAD series in a spilled store (every store spilled)
    gives the rows of the series in memory; nothing is left in the spill folder.
    """
    from omotion.reports.accuracy import filter_difference

    a = api.run_filter("paper", api.prepare_inputs(rec))
    b = api.run_filter("madgwick", api.prepare_inputs(rec))
    q = a.quat.copy()
    q[100:130] = np.nan  # rows left out
    a = dataclasses.replace(a, quat=q)
    spilled = filter_difference("paper", a, "madgwick", b, block=1000)
    monkeypatch.setattr(_spill, "SPILL_BYTES", 1 << 40)
    in_memory = filter_difference("paper", a, "madgwick", b, block=1000)
    assert spilled == in_memory
    assert not list(spill_all.iterdir())


def _median_cases(rng):
    n = 300_001
    smooth = 40 * np.sin(np.arange(n) / 3000.0) + rng.normal(0, 0.3, n)
    yield "smooth", smooth
    yield "even", smooth[:-1]
    yield "quantised", np.round(smooth / 2.0) * 2.0 + 1.0  # many ties around the middle
    yield "constant", np.full(n, 7.25)
    yield "periods", np.diff(np.cumsum(rng.integers(9_000_000, 11_000_000, n))).astype(float)
    yield "two-levels", np.where(np.arange(n) < n // 2, 1.0, 3.0)  # the middle between them
    yield "jitter", np.where(rng.random(n) < 0.5, 9_999_999.0, 10_000_001.0)  # ties: counted per value
    zeros = smooth.copy()
    zeros[: n // 2 + 10] = -0.0  # a middle value of zero: np.median's own
    yield "zero-middle", zeros
    nan = smooth.copy()
    nan[[3, n // 2]] = np.nan
    yield "nan", nan
    inf = smooth.copy()
    inf[[9, 11]] = [np.inf, -np.inf]
    yield "inf", inf
    yield "sorted", np.sort(smooth)  # the sample's quantiles at the array's ends
    yield "short", smooth[:65]


@pytest.mark.parametrize("block", [1000, 1 << 16, None])
def test_the_median_without_its_copy_is_np_median(block, monkeypatch):
    """``analysis_types._median`` (``_spill.median_of_blocks``: a bracket of the middle from a sample,
    or the radix selection, block by block) is ``float(np.median(x))`` bit for bit, decided there (no
    whole fallback: ``whole_below`` 0) or by np.median itself (NaN, a zero middle).
    """
    from omotion.reports.analysis_types import _median

    rng = np.random.default_rng(15)
    median, whole = np.median, []

    def counted(a, *args, **kwargs):
        whole.append(len(a))
        return median(a, *args, **kwargs)

    for name, x in _median_cases(rng):
        want = float(np.median(x))
        whole.clear()
        monkeypatch.setattr(np, "median", counted)
        got = _median(x, _whole(block, len(x)), whole_below=0)
        monkeypatch.setattr(np, "median", median)
        assert bool(whole) == (name in ("zero-middle", "nan")), name  # decided without a copy
        assert _bits(np.float64(got), np.float64(want)) or (math.isnan(got) and math.isnan(want)), name
        assert _median(x) == want or math.isnan(want)


@pytest.mark.parametrize("block", BLOCKS)
def test_the_first_extremes_by_blocks_are_nanargmin_and_nanargmax(block):
    rng = np.random.default_rng(16)
    for name, x in _signals(rng).items():
        if not len(x) or not np.isfinite(x).any():
            continue
        x = np.where(np.isinf(x), np.nan, x)  # (the unwrapped angles: finite or NaN)
        x[len(x) // 3] = np.nanmin(x)  # the extremes twice: the first one found
        x[len(x) // 2] = np.nanmax(x)
        b = _whole(block, len(x))
        assert motion._first_extreme(x, largest=False, block=b) == int(np.nanargmin(x)), name
        assert motion._first_extreme(x, largest=True, block=b) == int(np.nanargmax(x)), name
    z = np.array([np.nan, 0.0, -0.0, 0.0, np.nan, -0.0])
    assert motion._first_extreme(z, largest=False, block=2) == int(np.nanargmin(z))
    assert motion._first_extreme(z, largest=True, block=2) == int(np.nanargmax(z))


@pytest.mark.parametrize("block", [1, 7, 1000, None])
def test_the_local_minima_found_by_blocks_are_the_whole_masks(block, monkeypatch):
    """``_RangeMin``'s weak local minima found a block at a time (no (N,) masks) are the ones of the
    whole-array masks it replaced, and the prominences of ``find_peaks`` the same.
    """
    rng = np.random.default_rng(17)
    for name, x in _signals(rng).items():
        x = np.where(np.isfinite(x), x, 0.0)
        inner = np.zeros(len(x), dtype=bool)  # (the replaced code)
        if len(x) > 2:
            inner[1:-1] = (x[1:-1] <= x[:-2]) & (x[1:-1] <= x[2:])
        want = np.flatnonzero(inner)
        monkeypatch.setattr(motion, "MAXIMA_BLOCK", _whole(block, len(x)))
        assert _bits(motion._RangeMin(x).pos, want), name


def test_repetitions_of_a_negative_movement_leave_the_angle_as_it_was(rec):
    """Direction -1 (the excursions below the rest): the angle negated in place and back gives the
    repetitions of the negated copy (a read-only angle: the copy, the code replaced) and leaves the
    caller's array bit for bit.
    """
    o = api.run_filter("paper", api.prepare_inputs(rec))
    seen = []
    for axis in AXES:
        for sign in (1, -1):
            a = sign * _old_axis_angle_deg(o, axis)
            keep = a.copy()
            ro = a.copy()
            ro.flags.writeable = False
            got = motion.find_repetitions(None, a, axis=axis, time_ns=rec.time_ns)
            assert _bits(a, keep), axis
            want = motion.find_repetitions(None, ro, axis=axis, time_ns=rec.time_ns)
            assert got == want, axis
            seen.append((got.direction, got.count))
    assert any(d == -1 and c > 0 for d, c in seen)


@pytest.mark.parametrize("block", [1000, 1 << 16])
def test_the_period_the_rate_and_the_gaps_without_the_periods_are_the_whole_arrays(block, monkeypatch):
    """``records.median_period_ns`` / ``Recording.sample_rate_hz`` are ``np.median(np.diff(time_ns))``
    and ``NS_PER_S`` over it (decided without the whole periods: ``_spill.MEDIAN_WHOLE_ROWS`` 0), and
    the gaps of ``quality_flags`` those of the whole periods (the code replaced).
    """
    from omotion import _spill
    from omotion.conventions import NS_PER_S
    from omotion.records import median_period_ns
    from omotion.reports import flags

    monkeypatch.setattr(_spill, "MEDIAN_WHOLE_ROWS", 0)
    rng = np.random.default_rng(18)
    base = simulate("knee-flexion", duration_s=30.0, sample_rate_hz=100.0, seed=2, session="GAPS")
    n = len(base)
    jitter = base.time_ns[0] + np.cumsum(rng.integers(9_990_000, 10_010_000, n)).astype(np.int64)
    gapped = jitter.copy()
    gapped[1000:] += 50_000_000  # one gap of 5 periods
    gapped[2000:] += 300_000_000
    two = base.time_ns[0] + np.cumsum(np.where(rng.random(n) < 0.5, 9_999_999, 10_000_001)).astype(np.int64)
    for tn in (base.time_ns, jitter, gapped, two):
        r = dataclasses.replace(base, time_ns=tn)
        assert median_period_ns(tn) == float(np.median(np.diff(tn)))
        assert _bits(np.float64(r.sample_rate_hz), np.float64(NS_PER_S / np.median(np.diff(tn))))
        dt = np.diff(tn).astype(float)  # (the replaced code)
        big = np.flatnonzero(dt > 1.5 * float(np.median(dt)))
        t = _t_s(tn)
        want = tuple((float(t[i]), float(t[i + 1])) for i in big)
        gap = next(f for f in flags.quality_flags(r) if f.name == "gap")
        assert gap.spans_s == want and gap.count == len(big)
    one = dataclasses.replace(base, time_ns=base.time_ns[:1], acc=base.acc[:1], gyr=base.gyr[:1],
                              mag=base.mag[:1], truth=None, extra={})  # fmt: skip
    assert math.isnan(one.sample_rate_hz)


def test_the_flags_spans_from_the_times_at_their_runs_are_spans_s_of_the_whole_times(rec):
    """``quality_flags``' orientation-flag spans (the times read at the runs' ends only) are
    ``spans_s(rec.t_s, mask, end="next")`` (the code replaced): runs at both ends, single samples,
    none; and the times at findings are the whole array's.
    """
    from omotion.reports.flags import _TimesAt, quality_flags
    from omotion.spans import spans_s

    rng = np.random.default_rng(19)
    n = len(rec)
    masks = {"mag_disturbed": rng.random(n) < 0.01, "acc_rejected": np.zeros(n, dtype=bool)}
    masks["mag_disturbed"][[0, 1, n - 1]] = True
    masks["acc_rejected"][n // 2] = True
    o = Orientation("x", rec.time_ns, np.zeros((n, 4)), np.zeros((n, 3)), flags=masks)
    got = {f.name: f for f in quality_flags(rec, o)}
    for k, m in masks.items():
        assert got[k].spans_s == spans_s(rec.t_s, m, end="next"), k
        assert got[k].count == len(spans_s(rec.t_s, m, end="next"))
    none = dataclasses.replace(o, flags={"rest": np.zeros(n, dtype=bool)})
    assert next(f for f in quality_flags(rec, none) if f.name == "rest").spans_s == ()
    t = _TimesAt(rec.time_ns)
    idx = np.array([0, 1, 77, n - 1])
    assert _bits(t[idx], rec.t_s[idx]) and all(float(t[int(i)]) == float(rec.t_s[i]) for i in idx)
