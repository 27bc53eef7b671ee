"""The fuse-time report data built one filter at a time (issue 15 item 1, session 8): what
``fuse_to_file`` writes when it keeps no estimate (``keep_estimates=False``, ``omotion run``) is the
file it writes keeping them, byte for byte; the per-filter parts (Table I entries, differences to the
main filter, computed in blocks and from float32-held records) equal the whole-array code they
replace (kept here as the slow reference, verbatim); no record of a filter after the main one is kept
once it is added. Fixtures from the simulator.
"""

from __future__ import annotations

import dataclasses
import gc
import hashlib
import math
import weakref

import numpy as np
import pytest

from omotion.conventions import quat_to_euler
from omotion.fusion import api
from omotion.mcap import read_fused, write_session
from omotion.mcap.report_cache import REPORT_CACHE, ReportData, build, decode
from omotion.reports.accuracy import _broad_rows, _euler_error_rows, filter_difference, table_one
from omotion.reports.analysis_types import (
    AnalysisParams,
    FilterDifference,
    TableIEntry,
    TableIRow,
    _t_s,
    _unwrap_deg,
    _wrap_deg,
)
from omotion.simulation import simulate

FILTERS = ["smoother", "paper", "madgwick"]


@pytest.fixture(scope="module")
def rec():
    return simulate("knee-flexion", duration_s=60.0, sample_rate_hz=100.0, seed=3, session="PERF")


def _sha(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _meta(path):
    from omotion.mcap.reader import read_fused_header

    return read_fused_header(path).meta


@pytest.mark.parametrize("truth", [True, False], ids=["truth", "no-truth"])
def test_fuse_to_file_keeping_no_estimate_writes_the_same_file(rec, tmp_path, truth):
    """The report data made while no record is kept (float32-held records, each filter dropped after
    its part) is the one made from every filter's float64 record: the fused files are the same bytes.
    Without truth the record holds the filters' differences to the main one (the part that needs two
    filters), with truth their error tables and Table I entries.
    """
    r = rec if truth else dataclasses.replace(rec, truth=None)
    session = write_session(r, tmp_path / "session.mcap")
    kept = api.fuse_to_file(r, tmp_path / "kept.mcap", filters=FILTERS, source_session=session)
    none = api.fuse_to_file(
        r, tmp_path / "none.mcap", filters=FILTERS, source_session=session, keep_estimates=False
    )
    assert set(kept.orientations) == set(FILTERS) and none.orientations == {}
    assert _sha(kept.path) == _sha(none.path)
    cache = decode(_meta(none.path)[REPORT_CACHE])
    computed = cache.header["computed"]
    assert computed["filters"] == FILTERS
    if truth:
        assert [e["filter"] for e in computed["errors"]] == FILTERS and computed["differences"] == []
    else:
        assert [(d["reference"], d["other"]) for d in computed["differences"]] == [
            ("smoother", "paper"),
            ("smoother", "madgwick"),
        ]
        assert computed["errors"] == []


def _as_float32(o, keys):
    """``o`` with ``keys`` held in float32 (their values are float32 values: as the file holds them)."""
    out = {}
    for k in keys:
        a = getattr(o, k)
        if a is not None:
            b = a.astype(np.float32)
            assert np.array_equal(b.astype(np.float64).view(np.uint64), a.view(np.uint64)), k
            out[k] = b
    return dataclasses.replace(o, **out)


@pytest.fixture(scope="module")
def as_read(rec, tmp_path_factory):
    """Every filter as a fused file by reference holds it (read back), with and without truth."""
    root = tmp_path_factory.mktemp("perfilter")
    out = {}
    for label, r in (("truth", rec), ("no-truth", dataclasses.replace(rec, truth=None))):
        session = write_session(r, root / f"{label}-session.mcap")
        f = api.fuse_to_file(r, root / f"{label}.mcap", filters=FILTERS, source_session=session)
        fs = read_fused(f.path)
        out[label] = (r, fs.calibration, dict(fs.orientations), _meta(f.path)[REPORT_CACHE])
    return out


@pytest.mark.parametrize("label", ["truth", "no-truth"])
def test_the_per_filter_build_from_float32_records_is_the_files_record(as_read, label):
    """``ReportData`` given each filter read back from the file, the main one's quaternion, angles and
    σ held in float32 and the others' quaternions (what ``fuse_to_file`` holds without estimates),
    gives the record bytes the file holds (made from float64 records); so does ``build``.
    """
    r, cal, oris, record = as_read[label]
    head = decode(record).header
    compact = {
        k: _as_float32(o, ("quat", "euler_deg", "sigma_deg") if i == 0 else ("quat",))
        for i, (k, o) in enumerate(oris.items())
    }
    assert compact["smoother"].euler_deg.dtype == np.float32 and compact["paper"].quat.dtype == np.float32
    data = ReportData(r, cal)
    for k, o in compact.items():
        data.add(k, o)
    # the fingerprint's records are the file's: compare what was computed from the samples
    fields = {"source": None, "session": None, "provenance": None}
    mine = decode(data.record(**fields))
    whole = decode(build(r, oris, cal, **fields))
    assert mine.header == whole.header
    assert mine.header["computed"] == head["computed"] and mine.header["layout"] == head["layout"]
    assert mine.arrays.keys() == whole.arrays.keys() == decode(record).arrays.keys()
    for k, v in decode(record).arrays.items():
        assert np.array_equal(mine.arrays[k].view(np.uint8), v.view(np.uint8)), k
        assert np.array_equal(whole.arrays[k].view(np.uint8), v.view(np.uint8)), k


def test_the_report_data_keeps_no_record_of_a_filter_after_the_main_one(as_read):
    """After ``add``, nothing of a reference filter's record is referenced by the report data (a weak
    reference to its arrays dies once the caller drops it); of the main filter only its quaternion
    and angles are kept, and only without truth (the differences need them).
    """
    for label in ("truth", "no-truth"):
        r, cal, oris, _ = as_read[label]
        data = ReportData(r, cal)
        main = {
            k: v.copy()
            for k, v in (("quat", oris["smoother"].quat), ("euler_deg", oris["smoother"].euler_deg))
        }
        data.add("smoother", dataclasses.replace(oris["smoother"], **main))
        for name in ("paper", "madgwick"):
            o = oris[name]
            arrays = {k: getattr(o, k).copy() for k in ("quat", "euler_deg")}
            refs = [weakref.ref(a) for a in arrays.values()]
            data.add(name, dataclasses.replace(o, **arrays))
            del arrays
            gc.collect()
            assert all(ref() is None for ref in refs), f"{label}: {name}'s record is still held"
        if label == "truth":
            assert data.main is None
        else:
            kept = data.main[1]
            assert kept.sigma_deg is None and kept.flags == {} and kept.quat is main["quat"]
        assert data.failed is None


# --------------------------------------------------------------------------------------------------
# The whole-array code the per-filter parts replace (verbatim from before the split): the reference
# --------------------------------------------------------------------------------------------------


def _reference_differences(orientations, reference):
    ref = orientations[reference]
    out = []
    for name, o in orientations.items():
        if name == reference:
            continue
        q, qr = np.asarray(o.quat, float), np.asarray(ref.quat, float)
        ok = np.isfinite(q).all(axis=1) & np.isfinite(qr).all(axis=1)
        heading = bool(o.heading_available and ref.heading_available)
        e, er = np.asarray(o.euler_deg, float), np.asarray(ref.euler_deg, float)
        if not ok.all():
            q, qr, e, er = q[ok], qr[ok], e[ok], er[ok]
        rows = _euler_error_rows(e, er, heading) + _broad_rows(q, qr, heading)
        out.append(FilterDifference(reference, name, tuple(rows)))
    return tuple(out)


def _reference_table_one(orientations, truth, *, schedule=None, params=None):
    from omotion.reports.accuracy import pitch_plateaus

    p = params or AnalysisParams()
    first = next(iter(orientations.values()))
    t = _t_s(first.time_ns)
    qt = np.asarray(truth.quat, dtype=float)
    e_true = np.rad2deg(quat_to_euler(qt))
    holds = list(schedule) if schedule is not None else pitch_plateaus(t, e_true[:, 1], p)
    rows = []
    for start, stop, level in holds:
        a = float(start) + p.plateau_settle_s
        sel = (t >= a) & (t <= float(stop) - p.plateau_trim_end_s) & np.isfinite(qt).all(axis=1)
        if sel.sum() < 2:
            continue
        tr = e_true[sel]
        true_yaw = float(np.rad2deg(np.angle(np.mean(np.exp(1j * np.deg2rad(tr[:, 2]))))))
        entries = []
        for name, o in orientations.items():
            e = np.asarray(o.euler_deg, dtype=float)[sel]
            yaw = _unwrap_deg(e[:, 2])
            means = [
                float(np.nanmean(e[:, 0])),
                float(np.nanmean(e[:, 1])),
                float(_wrap_deg(np.nanmean(yaw))) if np.isfinite(yaw).any() else math.nan,
            ]
            if o.sigma_deg is not None and np.isfinite(np.asarray(o.sigma_deg)[sel]).any():
                two = [float(2.0 * np.nanmean(np.asarray(o.sigma_deg, float)[sel][:, i])) for i in range(3)]
                src = "filter"
            else:
                two = [
                    float(2.0 * np.nanstd(e[:, 0])),
                    float(2.0 * np.nanstd(e[:, 1])),
                    float(2.0 * np.nanstd(yaw)) if np.isfinite(yaw).any() else math.nan,
                ]
                src = "spread"
            if not o.heading_available:
                means[2], two[2] = math.nan, math.nan
            entries.append(TableIEntry(name, *means, *two, float(_wrap_deg(means[2] - true_yaw)), src))
        rows.append(
            TableIRow(
                float(level), float(start), float(stop), float(np.mean(tr[:, 0])), float(np.mean(tr[:, 1])),
                true_yaw, tuple(entries),
            )
        )  # fmt: skip
    return tuple(rows)


def _same(a, b):
    """Equal dataclass trees, floats bit for bit (NaN equal to NaN)."""
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and all(
            _same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a)
        )
    if isinstance(a, tuple | list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float):
        return isinstance(b, float) and np.float64(a).view(np.uint64) == np.float64(b).view(np.uint64)
    return a == b


def _hard_cases(oris):
    """The filters with non-finite quaternion rows, samples past the Euler singularity and a filter
    without heading: every branch of the differences.
    """
    main, paper, madg = (dataclasses.replace(oris[k]) for k in FILTERS)
    q = paper.quat.copy()
    q[[5, 6, 700, 4000]] = np.nan
    e = paper.euler_deg.copy()
    e[100:180, 1] = 89.5 + np.linspace(0, 0.4, 80)  # |pitch| > 89°: roll and yaw left out
    paper = dataclasses.replace(paper, quat=q, euler_deg=e)
    e = madg.euler_deg.copy()
    e[:, 2] = np.nan
    madg = dataclasses.replace(madg, euler_deg=e, heading_available=False)
    return {"smoother": main, "paper": paper, "madgwick": madg}


@pytest.mark.parametrize("block", [1, 7, 1000, 4096, 10**7])
def test_filter_differences_in_blocks_equal_the_whole_array_code(as_read, block):
    """Blocks cut anywhere (one sample, 7, 1000, 4096, the whole) and records held in float32: the
    rows of the whole-array code, bit for bit, NaN rows, singular pitch and no heading included.
    """
    _, _, oris, _ = as_read["no-truth"]
    cases = _hard_cases(oris)
    want = _reference_differences(cases, "smoother")
    f32 = {k: _as_float32(o, ("quat",)) for k, o in cases.items()}
    f32["smoother"] = _as_float32(cases["smoother"], ("quat", "euler_deg"))
    for label, given in (("float64", cases), ("float32", f32)):
        got = tuple(
            filter_difference(k, o, "smoother", given["smoother"], block=block)
            for k, o in given.items()
            if k != "smoother"
        )
        assert _same(got, want), f"{label}, blocks of {block}"
    assert any(math.isnan(r.rmse_deg) for d in want for r in d.rows)  # the no-heading rows are there
    assert all(math.isfinite(r.rmse_deg) for r in want[0].rows)


def test_table_one_per_filter_equals_the_whole_array_code(as_read):
    """Table I from its holds and each filter's entries (float64 or float32-held records): the rows of
    the whole-array code, bit for bit; on a session whose truth holds levels (a schedule given).
    """
    r, _, oris, _ = as_read["truth"]
    t = r.t_s
    schedule = [
        (5.0, 15.0, 0.0),
        (20.0, 30.0, 10.0),
        (35.0, 45.0, 20.0),
        (50.0, 59.0, 30.0),
        (59.5, 59.6, 1.0),
    ]
    want = _reference_table_one(oris, r.truth, schedule=schedule)
    assert len(want) == 4 and t[-1] > 59.0  # the last hold has too few samples: left out by both
    f32 = {
        k: _as_float32(o, ("quat", "euler_deg", "sigma_deg") if i == 0 else ("quat",))
        for i, (k, o) in enumerate(oris.items())
    }
    for given in (oris, f32):
        assert _same(table_one(given, r.truth, schedule=schedule), want)
    no_heading = {**oris, "madgwick": dataclasses.replace(oris["madgwick"], heading_available=False)}
    assert _same(
        table_one(no_heading, r.truth, schedule=schedule),
        _reference_table_one(no_heading, r.truth, schedule=schedule),
    )


def test_gather_holds_float32_only_where_the_values_are(rec):
    """``_Gather(float32=True)``: a part whose blocks are float32 values is held in float32 (the same
    numbers back); one block that is not turns the part into float64 from there on, the earlier
    blocks kept: the result equals the float64 gather's, bit for bit.
    """
    n = 1000
    o = api.run_filter("madgwick", api.prepare_inputs(rec))
    o = dataclasses.replace(o, time_ns=o.time_ns[:n], quat=o.quat[:n].astype(np.float32).astype(np.float64),
                            euler_deg=o.euler_deg[:n], sigma_deg=None, cov_rad2=None, gyro_bias_rad_s=None,
                            flags={}, diagnostics={})  # fmt: skip
    e = o.euler_deg.copy()
    e[:400] = e[:400].astype(np.float32)  # float32 values in the first blocks only
    o = dataclasses.replace(o, euler_deg=e)
    got = {}
    for f32 in (False, True):
        g = api._Gather(n, False, False, time_ns=o.time_ns, float32=f32)
        for b in api._block_views(o, 200):
            g.add(b)
        got[f32] = g.result()
    assert got[True].quat.dtype == np.float32 and got[False].quat.dtype == np.float64
    assert got[True].euler_deg.dtype == np.float64  # widened at the block of 400
    for k in ("quat", "euler_deg"):
        a, b = getattr(got[False], k), np.asarray(getattr(got[True], k), dtype=np.float64)
        assert np.array_equal(a.view(np.uint64), b.view(np.uint64)), k
    assert got[True].time_ns is o.time_ns


def _reference_unwrap_deg(a_deg):
    a = np.asarray(a_deg, dtype=float)
    out = np.full_like(a, np.nan)
    ok = np.isfinite(a)
    if not ok.any():
        return out
    u = np.rad2deg(np.unwrap(np.deg2rad(a[ok])))
    med = float(np.median(u))
    u = u - 360.0 * np.round(med / 360.0)
    out[ok] = u
    return out


@pytest.mark.parametrize("block", [1, 2, 7, 1000, 1 << 16])
def test_unwrap_in_place_in_blocks_is_numpys_unwrap(block):
    """``_unwrap_in_place`` (blocks cut anywhere, the cumulative sum carried) is ``np.unwrap`` bit for
    bit, and ``_unwrap_deg`` the whole-array form it replaces: random walks wrapped to ±180°, with
    NaN, samples at exactly ±180° (the ±π boundary rule) and -0.0.
    """
    from omotion.reports.analysis_types import _unwrap_deg, _unwrap_in_place

    rng = np.random.default_rng(block)
    for trial in range(40):
        n = int(rng.integers(1, 5000))
        a = _wrap_deg(np.cumsum(rng.normal(0, 70, n)))
        a[rng.random(n) < 0.05 * (trial % 3)] = np.nan
        a[rng.random(n) < 0.1 * (trial % 2)] = 180.0
        a[rng.random(n) < 0.1 * (trial % 4 == 1)] = -180.0
        a[rng.random(n) < 0.1 * (trial % 5 == 2)] = -0.0
        r = np.deg2rad(a[np.isfinite(a)])
        want = np.unwrap(r)
        _unwrap_in_place(r, block)
        assert np.array_equal(r.view(np.uint64), want.view(np.uint64)), f"trial {trial}"
        got, ref = _unwrap_deg(a), _reference_unwrap_deg(a)
        assert np.array_equal(got.view(np.uint64), ref.view(np.uint64)), f"trial {trial}"


def test_error_row_is_the_whole_array_formula():
    """``_row`` (one copy, squared in place) gives the numbers of the formula it replaces, bit for
    bit, with NaN, ±inf and all-finite series.
    """
    from omotion.reports.analysis_types import ErrorRow, _row

    def reference(quantity, err):
        e = np.abs(np.asarray(err, dtype=float))
        e = e[np.isfinite(e)]
        if not e.size:
            return ErrorRow(quantity, math.nan, math.nan, math.nan)
        return ErrorRow(quantity, float(np.sqrt(np.mean(e**2))), float(np.mean(e)), float(np.max(e)))

    rng = np.random.default_rng(4)
    for n in (0, 1, 7, 128, 129, 1000, 100_003):
        x = rng.standard_normal(n) * 30
        y = x.copy()
        y[rng.random(n) < 0.1] = np.nan
        y[rng.random(n) < 0.01] = np.inf
        for err in (x, y, np.full(n, np.nan), x.astype(np.float32)):
            assert _same(_row("q", err), reference("q", err)), n


class _ReferenceRangeMin:
    """The sparse table over every local minimum that ``_RangeMin`` replaces (verbatim)."""

    def __init__(self, x):
        n = len(x)
        inner = np.zeros(n, dtype=bool)
        if n > 2:
            inner[1:-1] = (x[1:-1] <= x[:-2]) & (x[1:-1] <= x[2:])
        self.x = x
        self.pos = np.flatnonzero(inner)
        levels = [x[self.pos]]
        while 2 ** len(levels) <= len(self.pos):
            prev, w = levels[-1], 2 ** (len(levels) - 1)
            levels.append(np.minimum(prev[:-w], prev[w:]))
        self.levels = levels

    def __call__(self, a, b):
        out = np.minimum(self.x[a], self.x[b])
        lo = np.searchsorted(self.pos, a, side="right")
        hi = np.searchsorted(self.pos, b, side="left")
        has = hi > lo
        if not has.any() or not len(self.pos):
            return out
        lo, hi = lo[has], hi[has]
        k = np.floor(np.log2(hi - lo)).astype(int)
        inside = np.empty(len(lo))
        for lev in np.unique(k):
            m = k == lev
            tab = self.levels[lev]
            inside[m] = np.minimum(tab[lo[m]], tab[hi[m] - 2**lev])
        out[has] = np.minimum(out[has], inside)
        return out


def test_range_min_in_blocks_is_the_sparse_table():
    """``_RangeMin`` (blocks of local minima, a sparse table over the blocks) gives the minima of the
    full sparse table it replaces on random, quantised and plateau signals, ranges of every length
    (within a block, across two, across many), and ``find_peaks`` its peaks and prominences.
    """
    from omotion.reports import motion
    from omotion.reports.motion import _RangeMin, find_peaks

    rng = np.random.default_rng(9)
    for trial in range(30):
        n = int(rng.integers(1, 20_000))
        x = np.cumsum(rng.standard_normal(n))
        if trial % 3 == 1:
            x = np.round(x)  # plateaus
        if trial % 3 == 2:
            x = np.sin(np.arange(n) / 50.0) + 0.01 * rng.standard_normal(n)
        a = rng.integers(0, n, 3000)
        b = np.minimum(n - 1, a + rng.integers(0, max(1, n // (1 + trial % 5)), 3000))
        got, want = _RangeMin(x)(a, b), _ReferenceRangeMin(x)(a, b)
        assert np.array_equal(got, want), trial
        peaks, prom = find_peaks(x, prominence=1.0, distance=3)
        real = motion._RangeMin
        try:
            motion._RangeMin = _ReferenceRangeMin
            peaks_ref, prom_ref = find_peaks(x, prominence=1.0, distance=3)
        finally:
            motion._RangeMin = real
        assert np.array_equal(peaks, peaks_ref) and np.array_equal(
            prom.view(np.uint64), prom_ref.view(np.uint64)
        )
    x = rng.standard_normal(5000)
    a = rng.integers(0, 5000, 500)
    b = np.minimum(4999, a + rng.integers(0, 300, 500))
    brute = np.array([x[i : j + 1].min() for i, j in zip(a, b, strict=True)])
    assert np.array_equal(_RangeMin(x)(a, b), brute)
