"""Tests of the error-state Kalman filter / RTS smoother (``smoother`` and ``ekf``).

Known truth comes from a small seeded generator in this file (smooth random rotation, linear
acceleration, magnetic disturbance and tapping episodes at known times); the fast numba kernels are
checked sample by sample against the numpy reference :mod:`omotion.fusion.reference_ekf`.
"""

from __future__ import annotations

import dataclasses
import math
import mmap
import os
import tomllib
from pathlib import Path

import numpy as np
import pytest

from omotion import _spill as SPs
from omotion.config import default_config_dir
from omotion.conventions import (
    DEG,
    NS_PER_S,
    orientation_errors_deg,
    quat_conj,
    quat_from_rotvec,
    quat_mul,
    quat_rotate,
    quat_to_euler,
)
from omotion.errors import FusionError
from omotion.fusion import reference_ekf
from omotion.fusion import smoother as S
from omotion.fusion.base import FusionInputs, get_filter, params_from_dict
from omotion.fusion.smoother import passes as SPa
from omotion.fusion.smoother import preparation as SP
from omotion.fusion.smoother import threads as ST

REPO = Path(__file__).resolve().parents[2]
DIP_DEG = 65.0
FIELD_UT = 45.0


def _smooth_noise(rng, n, fs, width_s):
    x = rng.standard_normal((n, 3))
    k = max(1, int(width_s * fs))
    ker = np.hanning(2 * k + 1)
    ker /= ker.sum()
    return np.stack([np.convolve(x[:, i], ker, mode="same") for i in range(3)], axis=1)


def simulate(
    seed=0,
    duration_s=40.0,
    fs=100.0,
    rate_rad_s=1.0,
    rest_s=8.0,
    lin_acc_ms2=0.5,
    bias=(0.01, -0.005, 0.008),
    gyr_noise=0.001,
    acc_noise=0.05,
    mag_noise=0.3,
    mag_error_ut=1.0,
    mag_disturbances=(),
    taps=(),
    with_mag=True,
):
    """Seeded session with known truth.

    Rest ``rest_s`` at both ends, smooth random rotation (σ ``rate_rad_s``) and linear acceleration
    (σ ``lin_acc_ms2``, the second derivative of a smooth random position: bounded velocity) in
    between; white sensor noise (per sample) and a slowly varying
    magnetometer error (σ ``mag_error_ut``, ~1 s correlation: residual calibration error and
    environment); gyro noise 0.001 rad/s at 100 Hz is the filter's default density.
    ``mag_disturbances``: ``(t0, t1, vec_ut)`` earth-frame field
    added; ``taps``: ``(t0, t1, amp_ms2)`` white acceleration bursts. Returns
    ``(FusionInputs, q_true (N, 4), moving (N,) bool, t (N,) s)``.
    """
    rng = np.random.default_rng(seed)
    n = int(duration_s * fs)
    dt = 1.0 / fs
    t = np.arange(n) * dt
    ramp = np.clip(np.minimum(t - rest_s, duration_s - rest_s - t), 0.0, 1.0)
    w = _smooth_noise(rng, n, fs, 0.5)
    w *= rate_rad_s / w.std() * ramp[:, None]
    q = np.empty((n, 4))
    q[0] = quat_from_rotvec(rng.normal(size=3) * 0.5)
    for i in range(1, n):  # gyro sample i is the rate over (i-1, i]
        q[i] = quat_mul(q[i - 1], quat_from_rotvec(w[i] * dt))
        q[i] /= np.linalg.norm(q[i])
    # linear acceleration: the second derivative of a smooth random position around a fixed point
    # (a limb or a hand moves about, it does not drift away: the velocity stays bounded)
    pos = _smooth_noise(rng, n, fs, 0.3) * ramp[:, None]
    a_lin = np.gradient(np.gradient(pos, dt, axis=0), dt, axis=0)
    a_lin *= lin_acc_ms2 / a_lin.std()
    for t0, t1, amp in taps:
        s = (t >= t0) & (t < t1)
        a_lin[s] += amp * rng.standard_normal((int(s.sum()), 3))
    dip = np.deg2rad(DIP_DEG)
    m_e = np.tile([0.0, FIELD_UT * np.cos(dip), -FIELD_UT * np.sin(dip)], (n, 1))
    for t0, t1, vec in mag_disturbances:
        m_e[(t >= t0) & (t < t1)] += np.asarray(vec, dtype=float)
    qc = quat_conj(q)
    acc = quat_rotate(qc, np.array([0.0, 0.0, 9.81]) + a_lin) + acc_noise * rng.standard_normal((n, 3))
    m_err = _smooth_noise(rng, n, fs, 1.0)
    m_err *= mag_error_ut / m_err.std()
    mag = quat_rotate(qc, m_e) + m_err + mag_noise * rng.standard_normal((n, 3)) if with_mag else None
    gyr = w + np.asarray(bias) + gyr_noise * rng.standard_normal((n, 3))
    inputs = FusionInputs(
        time_ns=(t * NS_PER_S).astype(np.int64),
        acc=acc,
        gyr=gyr,
        mag=mag,
        dt_s=np.full(n, dt),
        sample_rate_hz=fs,
    )
    return inputs, q, ramp > 0, t


def rmse(o, q, mask):
    e = orientation_errors_deg(o.quat, q)
    return {k: float(np.sqrt(np.mean(v[mask] ** 2))) for k, v in e.items()}


# --------------------------------------------------------------------------------------------------
# fast kernel vs slow reference
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def short_session():
    # 6 s: rest (zero-rate updates), motion, a magnetic disturbance and a tap -> every branch
    inp, q, _, _ = simulate(
        seed=3,
        duration_s=6.0,
        fs=100.0,
        rest_s=1.5,
        rate_rad_s=1.5,
        mag_disturbances=[(2.5, 3.0, (0.0, 25.0, 10.0))],
        taps=[(3.5, 3.6, 20.0)],
    )
    return inp


@pytest.mark.parametrize("epoch", [1, 4])
@pytest.mark.parametrize("coupling", [-1.0, 0.0, 1.0])
def test_forward_kernel_matches_reference_sample_by_sample(short_session, coupling, epoch):
    # raw acc samples (no smoothing), so that the tap reaches the kernel's rejection branch;
    # epoch 1: the per-sample filter, epoch 4: covariance and updates once per 4 samples
    pr = S._with_coupling(S.prepare(short_session, S.SmootherParams(acc_smooth_window_s=0.0)), coupling)
    pr = dataclasses.replace(pr, epoch=epoch)
    fast = S._forward_arrays(pr, np.float64)
    slow = reference_ekf.forward(pr)
    fl = fast["flags"]
    assert (fl & 1).any() and pr.rest.any(), "every branch exercised"
    assert ((fl & 2).any() and (fl & 4).any()) == (coupling >= 0)
    n_ep = len(slow["k_ep"])
    assert n_ep == (len(pr.gyr) - 1 + epoch - 1) // epoch + 1
    assert fast["qe"].shape == (n_ep, 4) and fast["be"].shape == (n_ep, 3) and fast["P"].shape == (n_ep, 21)
    np.testing.assert_array_equal(fl, slow["flags"])
    # per sample: nominal inside the blocks, filtered at the epoch samples (the same tolerances for
    # both epoch lengths: the same arithmetic, only its order differs between the two codes)
    np.testing.assert_allclose(fast["q"], slow["q"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(fast["b"], slow["b"], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.isnan(fast["diag"]), np.isnan(slow["diag"]))
    np.testing.assert_allclose(fast["diag"], slow["diag"], rtol=0, atol=1e-10)
    # per epoch: filtered state and covariance
    np.testing.assert_allclose(fast["qe"], slow["q_ep"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(fast["be"], slow["b_ep"], rtol=0, atol=1e-12)
    P_fast = S.unpack_cov(fast["P"])
    scale = np.abs(slow["P_ep"]).max(axis=(1, 2))[:, None, None]
    np.testing.assert_allclose(P_fast / scale, slow["P_ep"] / scale, rtol=0, atol=1e-9)


@pytest.mark.parametrize("epoch", [1, 4])
@pytest.mark.parametrize("coupling", [-1.0, 0.0, 1.0])
def test_information_form_smoother_matches_classic_rts(short_session, coupling, epoch):
    pr = S._with_coupling(S.prepare(short_session, S.SmootherParams(acc_smooth_window_s=0.0)), coupling)
    pr = dataclasses.replace(pr, epoch=epoch)
    # the stored covariance as the smoother stores it (float32), the reference in float64
    fw = S._forward_arrays(pr, S._STORE_COV_DTYPE)
    bw = S._backward_arrays(pr, fw)
    fw_ref = reference_ekf.forward(pr)
    ref = reference_ekf.smooth(pr, fw_ref)
    # the two differ only in second-order terms of the per-epoch corrections (the classic form
    # composes them exactly with exp/log, the information form adds them linearly): ~1e-5 rad.
    # Per sample both interpolate the same epoch corrections, so the bounds hold for epoch 4 too.
    ang = orientation_errors_deg(bw["q"], ref["q"])["total"]
    assert ang.max() < 5e-3  # degrees
    assert np.median(ang) < 1e-3
    np.testing.assert_allclose(bw["b"], ref["b"], rtol=0, atol=1e-7)
    bw["cov"] = S.sample_cov(len(pr.gyr), pr.epoch, bw["cov_ep"])
    cov = bw["cov"].reshape(-1, 3, 3)
    scale = np.abs(ref["cov"]).max(axis=(1, 2))[:, None, None]
    np.testing.assert_allclose(cov / scale, ref["cov"] / scale, rtol=0, atol=1e-5)
    # a missing interpolation inside the blocks moves the attitude by only ~3e-3° here at epoch 4
    # (inside the bound above; only the bias bound would notice): check the interpolation directly,
    # to rounding, on the kernel's own epoch values (its output at the epoch samples) and the
    # reference's nominal
    from omotion.conventions import quat_normalize, quat_to_rotvec

    k = fw_ref["k_ep"]
    n = len(pr.gyr)
    qs, bs, cs = bw["q"][k], bw["b"][k], bw["cov"][k]
    c0 = quat_to_rotvec(quat_mul(qs[:-1], quat_conj(fw_ref["q_ep"][:-1])))  # at k_{e-1}
    c1 = quat_to_rotvec(quat_mul(qs[1:], quat_conj(fw_ref["qm_ep"][1:])))  # at k_e, prior nominal
    e = np.searchsorted(k, np.arange(1, n))  # block of samples 1 .. n-1
    a = ((np.arange(1, n) - k[e - 1]) / (k[e] - k[e - 1]))[:, None]
    q_i = quat_normalize(quat_mul(quat_from_rotvec((1 - a) * c0[e - 1] + a * c1[e - 1]), fw_ref["q_nom"][1:]))
    np.testing.assert_allclose(bw["q"][1:], q_i, rtol=0, atol=1e-10)
    np.testing.assert_allclose(bw["b"][1:], (1 - a) * bs[e - 1] + a * bs[e], rtol=0, atol=1e-12)
    cov_i = (1 - a) * cs[e - 1] + a * cs[e]
    np.testing.assert_allclose(bw["cov"][1:] / np.abs(cs).max(), cov_i / np.abs(cs).max(), rtol=0, atol=1e-10)


# --------------------------------------------------------------------------------------------------
# known truth
# --------------------------------------------------------------------------------------------------

DISTURBED = dict(mag_disturbances=[(14.0, 18.0, (15.0, -10.0, 20.0))], taps=[(24.0, 24.5, 25.0)])
# also a disturbance during the initial rest: the forward filter starts from a wrong heading
DISTURBED_START = dict(
    mag_disturbances=[(0.0, 4.0, (15.0, -10.0, 20.0)), (14.0, 18.0, (15.0, -10.0, 20.0))],
    taps=[(24.0, 24.5, 25.0)],
)


def test_smoother_never_worse_than_forward_filter():
    p = S.SmootherParams()
    fwd, smo = [], []
    for seed in range(6):
        inp, q, moving, _ = simulate(seed=seed, **DISTURBED_START)
        fwd.append(rmse(S.forward_filter(inp, p), q, moving))
        smo.append(rmse(S.run_smoother(inp, p), q, moving))
        # per session: never worse beyond the noise of one seeded run (0.15°)
        assert smo[-1]["total"] <= fwd[-1]["total"] + 0.15, (seed, smo[-1], fwd[-1])
        assert smo[-1]["inclination"] <= fwd[-1]["inclination"] + 0.02, (seed, smo[-1], fwd[-1])
        # stated bound on this simulated motion (measured 0.74-1.56° over the six seeds, almost all of it
        # heading: the simulated 1 µT slowly varying magnetometer error)
        assert smo[-1]["total"] < 1.7, (seed, smo[-1])
    for key in ("total", "heading", "inclination"):
        assert np.mean([r[key] for r in smo]) < 0.8 * np.mean([r[key] for r in fwd]), key


def test_flags_raised_during_disturbances_and_not_outside():
    inp, q, moving, t = simulate(seed=4, **DISTURBED)
    o = S.run_smoother(inp, S.SmootherParams())
    md, ar, rest = o.flags["mag_disturbed"], o.flags["acc_rejected"], o.flags["rest"]
    inside = (t >= 14.2) & (t < 17.8)
    outside = (t < 13.5) | (t > 18.5)
    assert md[inside].mean() > 0.9
    assert md[outside].mean() < 0.01
    tap = (t >= 24.0) & (t < 24.5)
    assert ar[tap].mean() > 0.5
    assert ar[(t < 23.5) | (t > 25.0)].mean() < 0.01
    assert rest[t < 7.0].mean() > 0.95 and rest[(t > 10.0) & (t < 30.0)].mean() < 0.01
    # the disturbance does not leak into the estimate
    e = orientation_errors_deg(o.quat, q)["total"]
    assert e[inside].max() < 2.0


def test_uncertainty_is_honest_on_simulation():
    inp, q, moving, _ = simulate(seed=5, **DISTURBED)
    o = S.run_smoother(inp, S.SmootherParams())
    e = orientation_errors_deg(o.quat, q)["total"]
    two_sigma = 2.0 * np.degrees(np.sqrt(np.trace(o.cov_rad2, axis1=1, axis2=2)))
    share = float(np.mean(e[moving] <= two_sigma[moving]))
    assert 0.8 <= share <= 1.0
    assert np.median(two_sigma[moving]) < 5.0  # not honest by being uselessly wide


def test_bias_is_estimated():
    inp, q, _, _ = simulate(seed=6, bias=(0.02, -0.01, 0.015))
    o = S.run_smoother(inp, S.SmootherParams())
    np.testing.assert_allclose(o.gyro_bias_rad_s[len(q) // 2], [0.02, -0.01, 0.015], atol=1.5e-3)


def test_without_magnetometer_is_6d():
    inp, q, moving, _ = simulate(seed=7, with_mag=False)
    o = S.run_smoother(inp, S.SmootherParams())
    assert not o.heading_available
    assert np.isnan(o.euler_deg[:, 2]).all() and np.isnan(o.sigma_deg[:, 2]).all()
    assert np.isfinite(o.euler_deg[:, :2]).all()
    assert rmse(o, q, moving)["inclination"] < 1.0
    assert not o.flags["mag_disturbed"].any()


def test_lower_rate_magnetometer_rows_are_skipped():
    inp, q, moving, _ = simulate(seed=8)
    mag = inp.mag.copy()
    mag[np.arange(len(mag)) % 4 != 0] = np.nan  # a magnetometer at a quarter of the rate
    o = S.run_smoother(dataclasses.replace(inp, mag=mag), S.SmootherParams())
    assert rmse(o, q, moving)["total"] < 1.0


def test_outputs_shapes_and_registration():
    inp, _, _, _ = simulate(seed=9, duration_s=20.0, rest_s=4.0)
    n = len(inp.time_ns)
    for name in ("smoother", "ekf"):
        spec = get_filter(name)
        o = spec.run(inp, spec.params_type())
        assert o.filter == name and len(o) == n
        assert o.quat.shape == (n, 4) and o.euler_deg.shape == (n, 3) and o.sigma_deg.shape == (n, 3)
        assert o.cov_rad2.shape == (n, 3, 3) and o.gyro_bias_rad_s.shape == (n, 3)
        np.testing.assert_allclose(np.linalg.norm(o.quat, axis=1), 1.0, atol=1e-12)
        assert (o.quat[:, 0] >= 0).all()
        assert set(o.flags) == {"mag_disturbed", "acc_rejected", "rest"}
        assert all(f.shape == (n,) and f.dtype == bool for f in o.flags.values())
        np.testing.assert_allclose(o.cov_rad2, np.transpose(o.cov_rad2, (0, 2, 1)), atol=1e-15)
        assert (np.linalg.eigvalsh(o.cov_rad2) > 0).all()


def test_euler_sigma_jacobian_matches_finite_differences():
    rng = np.random.default_rng(10)
    q = quat_from_rotvec(rng.normal(size=(20, 3)))
    q = q[np.abs(quat_to_euler(q)[:, 1]) < np.deg2rad(70)]
    h = 1e-7
    for qi in q:
        J = np.empty((3, 3))
        for j in range(3):
            d = np.zeros(3)
            d[j] = h
            dp = quat_to_euler(quat_mul(quat_from_rotvec(d), qi)) - quat_to_euler(
                quat_mul(quat_from_rotvec(-d), qi)
            )
            J[:, j] = (dp + np.pi) % (2 * np.pi) - np.pi
        J /= 2 * h
        cov = np.diag([1e-4, 4e-4, 9e-4])
        want = np.degrees(np.sqrt(np.diag(J @ cov @ J.T)))
        got = S.euler_sigma_deg(qi[None], cov[None])[0]
        np.testing.assert_allclose(got, want, rtol=1e-5)


def test_calibration_reference_overrides_recording_estimate():
    inp, _, _, _ = simulate(seed=11, duration_s=20.0, rest_s=4.0)
    pr = S.prepare(inp, S.SmootherParams())
    # the simulated field has a slowly varying 1 µT error per axis
    assert abs(pr.mag_norm_ut - FIELD_UT) < 1.5 and abs(pr.mag_dip_deg - DIP_DEG) < 2.0
    pr2 = S.prepare(dataclasses.replace(inp, mag_field_ut=50.0, mag_dip_deg=60.0), S.SmootherParams())
    assert pr2.mag_norm_ut == 50.0 and pr2.mag_dip_deg == 60.0
    assert pr2.prm[S.K.P_MAG_DIP_REF] == pytest.approx(60.0 * DEG)


# --------------------------------------------------------------------------------------------------
# parameters and errors
# --------------------------------------------------------------------------------------------------


def test_config_file_is_the_default_parameter_set():
    with open(default_config_dir() / "fusion" / "smoother.toml", "rb") as fh:
        values = tomllib.load(fh)
    p = params_from_dict(S.SmootherParams, values, where="smoother.toml")
    assert p == S.SmootherParams()
    assert set(values) == {f.name for f in dataclasses.fields(S.SmootherParams)}


def test_invalid_parameters_are_rejected_with_a_message():
    msg = r"SmootherParams.mag_noise_ut: invalid parameter; expected > 0, found -1"
    with pytest.raises(FusionError, match=msg):
        S.SmootherParams(mag_noise_ut=-1.0)
    with pytest.raises(FusionError, match="finite"):
        S.SmootherParams(acc_noise_ms2=float("nan"))
    with pytest.raises(FusionError, match="unknown parameter"):
        params_from_dict(S.SmootherParams, {"mag_noise": 1.0})


def test_bad_inputs_are_rejected_with_a_message():
    inp, _, _, _ = simulate(seed=12, duration_s=5.0, rest_s=1.0)
    acc = inp.acc.copy()
    acc[7] = np.nan
    with pytest.raises(FusionError, match=r"sample 7: non-finite acc sample"):
        S.run_smoother(dataclasses.replace(inp, acc=acc))
    with pytest.raises(FusionError, match="at least 2 samples"):
        S.run_smoother(
            dataclasses.replace(
                inp,
                time_ns=inp.time_ns[:1],
                acc=inp.acc[:1],
                gyr=inp.gyr[:1],
                mag=inp.mag[:1],
                dt_s=inp.dt_s[:1],
            )
        )
    with pytest.raises(FusionError, match=r"wrong shape of gyr"):
        S.run_smoother(dataclasses.replace(inp, gyr=inp.gyr[:, :2]))


# --------------------------------------------------------------------------------------------------
# real data: one BROAD trial
# --------------------------------------------------------------------------------------------------


def _broad_dir() -> Path:
    env = os.environ.get("OMOTION_DATA")
    root = Path(env) if env else REPO / ".." / "shared" / "data"
    return root / "broad" / "data_hdf5"


@pytest.mark.dataset
def test_broad_trial_within_stated_bound():
    path = _broad_dir() / "14_undisturbed_slow_translation_with_breaks_B.hdf5"
    if not path.is_file():
        pytest.skip(f"BROAD trial not found at {path}: dataset tests skipped")
    import h5py

    with h5py.File(path, "r") as h:
        acc, gyr, mag = h["imu_acc"][()], h["imu_gyr"][()], h["imu_mag"][()]
        q_true, movement = h["opt_quat"][()], h["movement"][()].astype(bool)
        fs = float(h.attrs["sampling_rate"])
    n = len(acc)
    inp = FusionInputs(
        time_ns=(np.arange(n) / fs * NS_PER_S).astype(np.int64),
        acc=acc,
        gyr=gyr,
        mag=mag,
        dt_s=np.full(n, 1.0 / fs),
        sample_rate_hz=fs,
    )
    o = S.run_smoother(inp, S.SmootherParams())
    e = orientation_errors_deg(o.quat, q_true)
    r = {k: float(np.sqrt(np.nanmean(v[movement] ** 2))) for k, v in e.items()}
    # VQF 9D (default) on this trial: 0.73° total, 0.61° heading, 0.41° inclination
    assert r["total"] < 0.73, r
    assert r["inclination"] < 0.41, r
    ok = np.isfinite(e["total"]) & movement
    two_sigma = 2.0 * np.degrees(np.sqrt(np.trace(o.cov_rad2, axis1=1, axis2=2)))
    # calibrated σ (sigma_scale): inside the 90 % floor, and no longer everything inside 2σ
    # (before the calibration 100 % of this trial was inside, 2σ 3.8x the median error)
    assert 0.9 <= np.mean(e["total"][ok] <= two_sigma[ok]) <= 0.995


def test_fast_composition_matches_numpy_reference():
    rng = np.random.default_rng(13)
    n = 200
    q_t = quat_from_rotvec(rng.normal(size=(n, 3)))
    q_h = quat_mul(quat_from_rotvec(rng.normal(size=(n, 3)) * 0.05), q_t)
    A = rng.normal(size=(n, 3, 3)) * 0.01
    cov_h = A @ np.transpose(A, (0, 2, 1)) + 1e-6 * np.eye(3)
    B = rng.normal(size=(n, 3, 3)) * 0.01
    cov_t = B @ np.transpose(B, (0, 2, 1)) + 1e-6 * np.eye(3)
    q_ref, cov_ref = S.compose_heading_tilt(q_h, cov_h, q_t, cov_t)
    q, cov, eul, sig = (np.empty((n, 4)), np.empty((n, 9)), np.empty((n, 3)), np.empty((n, 3)))
    S.K.finish_kernel(
        q_h, cov_h.reshape(n, 9), q_t, cov_t.reshape(n, 9), True, 1, 0, n, 1.0, 1.0, q, cov, eul, sig
    )
    np.testing.assert_allclose(q, q_ref, atol=1e-12)
    np.testing.assert_allclose(cov.reshape(n, 3, 3), cov_ref, rtol=1e-10, atol=1e-18)
    np.testing.assert_allclose(eul, quat_to_euler(q_ref), atol=1e-10)
    np.testing.assert_allclose(np.degrees(sig), S.euler_sigma_deg(q_ref, cov_ref), rtol=1e-8)
    # epoch covariances (every 4th sample and the last) interpolated to the samples, also when the
    # samples are split in two calls (the two threads of a long recording)
    ep = 4
    n_ep = S.K.n_epochs(n, ep)
    cov_e = cov_t[np.minimum(np.arange(n_ep) * ep, n - 1)].reshape(n_ep, 9)
    cov2 = np.empty((n, 9))
    h = 101
    S.K.finish_kernel(
        q_t[:h], cov_e, q_t[:h], cov_e, False, ep, 0, n, 1.0, 1.0, q[:h], cov2[:h], eul[:h], sig[:h]
    )
    S.K.finish_kernel(
        q_t[h:], cov_e, q_t[h:], cov_e, False, ep, h, n, 1.0, 1.0, q[h:], cov2[h:], eul[h:], sig[h:]
    )
    want = S.sample_cov(n, ep, cov_e)
    np.testing.assert_allclose(cov2, want, rtol=1e-12, atol=1e-20)
    np.testing.assert_allclose(cov2[::ep], cov_e[:-1], rtol=1e-12)  # exact at the epoch samples
    np.testing.assert_allclose(cov2[-1], cov_e[-1], rtol=1e-12)
    mid = cov2[1::ep][: n_ep - 2]  # one quarter of the way from epoch e to e + 1
    np.testing.assert_allclose(mid, 0.75 * cov_e[:-2] + 0.25 * cov_e[1:-1], rtol=1e-12)
    q, cov, eul, sig = (np.empty((n, 4)), np.empty((n, 9)), np.empty((n, 3)), np.empty((n, 3)))
    S.K.finish_kernel(
        q_h, cov_h.reshape(n, 9), q_t, cov_t.reshape(n, 9), True, 1, 0, n, 1.0, 1.0, q, cov, eul, sig
    )
    # the composition keeps the tilt of q_t and takes the heading of q_h
    inc = orientation_errors_deg(q, q_t)["inclination"]
    head = orientation_errors_deg(q, q_h)["heading"]
    assert inc.max() < 1e-5 and head.max() < 1e-5  # degrees (acos near 1 amplifies rounding)


def _acc_smooth_whole(gyr, acc, dt, bias, use, half, out, weight):
    """The acc smoothing kernel as it was before its rings (issue 15 item 1): the relative
    orientations and rotated samples of every sample kept, (N, 4) and (N, 3); the reference the
    bounded kernel must equal bit for bit (compiled with the same fast-math flags).
    """
    _quat_exp, _quat_mul, _rotmat = S.K._quat_exp, S.K._quat_mul, S.K._rotmat
    n = gyr.shape[0]
    qs = np.empty((n, 4))
    ag = np.empty((n, 3))
    qw, qx, qy, qz = 1.0, 0.0, 0.0, 0.0
    R = np.empty((3, 3))
    for k in range(n):
        if k > 0:
            h = dt[k]
            e0, e1, e2, e3 = _quat_exp(
                (gyr[k, 0] - bias[0]) * h, (gyr[k, 1] - bias[1]) * h, (gyr[k, 2] - bias[2]) * h
            )
            qw, qx, qy, qz = _quat_mul(qw, qx, qy, qz, e0, e1, e2, e3)
            nq = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            qw, qx, qy, qz = qw * nq, qx * nq, qy * nq, qz * nq
        qs[k, 0], qs[k, 1], qs[k, 2], qs[k, 3] = qw, qx, qy, qz
        _rotmat(qw, qx, qy, qz, R)
        for i in range(3):
            ag[k, i] = R[i, 0] * acc[k, 0] + R[i, 1] * acc[k, 1] + R[i, 2] * acc[k, 2]
    s = np.zeros(3)
    cnt = 0.0
    lo = 0
    hi = 0
    for k in range(n):
        want_lo = max(0, k - half)
        want_hi = min(n, k + half + 1)
        while hi < want_hi:
            if use[hi]:
                for i in range(3):
                    s[i] += ag[hi, i]
                cnt += 1.0
            hi += 1
        while lo < want_lo:
            if use[lo]:
                for i in range(3):
                    s[i] -= ag[lo, i]
                cnt -= 1.0
            lo += 1
        weight[k] = cnt
        if cnt < 0.5:
            for i in range(3):
                out[k, i] = math.nan
            continue
        _rotmat(qs[k, 0], qs[k, 1], qs[k, 2], qs[k, 3], R)
        m0, m1, m2 = s[0] / cnt, s[1] / cnt, s[2] / cnt
        for i in range(3):
            out[k, i] = R[0, i] * m0 + R[1, i] * m1 + R[2, i] * m2


@pytest.mark.parametrize("half", [0, 1, 20, 100, 5000])
def test_acc_smoothing_in_rings_equals_the_whole_array_form_bit_for_bit(half):
    # a window longer than the recording (5000), none (0), and sparse use with gaps longer than it
    from numba import njit

    whole = njit(fastmath=S.K._FM)(_acc_smooth_whole)
    inp, _, _, _ = simulate(seed=17, duration_s=20.0, rest_s=1.0, rate_rad_s=2.0)
    n = len(inp.acc)
    rng = np.random.default_rng(17)
    use = rng.random(n) > 0.3
    use[500:800] = False
    bias = np.array([0.01, -0.005, 0.008])
    want, want_w = np.empty((n, 3)), np.empty(n)
    whole(inp.gyr, inp.acc, inp.dt_s, bias, use, half, want, want_w)
    got, got_w = np.empty((n, 3)), np.empty(n)
    S.K.acc_smooth_kernel(inp.gyr, inp.acc, inp.dt_s, bias, use, half, got, got_w)
    assert got.tobytes() == want.tobytes() and got_w.tobytes() == want_w.tobytes()
    if half == 100:
        assert np.isnan(got).any() and np.isfinite(got).sum() > 0.9 * got.size  # the gap's middle
    unweighted = np.empty((n, 3))
    S.K.acc_smooth_kernel(inp.gyr, inp.acc, inp.dt_s, bias, use, half, unweighted, np.empty(0))
    assert unweighted.tobytes() == want.tobytes()


def test_fast_acc_smoothing_matches_numpy_reference():
    inp, _, _, _ = simulate(seed=15, duration_s=3.0, rest_s=0.5, rate_rad_s=2.0)
    n = len(inp.acc)
    rng = np.random.default_rng(15)
    use = rng.random(n) > 0.2
    bias = np.array([0.01, -0.005, 0.008])
    half = 20
    out = np.empty((n, 3))
    weight = np.empty(n)
    S.K.acc_smooth_kernel(inp.gyr, inp.acc, inp.dt_s, bias, use, half, out, weight)
    ref = S.smooth_acc_numpy(inp.gyr, inp.acc, inp.dt_s, bias, use, half)
    np.testing.assert_allclose(out, ref, atol=1e-9)
    # gravity is kept and the linear acceleration averages out: the smoothed specific force is
    # much closer to g in direction (known truth) than the raw one
    inp, q, moving, _ = simulate(seed=16, duration_s=12.0, rest_s=2.0, lin_acc_ms2=2.0, acc_noise=0.0)
    n = len(inp.acc)
    sm = S.smooth_acc(inp.gyr, inp.acc, inp.dt_s, ~moving, np.ones(n, dtype=bool), inp.sample_rate_hz, 1.0)
    up_s = quat_rotate(quat_conj(q), np.array([0.0, 0.0, 1.0]))

    def angle_deg(a):
        c = np.einsum("ij,ij->i", a, up_s) / np.linalg.norm(a, axis=1)
        return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))

    rms_raw = np.sqrt(np.mean(angle_deg(inp.acc)[moving] ** 2))
    rms_smoothed = np.sqrt(np.mean(angle_deg(sm)[moving] ** 2))
    # (this simulated linear acceleration is coloured noise, not velocity-bounded, so it averages
    # out only partly; on real motion the gain is larger)
    assert rms_smoothed < 0.6 * rms_raw


def test_fast_rest_detector_matches_numpy_reference():
    inp, _, _, t = simulate(seed=14, duration_s=20.0, rest_s=4.0)
    p = S.SmootherParams()
    fast = S.detect_rest(inp.gyr, inp.acc, inp.sample_rate_hz, p)
    slow = S.detect_rest_numpy(inp.gyr, inp.acc, inp.sample_rate_hz, p)
    # identical but for samples whose statistic sits on a threshold to rounding
    assert np.mean(fast != slow) < 1e-3
    assert fast[t < 3.5].all() and not fast[(t > 6.0) & (t < 14.0)].any()


def test_two_threads_give_the_same_result_as_one(monkeypatch, short_session):
    # the two passes and the two halves of the composition run in threads on long recordings;
    # force that path on the short session and compare with the sequential one
    p = S.SmootherParams()
    monkeypatch.setattr(ST, "_PARALLEL_MIN_SAMPLES", 10**12)
    seq = S.run_smoother(short_session, p)
    seq_f = S.forward_filter(short_session, p)
    monkeypatch.setattr(ST, "_PARALLEL_MIN_SAMPLES", 2)
    assert ST._parallel(len(short_session.time_ns)) == ((os.cpu_count() or 1) >= 2)
    par = S.run_smoother(short_session, p)
    par_f = S.forward_filter(short_session, p)
    for a, b in ((seq, par), (seq_f, par_f)):
        np.testing.assert_array_equal(a.quat, b.quat)
        np.testing.assert_array_equal(a.cov_rad2, b.cov_rad2)
        np.testing.assert_array_equal(a.sigma_deg, b.sigma_deg)
        np.testing.assert_array_equal(a.gyro_bias_rad_s, b.gyro_bias_rad_s)
        for k in a.flags:
            np.testing.assert_array_equal(a.flags[k], b.flags[k])


def test_packed_covariance_round_trip():
    rng = np.random.default_rng(21)
    a = rng.standard_normal((5, 6, 6))
    full = a @ np.transpose(a, (0, 2, 1))
    packed = np.stack([full[:, i, j] for i, j in S.K.TRIU], axis=1)
    np.testing.assert_array_equal(S.unpack_cov(packed), full)
    att = packed[:, SPa._ATT_FROM_PACKED].reshape(5, 3, 3)
    np.testing.assert_array_equal(att, full[:, :3, :3])


def test_sigma_scale_scales_the_uncertainty_only(short_session):
    a = S.run_smoother(short_session, S.SmootherParams(sigma_scale=1.0))
    b = S.run_smoother(short_session, S.SmootherParams(sigma_scale=0.5))
    np.testing.assert_array_equal(a.quat, b.quat)
    np.testing.assert_allclose(b.cov_rad2, 0.25 * a.cov_rad2, rtol=1e-12, atol=0)
    np.testing.assert_allclose(b.sigma_deg, 0.5 * a.sigma_deg, rtol=1e-12, atol=0)
    with pytest.raises(FusionError, match=r"SmootherParams.sigma_scale: invalid parameter; expected > 0"):
        S.SmootherParams(sigma_scale=0.0)


def test_row_helpers_match_numpy():
    rng = np.random.default_rng(22)
    a = rng.standard_normal((50, 3))
    a[[3, 17], [1, 2]] = np.nan
    a[30, 0] = np.inf
    np.testing.assert_array_equal(SP._rows_finite(a), np.isfinite(a).all(axis=1))
    ok = np.isfinite(a).all(axis=1)
    np.testing.assert_allclose(SP._norm3(a)[ok], np.linalg.norm(a, axis=1)[ok], rtol=1e-15)


@pytest.mark.parametrize("smooth_window_s", [0.0, 2.0])
def test_preparation_kernels_match_numpy_references(short_session, smooth_window_s):
    """The fused numba preparation kernels equal their vectorised numpy references."""
    from omotion.fusion import _smoother_kernels as K

    p = dataclasses.replace(S.SmootherParams(), acc_smooth_window_s=smooth_window_s)
    acc = np.array(short_session.acc, dtype=float)
    acc[5] = np.nan  # a NaN sample and a magnetometer gap exercise the invalid branches
    mag = np.array(short_session.mag, dtype=float)
    mag[10:14] = np.nan
    gyr = np.asarray(short_session.gyr, dtype=float)
    n = len(acc)
    fs = short_session.sample_rate_hz
    rng = np.random.default_rng(0)
    rest = rng.random(n) < 0.3
    an = np.linalg.norm(acc, axis=1)
    g = float(np.nanmedian(an))
    with np.errstate(invalid="ignore"):
        raw_reject = np.abs(an - g) > p.acc_reject_ms2
    colour_a = 3.0

    ref_acc, ref_var, ref_rej = SP._acc_var_numpy(acc, gyr, rest, raw_reject, p, g, fs, colour_a)
    acc_out = np.empty_like(acc)
    var = np.empty(n)
    rej = np.empty(n, dtype=np.bool_)
    K.acc_var_kernel(
        acc,
        gyr,
        rest,
        raw_reject,
        smooth_window_s <= 0,
        g,
        max(1, int(round(p.acc_level_window_s * fs))),
        p.acc_noise_ms2**2,
        p.acc_motion_ms2**2,
        p.acc_lever_arm_m,
        colour_a,
        p.acc_dev_scale_ms2,
        p.acc_reject_ms2,
        acc_out,
        var,
        rej,
        np.empty(n + 1),
    )
    np.testing.assert_array_equal(acc_out, ref_acc)
    np.testing.assert_array_equal(rej, ref_rej)
    np.testing.assert_array_equal(np.isinf(var), np.isinf(ref_var))
    fin = np.isfinite(ref_var)
    assert fin.sum() > n // 4  # both branches (used and rejected samples) are exercised
    assert (~fin).sum() > 10
    np.testing.assert_allclose(var[fin], ref_var[fin], rtol=1e-12)

    mn_ref, dip_ref, valid_ref = SP._mag_ref_numpy(acc, mag)
    mn, dip, valid = np.empty(n), np.empty(n), np.empty(n, dtype=np.bool_)
    K.mag_ref_kernel(acc, mag, mn, dip, valid)
    np.testing.assert_array_equal(valid, valid_ref)
    assert (~valid).sum() >= 5
    np.testing.assert_allclose(mn[valid], mn_ref[valid], rtol=1e-14)
    np.testing.assert_allclose(dip[valid], dip_ref[valid], atol=1e-10)


def test_update_epochs_match_the_per_sample_filter():
    # 0.1 s epochs (10 samples at 100 Hz) against updates at every sample, on a session with a
    # disturbance and a tap: the estimates agree to a small fraction of their error (measured:
    # 0.0007° RMS, 0.002° max, against a 0.65° error), the flags are the same (per sample either way)
    inp, q, moving, _ = simulate(seed=4, **DISTURBED)
    per_sample = S.run_smoother(inp, S.SmootherParams(update_period_s=0.0))
    epochs = S.run_smoother(inp, S.SmootherParams(update_period_s=0.1))
    assert S.prepare(inp, S.SmootherParams(update_period_s=0.1)).epoch == 10
    assert S.prepare(inp, S.SmootherParams(update_period_s=0.0)).epoch == 1
    diff = orientation_errors_deg(epochs.quat, per_sample.quat)["total"]
    err = rmse(per_sample, q, moving)["total"]
    assert np.sqrt(np.mean(diff**2)) < 0.01 * err and diff.max() < 0.02, (np.sqrt(np.mean(diff**2)), err)
    assert abs(rmse(epochs, q, moving)["total"] - err) < 0.01
    for k in per_sample.flags:
        assert (per_sample.flags[k] == epochs.flags[k]).mean() > 0.999, k
    np.testing.assert_allclose(epochs.sigma_deg, per_sample.sigma_deg, rtol=0.1)


def _all_arrays(o):
    out = {"quat": o.quat, "euler_deg": o.euler_deg, "sigma_deg": o.sigma_deg, "cov_rad2": o.cov_rad2}
    out["gyro_bias_rad_s"] = o.gyro_bias_rad_s
    out.update({f"flags.{k}": v for k, v in o.flags.items()})
    out.update({f"diagnostics.{k}": v for k, v in o.diagnostics.items()})
    return out


@pytest.mark.parametrize("chunk_epochs", [1, 7])
def test_chunked_and_spilled_passes_equal_the_in_memory_run(
    monkeypatch, tmp_path, short_session, chunk_epochs
):
    # bounded memory (issue 15 item 1): the forward and backward kernels run over chunks of epochs
    # with the state handed over, and the per-epoch records go to a memory-mapped temp file whose
    # pages are released after each chunk; the result is the same bit for bit, the file is gone
    p = S.SmootherParams()
    want = {"smoother": S.run_smoother(short_session, p), "ekf": S.forward_filter(short_session, p)}
    monkeypatch.setattr(SPa, "CHUNK_EPOCHS", chunk_epochs)
    monkeypatch.setattr(SPs, "SPILL_BYTES", 0)
    monkeypatch.setattr(SPs, "SPILL_DIR", str(tmp_path))
    fw = S._forward_arrays(S.prepare(short_session, p), S._STORE_COV_DTYPE)
    assert fw["records"].spilled and isinstance(fw["gain"].base, mmap.mmap)
    assert len(fw["qe"]) > 5 * chunk_epochs
    del fw
    got = {"smoother": S.run_smoother(short_session, p), "ekf": S.forward_filter(short_session, p)}
    for name in want:
        a, b = _all_arrays(want[name]), _all_arrays(got[name])
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(b[k], a[k], err_msg=f"{name}: {k}")
    assert list(tmp_path.iterdir()) == []  # unlinked at creation: nothing left behind
