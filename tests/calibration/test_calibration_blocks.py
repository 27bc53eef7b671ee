"""The calibration block by block (issue 15 item 1): the same numbers as the whole-array code.

The whole-array code the calibration had before (session 8) is kept here as the slow reference:
the moving averages (``uniform_filter1d`` of the whole line), the column sums, ``a[mask]``, the rest
detection with its (N,) temporaries, the gyro bias, the static positions and the session's norm under
the sweep's fit. Each blocked function equals it bit for bit at block sizes 1, 7, 1000 and the whole,
with rest segments straddling block boundaries, non-finite rows and a block with one finite row; and
on a spilled recording (``omotion._spill``) the calibration is the same record and leaves none of the
recording's pages in the process.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omotion.calibration import blocks, gyro
from omotion.calibration.accelerometer import static_positions
from omotion.calibration.metrics import norm3
from omotion.calibration.params import RestParams
from omotion.conventions import NS_PER_S
from omotion.moving_average import uniform_filter1d
from omotion.spans import runs

SIZES = (1, 7, 1000, None)  # None: the whole recording in one block


def _whole(n: int, block: int | None) -> int:
    return n if block is None else block


# --- the whole-array references (the code before the blocks) ---------------------------------------


def _moving_std(x: np.ndarray, w: int) -> np.ndarray:
    x = x - np.nanmean(x, axis=0)
    m = uniform_filter1d(x, w, axis=0, mode="nearest")
    m2 = uniform_filter1d(x * x, w, axis=0, mode="nearest")
    return np.sqrt(np.maximum(m2 - m * m, 0.0))


def _detect_rest_whole(recording, p: RestParams):
    """detect_rest on (N, 3) arrays, the times as one (N,) array (the form before issue 15)."""
    n = len(recording)
    w = max(3, int(round(p.window_s * recording.sample_rate_hz)))
    gyr, acc = np.asarray(recording.gyr, float), np.asarray(recording.acc, float)
    finite = np.isfinite(gyr).all(axis=1) & np.isfinite(acc).all(axis=1)
    g, a = np.where(finite[:, None], gyr, 0.0), np.where(finite[:, None], acc, 0.0)
    quiet = (
        (_moving_std(g, w) < p.gyr_std_max_rad_s).all(axis=1)
        & (_moving_std(a, w) < p.acc_std_max_m_s2).all(axis=1)
        & (np.linalg.norm(uniform_filter1d(g, w, axis=0, mode="nearest"), axis=1) < p.gyr_mean_max_rad_s)
        & finite
    )
    if not finite.all():
        quiet &= uniform_filter1d((~finite).astype(float), w, mode="nearest") == 0
    t = (recording.time_ns - recording.time_ns[0]) / NS_PER_S
    mask, spans, half = np.zeros(n, dtype=bool), [], w // 2
    for s, e in zip(*runs(quiet), strict=True):
        s = s + half if s > 0 else s
        e = e - half if e < n else e
        if e - s >= 2 and t[e - 1] - t[s] >= p.min_duration_s:
            mask[s:e] = True
            spans.append((round(float(t[s]), 4), round(float(t[e - 1]), 4)))
    return mask, tuple(spans)


def _gyro_bias_whole(recording, mask):
    g = np.asarray(recording.gyr, dtype=float)
    seg = np.array([g[s:e].mean(axis=0) for s, e in zip(*runs(mask), strict=True)])
    return g[mask].mean(axis=0), g[mask].std(axis=0), seg.std(axis=0)


def _static_positions_whole(recording, rest_mask, min_duration_s=1.0, max_change_deg=1.0):
    """static_positions with the times as one (N,) array (the form before issue 15)."""
    acc = np.asarray(recording.acc, dtype=float)
    t = (np.asarray(recording.time_ns) - recording.time_ns[0]) / NS_PER_S
    w = max(1, int(round(0.25 * recording.sample_rate_hz))) if len(t) > 1 else 1
    cos_max = np.cos(np.deg2rad(max_change_deg))
    pos, cnt, spans = [], [], []

    def keep(s, e):
        seg = acc[s:e]
        seg = seg[np.isfinite(seg).all(axis=1)]
        if len(seg) >= 2 and t[e - 1] - t[s] >= min_duration_s:
            pos.append(seg.mean(axis=0))
            cnt.append(len(seg))
            spans.append([round(float(t[s]), 4), round(float(t[e - 1]), 4)])

    for s, e in zip(*runs(rest_mask), strict=True):
        seg = acc[s:e]
        ok = np.isfinite(seg).all(axis=1)
        c = np.cumsum(np.vstack([np.zeros(3), np.where(ok[:, None], seg, 0.0)]), axis=0)
        k = np.cumsum(np.concatenate([[0], ok.astype(int)]))
        start = 0
        while start < len(seg):
            ref = c[min(start + w, len(seg))] - c[start]
            ref /= max(np.linalg.norm(ref), 1e-12)
            stop = len(seg)
            for j in range(start + w, len(seg) - w + 1, w):
                m = c[j + w] - c[j]
                nm = np.linalg.norm(m)
                if k[j + w] - k[j] > 0 and nm > 0 and m @ ref / nm < cos_max:
                    stop = j
                    break
            keep(s + start, s + stop)
            start = stop
    return np.reshape(np.array(pos, dtype=float), (-1, 3)), np.array(cnt, dtype=int), spans


# --- fixtures --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def session():
    """A paper-protocol session (holds, turns) with non-finite rows: 16 400 samples."""
    from omotion import simulation

    rec = simulation.simulate("paper-protocol", seed=2, device_seed=7)
    gyr, acc = np.array(rec.gyr, float), np.array(rec.acc, float)
    gyr[5000:5003, 1] = np.nan
    acc[12000, 2] = np.inf
    return dataclasses.replace(rec, gyr=gyr, acc=acc)


def _short(rec, n=2500):
    """The first ``n`` samples (block size 1 runs a Python loop per sample)."""
    return dataclasses.replace(
        rec, time_ns=rec.time_ns[:n], gyr=rec.gyr[:n], acc=rec.acc[:n], mag=rec.mag[:n], truth=None, extra={}
    )


# --- the pieces --------------------------------------------------------------------------------------


@pytest.mark.parametrize("size", [1, 2, 3, 50, 101, 399, 400, 401, 900])
def test_moving_mean_in_blocks_equals_the_whole_line(size):
    rng = np.random.default_rng(size)
    x = rng.normal(size=400) * 10 + 3
    x[::9] = np.round(x[::9], 1)
    y = x.copy()
    y[150] = np.nan  # stays in the running sum for the rest of the line, as in the whole-line form
    for line in (x, y, (rng.random(400) < 0.1).astype(float)):
        want = uniform_filter1d(line, size, mode="nearest")
        for block in (1, 7, 64, 1000, len(line)):
            mm = blocks.MovingMean(len(line), size)
            got = np.concatenate(
                [
                    mm.block(line[slice(*mm.window(lo, hi))], mm.window(lo, hi)[0], lo, hi)
                    for lo, hi in blocks.spans(len(line), block)
                ]
            )
            np.testing.assert_array_equal(got, want)
            assert np.array_equal(np.signbit(got), np.signbit(want))


def test_moving_mean_refuses_blocks_out_of_order():
    mm = blocks.MovingMean(100, 5)
    mm.block(np.zeros(13), 0, 0, 10)
    with pytest.raises(ValueError, match=r"block 20\.\.30 out of order \(expected one from 10\)"):
        mm.block(np.zeros(20), 15, 20, 30)


def test_row_sum_selected_rows_and_calibrated_norms_in_blocks(session):
    from omotion.records import MagCalibration

    x = np.asarray(session.gyr, float)
    finite = np.isfinite(x).all(axis=1)
    want_sum = np.add.reduce(x, axis=0, where=finite[:, None], initial=0.0)
    mask = gyro.detect_rest(session)[0]
    mag = np.array(session.mag, float)
    mag[3:9] = np.nan  # the first block of 7 rows has one finite row: a product of one row
    mag[7000:7100] = np.nan
    ok = np.isfinite(mag).all(axis=1)
    model = MagCalibration(
        method="ellipsoid",
        offset_ut=np.array([12.5, -30.25, 7.0]),
        fitting=np.array([[1.02, 0.01, -0.003], [0.01, 0.97, 0.02], [-0.003, 0.02, 1.01]]),
        field_ut=49.0,
    )
    want_norms = norm3(model.apply(mag[ok]))
    for block in SIZES:
        b = _whole(len(x), block)
        total = blocks.RowSum(3)
        for lo, hi in blocks.spans(len(x), b):
            total.add(x[lo:hi], finite[lo:hi])
        np.testing.assert_array_equal(total.total, want_sum)
        np.testing.assert_array_equal(blocks.selected_rows(x, mask, b), x[mask])
        # row-wise functions of the selected rows (a product through blocks.applied: one row alone
        # would be BLAS's gemv, whose sums can differ in the last bit)
        got = blocks.selected_values(x, mask, lambda r: np.linalg.norm(r, axis=1), b)
        np.testing.assert_array_equal(got, np.linalg.norm(x[mask], axis=1))
        got = blocks.selected_values(x, mask, lambda r: norm3(blocks.applied(model, r)), b)
        np.testing.assert_array_equal(got, norm3(model.apply(x[mask])))
        if b != 1:  # block 1 below, on fewer rows
            np.testing.assert_array_equal(blocks.calibrated_norms(mag, model, b), want_norms)
    short = mag[:3000]
    np.testing.assert_array_equal(
        blocks.calibrated_norms(short, model, 1), norm3(model.apply(short[np.isfinite(short).all(axis=1)]))
    )


# --- the calibration's steps ---------------------------------------------------------------------------


def test_detect_rest_in_blocks_equals_the_whole_array_form(session):
    p = RestParams()
    want = _detect_rest_whole(session, p)
    assert len(want[1]) >= 5 and not want[0][5000] and not want[0].all()
    mask_s, spans_s = want
    # rest segments that straddle a boundary of the blocks of 1000 (and 7)
    starts, stops = runs(mask_s)
    assert any(s // 1000 != (e - 1) // 1000 for s, e in zip(starts, stops, strict=True))
    for block in (7, 1000, None):
        got = gyro.detect_rest(session, p, block=_whole(len(session), block))
        np.testing.assert_array_equal(got[0], mask_s)
        assert got[1] == spans_s
    short = _short(session)
    want = _detect_rest_whole(short, p)
    assert want[0].any()
    got = gyro.detect_rest(short, p, block=1)
    np.testing.assert_array_equal(got[0], want[0])
    assert got[1] == want[1]


def test_gyro_bias_and_accelerometer_check_in_blocks(session, monkeypatch):
    rest = gyro.detect_rest(session)
    mask = rest[0]
    bias_w, noise_w, spread_w = _gyro_bias_whole(session, mask)
    acc_n = np.linalg.norm(np.asarray(session.acc, float)[mask], axis=1)
    for block in SIZES:
        monkeypatch.setattr(blocks, "BLOCK_ROWS", _whole(len(session), block))
        bias, check = gyro.estimate_gyro_bias(session, rest=rest)
        np.testing.assert_array_equal(bias, bias_w)
        assert list(check.noise_std_rad_s) == noise_w.tolist()
        assert list(check.bias_std_rad_s) == spread_w.tolist()
        acc = gyro.check_accelerometer(session, mask)
        assert acc.norm_mean_m_s2 == float(acc_n.mean()) and acc.norm_std_m_s2 == float(acc_n.std())


def test_static_positions_equal_the_whole_array_form(session):
    mask = gyro.detect_rest(session)[0]
    want = _static_positions_whole(session, mask)
    got = static_positions(session, mask)
    assert len(want[0]) >= 5
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    assert got[2] == want[2]


def test_calibrate_with_a_sweep_same_record_at_every_block_size(monkeypatch):
    """The whole calibration (rest, bias, sweep fit, the session's norm under it, accelerometer fit
    and check): the same record, byte for byte, whatever the block size.
    """
    from omotion import simulation
    from omotion.calibration import calibrate

    rec = simulation.simulate("paper-protocol", seed=2, device_seed=7)
    sweep = simulation.simulate("figure8", seed=3, device_seed=7)
    mag = np.array(rec.mag, float)
    mag[100:110] = np.nan
    rec = dataclasses.replace(rec, mag=mag)
    texts = set()
    for block in (7, 1000, None):
        monkeypatch.setattr(blocks, "BLOCK_ROWS", _whole(len(rec), block))
        cal = calibrate(rec, sweep=sweep)
        texts.add(cal.to_json())
    assert len(texts) == 1
    assert cal.acc is not None and cal.mag.metrics.session_norm_std_pct is not None


def test_a_spilled_recording_calibrates_the_same_and_leaves_no_pages(tmp_path, monkeypatch):
    """On a recording in a spilled store (the run's, omotion.runinput) the record is the one of the
    recording in memory, and none of its pages stays in the process after the calibration.
    """
    from omotion import _spill, simulation
    from omotion.calibration import calibrate
    from omotion.runinput import _array
    from smaps_helpers import resident_kb

    rec = simulation.simulate("paper-protocol", seed=2, device_seed=7)
    sweep = simulation.simulate("figure8", seed=3, device_seed=7)
    want = calibrate(rec, sweep=sweep).to_json()
    monkeypatch.setattr(_spill, "SPILL_BYTES", 0)
    monkeypatch.setattr(_spill, "SPILL_DIR", str(tmp_path))
    monkeypatch.setattr(blocks, "BLOCK_ROWS", 1000)
    arrays = {}
    for name in ("acc", "gyr", "mag"):
        a = np.asarray(getattr(rec, name))
        arrays[name] = _array(a.shape, a.dtype)
        arrays[name][:] = a
        assert _spill._mapping(arrays[name]) is not None
    spilled = dataclasses.replace(rec, **arrays)
    addr = {k: a.__array_interface__["data"][0] for k, a in arrays.items()}
    assert all(resident_kb(addr[k]) > 0 for k in addr)
    assert calibrate(spilled, sweep=sweep).to_json() == want
    # the pages shared with the arrays' first and last rows may stay (release_rows: whole pages only)
    assert all(resident_kb(addr[k]) <= 8 for k in addr), {k: resident_kb(a) for k, a in addr.items()}


def _check_stored_whole(recording, stored, params):
    """check_stored's numbers on whole arrays (the form before issue 15): field deviation %, norm
    std %, dip deviation, samples.
    """
    from omotion.calibration.metrics import dip_angles_deg
    from omotion.conventions import STANDARD_GRAVITY

    pm = params.mag
    m = np.asarray(recording.mag, dtype=float)
    ok = np.isfinite(m).all(axis=1)
    b = float(stored.mag.field_ut)
    M = stored.mag.apply(m[ok])
    n = norm3(M)
    acc = np.asarray(recording.acc, dtype=float)[ok]
    gyr = np.asarray(recording.gyr, dtype=float)[ok]
    still = (np.abs(norm3(acc) - STANDARD_GRAVITY) < pm.dip_acc_tol_m_s2) & (
        norm3(gyr) < pm.dip_max_gyr_rad_s
    )
    dip = float(np.mean(dip_angles_deg(M[still], acc[still])) - float(stored.mag.metrics.dip_deg))
    return (
        float(100.0 * (np.median(n) - b) / b),
        float(100.0 * n.std() / b),
        dip,
        int(ok.sum()),
        int(still.sum()),
    )


def test_check_stored_in_blocks_equals_the_whole_array_form(monkeypatch):
    from calsim import make_sweep

    from omotion.calibration import calibrate
    from omotion.calibration.params import CalibrationParams
    from omotion.calibration.store import check_stored

    p = CalibrationParams()
    stored = calibrate(make_sweep(3000, seed=25).recording, params=p)
    rec = make_sweep(3000, seed=26, planar=True, session="SIM-knee").recording
    mag = np.array(rec.mag, float)
    mag[1:6] = np.nan  # blocks of 7: the first has two finite rows, rows 0 and 6
    mag[8:14] = np.nan  # and the second one (7..13): row 7 alone
    rec = dataclasses.replace(rec, mag=mag)
    dev, std, dip, samples, still = _check_stored_whole(rec, stored, p)
    assert still >= 10, "the session should have still samples for the dip"
    for block in SIZES:
        monkeypatch.setattr(blocks, "BLOCK_ROWS", _whole(len(rec), block))
        got = check_stored(rec, stored, p)
        assert (got.field_dev_pct, got.norm_std_pct, got.dip_dev_deg, got.samples) == (dev, std, dip, samples)


def test_a_spilled_recording_that_cannot_be_calibrated_leaves_no_pages(tmp_path, monkeypatch):
    """The error path (a planar session without a sweep: CalibrationError) releases the pages too."""
    from calsim import make_sweep

    from omotion import _spill
    from omotion.calibration import calibrate
    from omotion.errors import CalibrationError
    from omotion.runinput import _array
    from smaps_helpers import resident_kb

    rec = make_sweep(3000, seed=26, planar=True, session="SIM-knee").recording
    monkeypatch.setattr(_spill, "SPILL_BYTES", 0)
    monkeypatch.setattr(_spill, "SPILL_DIR", str(tmp_path))
    arrays = {}
    for name in ("acc", "gyr", "mag"):
        a = np.asarray(getattr(rec, name))
        arrays[name] = _array(a.shape, a.dtype)
        arrays[name][:] = a
    addr = {k: a.__array_interface__["data"][0] for k, a in arrays.items()}
    assert all(resident_kb(addr[k]) > 0 for k in addr)
    with pytest.raises(CalibrationError, match="lie in a plane"):
        calibrate(dataclasses.replace(rec, **arrays))
    assert all(resident_kb(addr[k]) <= 8 for k in addr), {k: resident_kb(a) for k, a in addr.items()}


def _model_metrics_whole(recording, model, p, exclude):
    """model_on_session's metrics on whole arrays (the form before issue 15: finite_samples' copies,
    the model applied to all of them at once).
    """
    from omotion.calibration.magnetometer import _affine, finite_samples
    from omotion.calibration.metrics import dip_angles_deg, sphere_coverage_pct
    from omotion.conventions import STANDARD_GRAVITY

    s = finite_samples(recording)
    inl = ~np.asarray(exclude, dtype=bool)[s.index]
    fitting = model.field_ut * (model.fitting / model.field_ut)
    M = _affine(s.mag, model.offset_ut, fitting)
    norm = norm3(M)
    n_in = norm[inl]
    acc_n = norm3(s.acc)
    still = (
        inl
        & np.isfinite(acc_n)
        & (np.abs(acc_n - STANDARD_GRAVITY) < p.dip_acc_tol_m_s2)
        & (norm3(s.gyr) < p.dip_max_gyr_rad_s)
    )
    dip = dip_angles_deg(M[still], s.acc[still])
    return {
        "norm_mean_ut": float(n_in.mean()),
        "norm_std_pct": float(100.0 * n_in.std() / model.field_ut),
        "residual_ut": float(np.sqrt(np.mean((n_in - model.field_ut) ** 2))),
        "residual_all_ut": float(np.sqrt(np.mean((norm - model.field_ut) ** 2))),
        "coverage_pct": sphere_coverage_pct(M[inl], bands=p.coverage_bands),
        "dip_samples": int(still.sum()),
        "dip_deg": float(dip.mean()),
        "dip_std_deg": float(dip.std()),
    }


def test_model_on_session_in_blocks_equals_the_whole_array_form(session, monkeypatch):
    """A given model's metrics on a session (the stored or identity model when the fit is not
    adopted), read block by block from the recording: the whole-array numbers, at every block size.
    """
    from omotion.calibration.magnetometer import model_on_session
    from omotion.calibration.params import MagFitParams
    from omotion.records import MagCalibration

    p = MagFitParams()
    rec = _short(session, 4000)
    mag = np.array(rec.mag, float)
    mag[1:6] = np.nan  # blocks of 7: row 0 and 6 finite in the first, row 7 alone in the second
    mag[8:14] = np.nan
    mag[2000:2100] = np.nan
    rec = dataclasses.replace(rec, mag=mag)
    exclude = np.zeros(len(rec), dtype=bool)
    exclude[3000:3200] = True
    model = MagCalibration(
        method="ellipsoid",
        offset_ut=np.array([12.5, -30.25, 7.0]),
        fitting=np.array([[1.02, 0.01, -0.003], [0.01, 0.97, 0.02], [-0.003, 0.02, 1.01]]),
        field_ut=49.0,
    )
    want = _model_metrics_whole(rec, model, p, exclude)
    assert want["dip_samples"] >= 10
    got = {}
    for block in SIZES:
        monkeypatch.setattr(blocks, "BLOCK_ROWS", _whole(len(rec), block))
        cal = model_on_session(
            rec, model.offset_ut, model.fitting, model.field_ut, "stored", params=p, exclude=exclude
        )
        m = cal.metrics
        assert {k: getattr(m, k) for k in want} == want
        got[block] = cal
    assert len({repr((dataclasses.asdict(c.metrics), c.excluded_spans_s)) for c in got.values()}) == 1
    assert got[None].excluded_spans_s and got[None].metrics.samples_excluded == 200
