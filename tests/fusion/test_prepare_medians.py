"""The smoother's preparation, the inputs' median period and the paper's field reference read in
blocks (issue 15 item 1, session 10): the same numbers as the whole-array code kept here as the
reference (``np.median`` of whole copies, a whole ``|a|``, a whole ``(N, 3)`` NaN mag, a whole strided
read), bit for bit, with the blocked medians forced (``MEDIAN_WHOLE_ROWS = 0``) and every store spilled.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omotion import _spill
from omotion.fusion import api
from omotion.fusion.paper import kernels as paper_kernels
from omotion.fusion.paper import online as paper_online
from omotion.fusion.smoother import SmootherParams, prepare, run_smoother
from omotion.fusion.smoother import preparation as prep
from omotion.simulation import simulate


@pytest.fixture(scope="module")
def rec():
    r = simulate("knee-flexion", duration_s=40.0, sample_rate_hz=100.0, seed=6, session="SMED")
    mag = r.mag.copy()
    mag[np.arange(len(mag)) % 3 == 1] = np.nan  # a magnetometer at a third of the rate
    return dataclasses.replace(r, mag=mag)


def _old_gravity_and_raw_reject(inputs, rest, p: SmootherParams):
    """The code before: a whole |a|, ``np.median`` of its rest samples, the whole raw rejection."""
    an = prep._norm3(np.asarray(inputs.acc, dtype=float))
    g = float(np.median(an[rest])) if rest.sum() >= 10 else 9.80665
    return g, np.abs(an - g) > p.acc_reject_ms2


def _same(a, b, what):
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape, what
    assert np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes(), what


def _record_bytes(o):
    out = {"quat": o.quat, "euler_deg": o.euler_deg, "sigma_deg": o.sigma_deg, "cov_rad2": o.cov_rad2}
    out.update({f"flag.{k}": v for k, v in o.flags.items()})
    out.update({f"diag.{k}": v for k, v in o.diagnostics.items()})
    return out


@pytest.fixture
def blocked(monkeypatch, tmp_path):
    """Every median by the blocked selection, every store spilled (into ``tmp_path``)."""
    monkeypatch.setattr(_spill, "MEDIAN_WHOLE_ROWS", 0)
    monkeypatch.setattr(_spill, "SPILL_BYTES", 0)
    monkeypatch.setattr(_spill, "SPILL_DIR", str(tmp_path))


@pytest.mark.parametrize("with_mag", [True, False])
@pytest.mark.parametrize("reference", ["field", "calibration"])
def test_preparation_blocked_equals_the_whole_code(rec, with_mag, reference, monkeypatch, tmp_path):
    r = rec if with_mag else dataclasses.replace(rec, mag=None)
    inputs = api.prepare_inputs(r)
    if reference == "calibration":  # both references given: no field medians
        inputs = dataclasses.replace(inputs, mag_field_ut=48.0, mag_dip_deg=60.0)
    p = SmootherParams()
    want_pr = prepare(inputs, p)  # the whole path (np.median of copies below 2^20 rows)
    want = run_smoother(inputs, p)
    g, raw = _old_gravity_and_raw_reject(inputs, want_pr.rest, p)
    assert want_pr.gravity_ms2 == g
    old_rest_bias = np.median(want_pr.gyr[want_pr.rest], axis=0)  # the passes' rest bias, as before
    monkeypatch.setattr(_spill, "MEDIAN_WHOLE_ROWS", 0)
    monkeypatch.setattr(_spill, "SPILL_BYTES", 0)
    monkeypatch.setattr(_spill, "SPILL_DIR", str(tmp_path))
    got_pr = prepare(inputs, p)
    for k in ("gravity_ms2", "mag_norm_ut", "mag_dip_deg", "has_mag"):
        _same(getattr(got_pr, k), getattr(want_pr, k), k)
    for k in ("acc", "acc_var", "acc_var_tilt", "rest", "acc_rejected", "mag", "prm", "q0", "P0"):
        _same(getattr(got_pr, k), getattr(want_pr, k), k)
    _same(prep._column_medians(got_pr.gyr, got_pr.rest), old_rest_bias, "rest bias")
    # the raw rejection is part of acc_rejected: the old whole formula's samples are all flagged
    assert not (raw & ~got_pr.acc_rejected).any()
    got = run_smoother(inputs, p)
    for k, v in _record_bytes(want).items():
        _same(_record_bytes(got)[k], v, k)


def test_no_magnetometer_nan_rows_are_a_store(rec, blocked):
    """Without a magnetometer the kernels' NaN mag is a spilled store (not an (N, 3) array in
    memory) with the values of ``np.full((n, 3), nan)``, and the record is the one made with that.
    """
    inputs = api.prepare_inputs(dataclasses.replace(rec, mag=None))
    pr = prepare(inputs, SmootherParams())
    assert _spill._mapping(pr.mag) is not None
    _same(pr.mag, np.full((len(rec), 3), np.nan), "NaN rows")
    got = run_smoother(inputs)
    real = prep._nan_rows
    try:
        prep._nan_rows = lambda n: np.full((n, 3), np.nan)  # the code before
        want = run_smoother(inputs)
    finally:
        prep._nan_rows = real
    for k, v in _record_bytes(want).items():
        _same(_record_bytes(got)[k], v, k)


def test_inputs_median_period_blocked(rec, blocked):
    t = rec.time_ns.copy()
    t[1::7] += 1_000_000  # uneven periods: a median that is not every period
    r = dataclasses.replace(rec, time_ns=t)
    got = api.prepare_inputs(r)
    dt = np.diff(t) / 1e9
    _same(got.dt_s[1:], dt, "periods")
    _same(got.dt_s[0], float(np.median(dt)), "the first period: the median (the code before)")


def _old_mag_reference(inputs) -> float | None:
    """The code before: one strided read of the whole mag."""
    if inputs.mag is None:
        return None
    if inputs.mag_field_ut:
        return float(inputs.mag_field_ut)
    step = max(1, len(inputs.mag) // 100_000)
    norms = paper_kernels._row_norms(np.asarray(inputs.mag, dtype=float), step)
    norms = norms[np.isfinite(norms)]
    return float(np.median(norms)) if len(norms) else None


@pytest.mark.parametrize("n", [5, 100_000, 250_001, 333_337])
def test_paper_field_reference_in_blocks(n, blocked):
    rng = np.random.default_rng(n)
    store = _spill._Store({"mag": ((n, 3), np.dtype(np.float64))})
    mag = store.arrays["mag"]
    mag[:] = 48.0 + rng.normal(size=(n, 3))
    mag[rng.random(n) < 0.3] = np.nan
    inputs = api.FusionInputs(
        time_ns=np.arange(n, dtype=np.int64),
        acc=np.zeros((n, 3)),
        gyr=np.zeros((n, 3)),
        mag=mag,
        dt_s=np.full(n, 0.01),
        sample_rate_hz=100.0,
    )
    assert paper_online._mag_reference_ut(inputs) == _old_mag_reference(inputs)
