"""One contract suite for every registered filter (new filters are included automatically).

Checks: 180° turns about each body axis are tracked; zero motion keeps the start orientation;
output shapes and the ENU frame; N samples in, N out; without a magnetometer a 6-D result with
heading unavailable; and, for filters with an online form (``FilterSpec.run_online``), a run split
into blocks anywhere with the state handed over equals one run bit for bit, the state a typed,
frozen record that a call leaves unchanged.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omotion.conventions import orientation_errors_deg, quat_from_euler
from omotion.errors import FusionError
from omotion.fusion import api
from omotion.fusion.base import FusionInputs, registry
from omotion.fusion.flags import ALL_FLAGS

from .conftest import rotation_about, static

FILTERS = sorted(registry())
#: filters that start from their own fixed initial state and converge (not from the first sample)
CONVERGING_START = {"imufusion": 3.5}


def _errors(o, q_true):
    return orientation_errors_deg(o.quat, q_true)


def test_registry_has_the_filters_of_this_stage():
    for name in (
        "ecompass",
        "paper",
        "madgwick",
        "mahony",
        "complementary",
        "vqf",
        "vqf-offline",
        "imufusion",
    ):
        assert name in FILTERS


@pytest.mark.parametrize("name", FILTERS)
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_180_degree_turn_is_tracked(name, axis):
    rec = rotation_about(axis, np.pi, acc_noise=0.01, gyr_noise=0.001, mag_noise=0.2, seed=10 + axis)
    o = api.fuse(rec, None, name)
    e = _errors(o, rec.truth.quat)["total"]
    end = e[-50:]
    assert np.all(np.isfinite(e))
    assert end.mean() < 2.0, f"{name}: end error {end.mean():.2f} deg after a 180 deg turn about axis {axis}"
    assert e.max() < 10.0, f"{name}: max error {e.max():.2f} deg during the turn"


@pytest.mark.parametrize("name", FILTERS)
def test_zero_motion_keeps_the_start(name):
    q0 = quat_from_euler(np.deg2rad(10.0), np.deg2rad(-20.0), np.deg2rad(150.0))
    rec = static(q0, n=600)
    o = api.fuse(rec, None, name)
    e = _errors(o, rec.truth.quat)["total"]
    t0 = int(CONVERGING_START.get(name, 0.0) * 100)
    assert e[t0:].max() < 0.5, f"{name}: drifts {e[t0:].max():.3f} deg from the start at rest"
    assert e[-100:].max() < 0.2


@pytest.mark.parametrize("name", FILTERS)
def test_output_shape_frame_and_n_in_n_out(name):
    # sensor x axis pointing north, level: ENU yaw +90 deg
    q0 = quat_from_euler(0.0, 0.0, np.pi / 2)
    rec = static(q0, n=457)
    o = api.fuse(rec, None, name)
    n = len(rec)
    assert len(o) == n and o.quat.shape == (n, 4) and o.euler_deg.shape == (n, 3)
    assert np.array_equal(o.time_ns, rec.time_ns)
    assert o.filter == name and o.heading_available
    assert np.allclose(np.linalg.norm(o.quat, axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(o.euler_deg[-1], [0.0, 0.0, 90.0], atol=0.2)
    if o.sigma_deg is not None:
        assert o.sigma_deg.shape == (n, 3)
    if o.cov_rad2 is not None:
        assert o.cov_rad2.shape == (n, 3, 3)
        np.testing.assert_allclose(o.cov_rad2, np.swapaxes(o.cov_rad2, 1, 2), atol=1e-15)
        assert (np.linalg.eigvalsh(o.cov_rad2[-1]) >= -1e-15).all()
    for k, v in o.flags.items():
        assert v.shape == (n,) and v.dtype == bool, k
        assert k in ALL_FLAGS, f"{name}: flag {k!r} is not one of omotion.fusion.flags"


@pytest.mark.parametrize("name", FILTERS)
def test_without_magnetometer_result_is_6d(name):
    rec = rotation_about(0, np.pi / 3, with_mag=False, acc_noise=0.01, gyr_noise=0.001, seed=3)
    spec = registry()[name]
    if spec.needs_mag:
        with pytest.raises(FusionError, match="needs a magnetometer"):
            api.fuse(rec, None, name)
        return
    o = api.fuse(rec, None, name)
    assert not o.heading_available
    assert np.isnan(o.euler_deg[:, 2]).all()
    assert np.isfinite(o.quat).all() and np.isfinite(o.euler_deg[:, :2]).all()
    e = _errors(o, rec.truth.quat)["inclination"]
    t0 = int(CONVERGING_START.get(name, 0.0) * 100)
    assert e[t0:].max() < 5.0 and e[-50:].mean() < 1.5, f"{name}: inclination error {e[-50:].mean():.2f}"


def _slice_inputs(inp: FusionInputs, lo: int, hi: int) -> FusionInputs:
    dt = inp.dt_s[lo:hi].copy()
    if lo > 0:
        dt[0] = float(np.median(inp.dt_s[lo:hi]))  # what a fresh FusionInputs would hold
    return dataclasses.replace(
        inp,
        time_ns=inp.time_ns[lo:hi],
        acc=inp.acc[lo:hi],
        gyr=inp.gyr[lo:hi],
        mag=None if inp.mag is None else inp.mag[lo:hi],
        dt_s=dt,
    )


ONLINE = [n for n in FILTERS if registry()[n].run_online is not None]
#: filters that are offline by nature (no state to hand over), with the reason
OFFLINE_REASON = {
    "smoother": "the backward pass needs the whole recording",
    "ekf": "the smoother's forward pass: its acc average and rest windows are centred (use the future)",
    "vqf-offline": "vqf.offlineVQF filters forwards and backwards over the whole recording",
    "imufusion": "one Python call per sample, kept for comparison only (benchmark)",
}


def test_every_filter_is_online_or_says_why_not():
    assert set(FILTERS) - set(ONLINE) == set(OFFLINE_REASON)


def _cut_sets(n: int) -> list[list[int]]:
    """Block boundaries (sorted cut indices) to try: one-sample blocks at the start, at the end and
    in the middle, and seeded random cuts (2 to 6 blocks), always including some of length 1.
    """
    rng = np.random.default_rng(20261216)
    sets = [[1], [n - 1], [1, 2, 3], [n // 2, n // 2 + 1], [n - 2, n - 1], [1, n - 1]]
    for _ in range(6):
        k = int(rng.integers(1, 6))
        cuts = set(int(c) for c in rng.integers(1, n, size=k))
        c = int(rng.integers(1, n - 1))
        cuts |= {c, c + 1}  # a block of one sample somewhere
        sets.append(sorted(cuts))
    return sets


def _arrays(o):
    out = {"quat": o.quat, "euler_deg": o.euler_deg, "time_ns": o.time_ns}
    for k in ("sigma_deg", "cov_rad2", "gyro_bias_rad_s"):
        if getattr(o, k) is not None:
            out[k] = getattr(o, k)
    out.update({f"flags.{k}": v for k, v in o.flags.items()})
    out.update({f"diagnostics.{k}": v for k, v in o.diagnostics.items()})
    return out


def _joined(parts):
    keys = _arrays(parts[0]).keys()
    for p in parts[1:]:
        assert _arrays(p).keys() == keys
    return {k: np.concatenate([_arrays(p)[k] for p in parts]) for k in keys}


def _run_in_blocks(spec, inp, params, cuts):
    bounds = [0, *cuts, len(inp.time_ns)]
    parts, state = [], None
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        o, state = spec.run_online(_slice_inputs(inp, lo, hi), params, state)
        assert isinstance(state, spec.state_type)
        parts.append(o)
    return parts, state


@pytest.mark.parametrize("mag_every", [1, 3])
@pytest.mark.parametrize("name", ONLINE)
def test_split_run_with_state_handed_over_equals_one_run(name, mag_every):
    """Blocks anywhere (one-sample blocks first, last and in the middle, random cuts), the state handed
    over: every output array equal, bit for bit, to one run. With ``mag_every`` 3 the magnetometer has
    a sample every third row (NaN rows between), so blocks start and end on rows without one.
    """
    spec = registry()[name]
    rec = rotation_about(2, np.pi, acc_noise=0.02, gyr_noise=0.002, mag_noise=0.3, seed=4)
    inp = api.prepare_inputs(rec)
    if mag_every > 1:
        mag = inp.mag.copy()
        mag[np.arange(len(mag)) % mag_every != 0] = np.nan
        inp = dataclasses.replace(inp, mag=mag)
    params = api.filter_params(name)
    whole, _ = spec.run_online(inp, params, None)
    want = _arrays(whole)
    n = len(rec)
    for cuts in _cut_sets(n):
        parts, _ = _run_in_blocks(spec, inp, params, cuts)
        got = _joined(parts)
        assert got.keys() == want.keys()
        for k in want:
            np.testing.assert_array_equal(got[k], want[k], err_msg=f"{name}: {k} differs with cuts {cuts}")
        assert all(p.heading_available == whole.heading_available for p in parts)


@pytest.mark.parametrize("name", ONLINE)
def test_online_state_is_a_typed_frozen_record_left_unchanged(name):
    """The state is the filter's ``State`` dataclass (frozen, typed fields, no dict or tuple; VQF's own
    state record is the one mapping, defined by the library), survives pickling, and a call does not
    change the state it is given: the same block rerun from it gives the same result.
    """
    import pickle
    import typing

    spec = registry()[name]
    assert dataclasses.is_dataclass(spec.state_type) and spec.state_type.__dataclass_params__.frozen
    hints = typing.get_type_hints(spec.state_type)
    for f in dataclasses.fields(spec.state_type):
        if f.name == "library_state":
            continue
        origin = typing.get_origin(hints[f.name]) or hints[f.name]
        assert origin not in (dict, tuple, list), f"{name}.{f.name}: {hints[f.name]}"
    rec = rotation_about(0, np.pi / 2, acc_noise=0.02, gyr_noise=0.002, mag_noise=0.3, seed=5)
    inp = api.prepare_inputs(rec)
    params = api.filter_params(name)
    _, state = spec.run_online(_slice_inputs(inp, 0, 250), params, None)
    again = pickle.loads(pickle.dumps(state))
    second = _slice_inputs(inp, 250, len(rec))
    a, _ = spec.run_online(second, params, state)
    b, _ = spec.run_online(second, params, state)
    c, _ = spec.run_online(second, params, again)
    for k, v in _arrays(a).items():
        np.testing.assert_array_equal(_arrays(b)[k], v, err_msg=f"{name}: {k} (state changed by a call)")
        np.testing.assert_array_equal(_arrays(c)[k], v, err_msg=f"{name}: {k} (pickled state)")
