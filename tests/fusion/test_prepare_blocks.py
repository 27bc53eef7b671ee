"""``fusion.api.prepare_inputs`` in blocks (issue 15 item 1): the same inputs bit for bit and the same
errors as the whole-array code it replaced (kept below as the slow reference), in memory and with
its store spilled; ``fuse_to_file`` prepares the inputs once for all its filters.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omotion import _spill
from omotion.calibration import apply
from omotion.conventions import NS_PER_S
from omotion.errors import FusionError
from omotion.fusion import api
from omotion.fusion.base import FusionInputs
from omotion.records import AccCalibration, Calibration, GateResult, MagCalibration, Recording

from .conftest import rotation_about


def _prepare_whole(recording: Recording, calibration: Calibration | None = None) -> FusionInputs:
    """The whole-array ``prepare_inputs`` before the blocks (session 8), the reference."""
    where = recording.info.session or "recording"
    n = len(recording)
    if n < 2:
        raise FusionError(
            "recording too short to fuse", where=where, expected="at least 2 samples", found=f"{n}"
        )
    t = np.asarray(recording.time_ns, dtype=np.int64)
    d = np.diff(t)
    if (d <= 0).any():
        i = int(np.argmax(d <= 0)) + 1
        raise FusionError(
            "timestamps not strictly increasing",
            where=f"{where}, sample {i}",
            expected="time_ns[i] > time_ns[i-1]",
            found=f"{t[i - 1]} then {t[i]}",
        )
    for name in ("acc", "gyr"):
        a = getattr(recording, name)
        bad = ~np.isfinite(a).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            raise FusionError(
                f"non-finite {name} sample",
                where=f"{where}, sample {i} (t = {(t[i] - t[0]) / NS_PER_S:.3f} s)",
                expected=f"finite {name} values (ingest reports NaN/inf as faults)",
                found=f"{a[i]} in {int(bad.sum())} sample(s)",
            )
    if not np.asarray(recording.acc).any():
        raise FusionError(
            "the accelerometer reads 0 in every sample",
            where=where,
            expected="gravity (about 1 g = 9.81 m/s²) in the accelerometer: the recording "
            "of a working sensor",
            found=f"acc_x = acc_y = acc_z = 0 in all {n} samples",
        )
    dt = np.empty(n)
    dt[1:] = d / NS_PER_S
    dt[0] = float(np.median(dt[1:]))
    field = dip = None
    if calibration is not None:
        recording = apply(calibration, recording)
        if calibration.mag is not None:
            field = float(calibration.mag.field_ut)
            metrics = calibration.mag.metrics
            dip_v = None if metrics is None else metrics.dip_deg
            dip = float(dip_v) if dip_v is not None else None
    from omotion.fusion.sensor_check import require_sensors

    require_sensors(recording)
    gyr = np.asarray(recording.gyr, dtype=float)
    acc = np.asarray(recording.acc, dtype=float)
    mag = None if recording.mag is None else np.asarray(recording.mag, dtype=float)
    if mag is not None and not np.isfinite(mag).all(axis=1).any():
        mag = None
    return FusionInputs(
        time_ns=t,
        acc=np.ascontiguousarray(acc),
        gyr=np.ascontiguousarray(gyr),
        mag=mag,
        dt_s=dt,
        sample_rate_hz=float(1.0 / dt[0]),
        mag_field_ut=field,
        mag_dip_deg=dip,
        sample_delay_s=api._device_sample_delay_s(recording.info.device),
    )


def _cal(acc: bool = True, mag: bool = True) -> Calibration:
    S = np.array([[1.05, 0.02, 0.0], [0.02, 0.97, 0.01], [0.0, 0.01, 1.02]])
    return Calibration(
        mag=MagCalibration(method="test", offset_ut=np.array([25.0, -12.0, 40.0]), fitting=S, field_ut=48.0)
        if mag
        else None,
        gyro_bias_rad_s=np.array([0.01, -0.02, 0.003]),
        gate=GateResult("pass"),
        source={"session": "cal-session"},
        device={"serial": "OM9-TEST"},
        acc=AccCalibration(np.array([0.05, -0.02, 0.1]), np.diag([1.01, 0.99, 1.0])) if acc else None,
    )


def _recording(jitter: bool = True, mag_nan: bool = True) -> Recording:
    rec = rotation_about(2, 1.5, acc_noise=0.01, gyr_noise=0.001, mag_noise=0.2, seed=3)
    t = rec.time_ns.copy()
    if jitter:  # periods that differ: the median and every dt depend on the right differences
        t += np.random.default_rng(0).integers(0, 3_000_000, len(t)).cumsum() // 50
    mag = rec.mag.copy()
    if mag_nan:
        mag[1::3] = np.nan  # a slower magnetometer
    return dataclasses.replace(rec, time_ns=t, mag=mag)


def _same(a: FusionInputs, b: FusionInputs) -> None:
    for f in dataclasses.fields(FusionInputs):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            assert x is not None and y is not None, f.name
            assert x.dtype == y.dtype and x.shape == y.shape, f.name
            assert np.array_equal(x.view(np.uint8), y.view(np.uint8)), f.name  # bit for bit, NaNs too
        else:
            assert x == y or (x != x and y != y), f.name


@pytest.mark.parametrize("spilled", [False, True])
@pytest.mark.parametrize("block", [1, 2, 7, 64, 599, 10_000])  # 600 samples: tails of 1, 5, 24, 1
@pytest.mark.parametrize(
    "case", ["calibrated", "acc part none", "mag part none", "no calibration", "no mag", "mag all nan"]
)
def test_blocks_equal_the_whole_arrays(monkeypatch, case, block, spilled):
    rec = _recording()
    cal = {"calibrated": _cal(), "acc part none": _cal(acc=False), "mag part none": _cal(mag=False)}.get(case)
    if case == "no mag":
        rec = dataclasses.replace(rec, mag=None)
    if case == "mag all nan":
        rec = dataclasses.replace(rec, mag=np.full_like(rec.mag, np.nan))
        cal = _cal()
    ref = _prepare_whole(rec, cal)
    if spilled:
        monkeypatch.setattr(_spill, "SPILL_BYTES", 0)
    got = api.prepare_inputs(rec, cal, block=block)
    _same(got, ref)
    if spilled and cal is not None:  # the calibrated copies and the periods are in the spill file
        assert _spill._mapping(got.acc) is not None and _spill._mapping(got.dt_s) is not None


def test_a_spilled_recording_gives_the_same_inputs(monkeypatch):
    """The run's path: the recording itself in a spilled store, its rows released as read."""
    rec = _recording()
    ref = _prepare_whole(rec, _cal())
    monkeypatch.setattr(_spill, "SPILL_BYTES", 0)
    n = len(rec)
    st = _spill._Store({k: ((n, 3), np.dtype(np.float64)) for k in ("acc", "gyr", "mag")})
    for k in ("acc", "gyr", "mag"):
        st.arrays[k][:] = getattr(rec, k)
    spilled = dataclasses.replace(rec, **{k: _spill.rest(st.arrays[k]) for k in ("acc", "gyr", "mag")})
    _same(api.prepare_inputs(spilled, _cal(), block=50), ref)
    for k in ("acc", "gyr", "mag"):  # the recording's values stay (its pages only left the process)
        assert np.array_equal(getattr(spilled, k).view(np.uint8), getattr(rec, k).view(np.uint8))


def _message(fn, *args, **kwargs) -> str:
    with pytest.raises(FusionError) as info:
        fn(*args, **kwargs)
    return str(info.value)


@pytest.mark.parametrize("block", [1, 8, 25, 10_000])
def test_errors_equal_the_whole_arrays(block):
    """Each check's message (index, time, values, count) as the whole-array code's, also when the
    fault is at a block's edge or spans blocks; the checks' order (time before acc before gyr).
    """
    rec = _recording(jitter=False)
    cases = []
    t = rec.time_ns.copy()
    t[24] = t[23]  # at the edge of a block of 8 and 25 (sample 24 vs 23)
    t[300] = t[299] - 5
    cases.append(dataclasses.replace(rec, time_ns=t))
    acc = rec.acc.copy()
    acc[37, 1] = np.nan
    acc[40:90, 0] = np.inf  # a count over several blocks
    cases.append(dataclasses.replace(rec, acc=acc))
    gyr = rec.gyr.copy()
    gyr[[5, 199, 200, 599]] = np.nan
    cases.append(dataclasses.replace(rec, gyr=gyr))
    cases.append(dataclasses.replace(rec, acc=acc, gyr=gyr, time_ns=t))  # time first
    cases.append(dataclasses.replace(rec, acc=acc, gyr=gyr))  # acc before gyr
    cases.append(dataclasses.replace(rec, acc=np.zeros_like(rec.acc)))
    one = {k: getattr(rec, k)[:1] for k in ("time_ns", "acc", "gyr", "mag")}
    cases.append(dataclasses.replace(rec, **one, truth=None))  # too short
    for bad in cases:
        want = _message(_prepare_whole, bad, _cal())
        assert _message(api.prepare_inputs, bad, _cal(), block=block) == want


def test_fuse_to_file_prepares_once(monkeypatch, tmp_path):
    calls = []
    real = api.prepare_inputs

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(api, "prepare_inputs", counted)
    rec = _recording()
    out = api.fuse_to_file(rec, tmp_path / "f.mcap", filters=["smoother", "paper", "madgwick"])
    assert len(calls) == 1 and set(out.orientations) == {"smoother", "paper", "madgwick"}


def _still_sums_whole(t: np.ndarray, acc: np.ndarray, bin_ns: int):
    """The sensor check's per-bin count and sums before the blocks (session 8), the reference."""
    idx = (t - t[0]) // bin_ns
    nb = int(idx[-1]) + 1
    cnt = np.bincount(idx, minlength=nb).astype(float)
    s1 = np.column_stack([np.bincount(idx, acc[:, j], minlength=nb) for j in range(3)])
    s2 = np.column_stack([np.bincount(idx, acc[:, j] * acc[:, j], minlength=nb) for j in range(3)])
    return cnt, s1, s2, idx


@pytest.mark.parametrize("block", [1, 3, 10, 97, 1 << 16])
@pytest.mark.parametrize("bin_ns", [10_000_000, 100_000_000, 3_000_000_000])
def test_sensor_check_bins_in_blocks_equal_the_whole(block, bin_ns):
    """Bins of 1, 10 and 300 samples (longer than a block too), jittered times with a gap (empty
    bins): the count and sums bit for bit, and each bin's first sample as the whole index's.
    """
    from omotion.fusion import sensor_check as sc

    rng = np.random.default_rng(5)
    n = 3000
    t = np.cumsum(rng.integers(5_000_000, 15_000_000, n)).astype(np.int64)
    t[1500:] += 7_000_000_000  # a gap of 7 s
    acc = rng.standard_normal((n, 3)) * 3 + [0, 0, 9.81]
    want = _still_sums_whole(t, acc, bin_ns)
    got = sc._bin_sums(t, acc, bin_ns, block=block)
    for g, w in zip(got, want[:3], strict=True):
        assert g.shape == w.shape and np.array_equal(g.view(np.uint64), w.view(np.uint64))
    for b in (0, 1, 5, int(want[3][-1]), int(want[3][-1]) + 1, len(want[0]) // 2):
        assert sc._bin_start(t, b, bin_ns) == int(np.searchsorted(want[3], b))
