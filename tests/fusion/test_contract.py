"""One contract suite for every registered filter (new filters are included automatically).

Checks: 180° turns about each body axis are tracked; zero motion keeps the start orientation;
output shapes and the ENU frame; N samples in, N out; without a magnetometer a 6-D result with
heading unavailable; and, for filters with an online form (``FilterSpec.run_online``), a run split
in two with the state handed over equals one run.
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


@pytest.mark.parametrize("name", FILTERS)
def test_split_run_with_state_handed_over_equals_one_run(name):
    spec = registry()[name]
    if spec.run_online is None:
        pytest.skip(f"{name} has no online form (FilterSpec.run_online is None): no state to hand over")
    rec = rotation_about(2, np.pi, acc_noise=0.02, gyr_noise=0.002, mag_noise=0.3, seed=4)
    inp = api.prepare_inputs(rec)
    params = api.filter_params(name)
    whole, _ = spec.run_online(inp, params, None)
    cut = 317
    first, state = spec.run_online(_slice_inputs(inp, 0, cut), params, None)
    second, _ = spec.run_online(_slice_inputs(inp, cut, len(rec)), params, state)
    joined = np.vstack([first.quat, second.quat])
    np.testing.assert_allclose(joined, whole.quat, atol=1e-10, rtol=0)
    assert len(first) + len(second) == len(whole)
