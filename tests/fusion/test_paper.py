"""The paper's method: fast path vs the filterpy reference, the model's interpretation, Table I."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omotion.conventions import orientation_errors_deg, quat_from_euler, quat_mul
from omotion.errors import FusionError
from omotion.fusion import api, paper
from omotion.fusion.base import params_from_dict
from omotion.fusion.paper import pipeline as paper_pipeline

from .conftest import make_recording, rotation_about, smooth_step, static


def _compare(fast, ref, tol=1e-9):
    np.testing.assert_allclose(fast.quat, ref.quat, atol=tol, rtol=0)
    np.testing.assert_allclose(fast.sigma_deg, ref.sigma_deg, atol=tol, rtol=1e-9, equal_nan=True)
    np.testing.assert_allclose(fast.gyro_bias_rad_s, ref.gyro_bias_rad_s, atol=tol, rtol=0)
    np.testing.assert_allclose(fast.cov_rad2, ref.cov_rad2, atol=1e-12, rtol=1e-9, equal_nan=True)
    for k in (
        "acc_filtered_mps2",
        "gyr_filtered_rad_s",
        "acc_error_var_mps2_2",
        "euler_rate_rad_s",
        "angle_innovation_rad",
    ):
        np.testing.assert_allclose(
            fast.diagnostics[k], ref.diagnostics[k], atol=tol, rtol=0, equal_nan=True, err_msg=k
        )
    for k in ("singular_zone", "acc_rejected", "mag_disturbed"):
        assert np.array_equal(fast.flags[k], ref.flags[k]), k


def _hard_case(seed=1, with_mag=True):
    """Turn through pitch 90°, a linear-acceleration burst, a magnetometer at half rate, dt jitter."""
    rec = rotation_about(
        1,
        np.pi,
        rate_hz=100.0,
        hold_s=1.0,
        turn_s=2.0,
        acc_noise=0.02,
        gyr_noise=0.002,
        mag_noise=0.3,
        seed=seed,
        with_mag=with_mag,
        gyr_bias=(0.01, -0.005, 0.003),
    )
    acc = rec.acc.copy()
    acc[50:60] *= 1.4  # |a| ≈ 1.4 g: rejected by the acc gate
    rng = np.random.default_rng(seed)
    t = rec.time_ns + rng.integers(-200_000, 200_000, len(rec))  # ±0.2 ms jitter: no steady state
    t[0] = rec.time_ns[0]
    mag = None
    if with_mag:
        mag = rec.mag.copy()
        mag[1::2] = np.nan
        mag[200:230] *= 1.5  # a disturbance: norm +50 %
    return dataclasses.replace(rec, time_ns=t, acc=acc, mag=mag)


@pytest.mark.parametrize("with_mag,gate", [(True, None), (False, None), (True, 3.0)])
def test_fast_path_equals_filterpy_reference_on_hard_input(with_mag, gate):
    rec = _hard_case(with_mag=with_mag)
    if gate is not None:  # a tilt outlier the norm gate cannot see: acc turned by 40°, |a| kept
        from omotion.conventions import quat_from_rotvec, quat_rotate

        acc = rec.acc.copy()
        acc[100:110] = quat_rotate(quat_from_rotvec(np.array([np.deg2rad(40.0), 0, 0])), acc[100:110])
        rec = dataclasses.replace(rec, acc=acc)
    inp = api.prepare_inputs(rec)
    p = api.filter_params("paper")
    if gate is None:
        p = dataclasses.replace(p, gate_sigma=float("inf"))  # the gate off
    else:
        p = dataclasses.replace(p, gate_sigma=gate, gate_recovery_s=0.2, tilt_noise_deg=1.0)
    fast = paper.run_paper(inp, p)
    ref = paper.run_reference(inp, p)
    _compare(fast, ref)
    assert np.array_equal(fast.flags["innovation_rejected"], ref.flags["innovation_rejected"])
    assert fast.flags["innovation_rejected"].any() == (gate is not None)
    assert fast.flags["singular_zone"].any() and fast.flags["acc_rejected"][50:60].all()
    if with_mag:
        assert fast.flags["mag_disturbed"][200:230:2].all()


def test_fast_path_equals_reference_in_steady_state():
    # regular timestamps: the fast path reuses its converged gain; still equal to the reference.
    # (A faster bias walk makes the covariance converge within this short recording.)
    rec = rotation_about(
        2, 2.0, hold_s=15.0, turn_s=2.0, acc_noise=0.02, gyr_noise=0.002, mag_noise=0.3, seed=2
    )
    inp = api.prepare_inputs(rec)
    p = dataclasses.replace(api.filter_params("paper"), bias_walk_rad_s_sqrt_s=0.03)
    fast, state = paper.run_paper_online(inp, p)
    assert (state.meta[:, 0] == 1.0).all(), "steady state never reached: the shortcut was not exercised"
    _compare(fast, paper.run_reference(inp, p))


def test_stage1_error_variance_reaches_the_riccati_steady_state():
    rec = static([1.0, 0, 0, 0], n=800, acc_noise=0.05, gyr_noise=0.01, mag_noise=0.3, seed=5)
    p = api.filter_params("paper")
    o = api.fuse(rec, None, "paper")
    dt = 0.01
    for key, r, q in (
        ("acc_error_var_mps2_2", p.acc_noise_mps2**2, p.acc_process_mps2_sqrt_s**2 * dt),
        ("gyr_error_var_rad2_s2", p.gyr_noise_rad_s**2, p.gyr_process_rad_s_sqrt_s**2 * dt),
    ):
        prior = (q + np.sqrt(q * q + 4 * q * r)) / 2
        post = prior * r / (prior + r)
        assert o.diagnostics[key][-1] == pytest.approx(post, rel=1e-9), key
    raw_sd = rec.acc[100:, 0].std()
    filt_sd = o.diagnostics["acc_filtered_mps2"][100:, 0].std()
    assert filt_sd < 0.8 * raw_sd  # the noise filtering does filter
    inn = o.diagnostics["acc_innovation_mps2"][100:, 0]
    assert abs(inn.mean()) < 0.01


def test_bias_state_converges_to_the_simulated_gyro_bias():
    bias = np.array([0.012, -0.02, 0.008])
    q0 = quat_from_euler(0.05, -0.03, 0.7)
    rec = static(q0, n=6000, acc_noise=0.02, gyr_noise=0.002, mag_noise=0.3, gyr_bias=bias, seed=6)
    o = api.fuse(rec, None, "paper")
    est = o.gyro_bias_rad_s[-500:].mean(axis=0)
    np.testing.assert_allclose(est, bias, atol=1e-3)
    assert np.abs(o.gyro_bias_rad_s[0]).max() < 1e-9  # started at 0: it was learnt, not given


def test_calibration_gyro_bias_is_removed_before_the_filter():
    from omotion.records import Calibration, GateResult

    bias = np.array([0.012, -0.02, 0.008])
    rec = static(
        [1.0, 0, 0, 0], n=3000, acc_noise=0.02, gyr_noise=0.002, mag_noise=0.3, gyr_bias=bias, seed=7
    )
    cal = Calibration(
        mag=None, gyro_bias_rad_s=bias, gate=GateResult("pass"), device={"serial": rec.info.serial}
    )
    o = api.fuse(rec, cal, "paper")
    assert np.abs(o.gyro_bias_rad_s[-300:].mean(axis=0)).max() < 1e-3


def test_heading_wraps_across_plus_minus_180():
    start = quat_from_euler(0.0, 0.0, np.deg2rad(165.0))
    rec = rotation_about(
        2, np.deg2rad(40.0), start=start, acc_noise=0.01, gyr_noise=0.001, mag_noise=0.2, seed=8
    )
    o = api.fuse(rec, None, "paper")
    e = orientation_errors_deg(o.quat, rec.truth.quat)["total"]
    assert e.max() < 2.0
    yaw = o.euler_deg[:, 2]
    assert yaw.min() >= -180.0 and yaw.max() < 180.0
    assert yaw[0] == pytest.approx(165.0, abs=1.0) and yaw[-1] == pytest.approx(-155.0, abs=1.0)


def test_pitch_through_90_is_flagged_and_tracked():
    rec = rotation_about(1, np.deg2rad(120.0), acc_noise=0.01, gyr_noise=0.001, mag_noise=0.2, seed=9)
    o = api.fuse(rec, None, "paper")
    sing = o.flags["singular_zone"]
    eul = o.flags["euler_singular"]
    assert sing.any() and eul.any() and not sing[:150].any() and not sing[-150:].any()
    e = orientation_errors_deg(o.quat, rec.truth.quat)["total"]
    assert e[-50:].mean() < 1.5


def test_table1_protocol_yaw_within_target_at_30_60_70():
    """Small seeded Table I cases (6 s holds): |yaw error| ≤ 0.25° at 30/60/70°, no blow-up at 80/85°."""
    from omotion import evaluation as bench

    for seed in (0, 1, 2):
        _, rows = bench.table1(["paper"], seed=seed, hold_s=6.0)
        by_pitch = {r.pitch_deg: r for r in rows}
        for pitch in (30.0, 60.0, 70.0):
            assert abs(by_pitch[pitch].yaw_error_deg) <= 0.25, (seed, pitch, by_pitch[pitch].yaw_error_deg)
            assert by_pitch[pitch].paper_method_deg is not None
        for pitch in (80.0, 85.0):
            assert abs(by_pitch[pitch].yaw_error_deg) <= 1.0, (seed, pitch, by_pitch[pitch].yaw_error_deg)


def test_sigma_is_honest_on_a_simulated_motion():
    # slow wobble about all axes; the reported 2σ covers most of the true error
    n = 3000
    t = np.arange(n) / 100.0
    r, p, y = 0.3 * np.sin(0.7 * t), 0.25 * np.sin(0.5 * t + 1), 0.8 * np.sin(0.2 * t)
    q = quat_from_euler(r, p, y)
    # body rates by finite differences of q (q' ≈ q ⊗ exp(ω dt / 2))
    dq = quat_mul(np.concatenate([q[:1], q[:-1]]) * [1, -1, -1, -1], q)
    w = 2.0 * dq[:, 1:] * 100.0
    rec = make_recording(q, w, 100.0, acc_noise=0.02, gyr_noise=0.002, mag_noise=0.3, seed=11)
    o = api.fuse(rec, None, "paper")
    from omotion.fusion.metrics import summarize_errors

    s = summarize_errors(o, rec.truth.quat)
    assert s.total_rmse_deg < 1.5
    assert s.coverage_2sigma_pct > 80.0


def test_bad_params_are_refused_with_their_name():
    with pytest.raises(FusionError, match=r"paper.tilt_noise_deg.*positive"):
        paper.PaperParams(tilt_noise_deg=-1.0)
    with pytest.raises(FusionError, match="singular_pitch_deg"):
        paper.PaperParams(noise_scaling_pitch_deg=80.0, singular_pitch_deg=70.0)
    with pytest.raises(FusionError, match="unknown parameter.*tilt_noise"):
        params_from_dict(paper.PaperParams, {"tilt_noise": 1.0})


def test_smooth_step_helper_is_a_ramp():
    s, ds = smooth_step(np.array([0.0, 1.0, 1.5, 2.0, 3.0]), 1.0, 2.0)
    np.testing.assert_allclose(s, [0, 0, 0.5, 1, 1])
    assert ds[2] > 0 and ds[0] == 0


def test_fast_atan2_matches_numpy_over_all_quadrants_and_scales():
    rng = np.random.default_rng(21)
    n = 200_000
    y = rng.normal(size=n) * 10.0 ** rng.uniform(-12, 12, n)
    x = rng.normal(size=n) * 10.0 ** rng.uniform(-12, 12, n)
    special_y = np.array([0.0, 1.0, -1.0, 0.0, 2.0, -2.0, 1.0, 1.0, -3.0, np.nan, 1.0])
    special_x = np.array([0.0, 0.0, 0.0, 1.0, -2.0, -2.0, 1.0 + 1e-15, np.tan(np.pi / 8), 3.0, 1.0, np.nan])
    y, x = np.concatenate([y, special_y]), np.concatenate([x, special_x])
    got = np.array([paper.fast_atan2(a, b) for a, b in zip(y[:2000], x[:2000], strict=True)])
    got = np.concatenate([got, _atan2_batch(y[2000:], x[2000:])])
    want = np.arctan2(y, x)
    assert np.array_equal(np.isnan(got), np.isnan(want))
    ok = ~np.isnan(want)
    assert np.abs(got[ok] - want[ok]).max() <= 1e-15
    assert got[ok].min() >= -np.pi and got[ok].max() <= np.pi


def _atan2_batch(y, x):
    import numba as nb

    @nb.njit
    def run(y, x):
        out = np.empty(len(y))
        for i in range(len(y)):
            out[i] = paper.fast_atan2(y[i], x[i])
        return out

    return run(y, x)


@pytest.mark.parametrize("threads", [False, True])
def test_chunked_pipeline_equals_the_reference(monkeypatch, threads):
    # chunks much shorter than the recording, not dividing it: state carried over chunk boundaries,
    # stage 1 / outputs in the worker thread or not; bit-identical either way, equal to the reference
    rec = _hard_case(seed=3)
    inp = api.prepare_inputs(rec)
    p = dataclasses.replace(api.filter_params("paper"), gate_sigma=3.0, gate_recovery_s=0.2)
    whole = paper.run_paper(inp, p)
    monkeypatch.setattr(paper_pipeline, "PIPELINE_CHUNK", 37)
    monkeypatch.setattr(paper_pipeline, "PIPELINE_THREADS", threads)
    chunked = paper.run_paper(inp, p)
    assert len(inp.time_ns) > 5 * 37
    for a, b in (
        (chunked.quat, whole.quat),
        (chunked.cov_rad2, whole.cov_rad2),
        (chunked.euler_deg, whole.euler_deg),
        (chunked.sigma_deg, whole.sigma_deg),
    ):
        assert np.array_equal(a, b, equal_nan=True)
    for k in whole.diagnostics:
        assert np.array_equal(chunked.diagnostics[k], whole.diagnostics[k], equal_nan=True), k
    for k in whole.flags:
        assert np.array_equal(chunked.flags[k], whole.flags[k]), k
    _compare(chunked, paper.run_reference(inp, p))


def test_split_run_across_chunks_continues_exactly(monkeypatch):
    rec = _hard_case(seed=4)
    inp = api.prepare_inputs(rec)
    p = api.filter_params("paper")
    monkeypatch.setattr(paper_pipeline, "PIPELINE_CHUNK", 64)
    monkeypatch.setattr(paper_pipeline, "PIPELINE_THREADS", True)
    whole = paper.run_paper(inp, p)
    k = 333
    first = dataclasses.replace(
        inp, time_ns=inp.time_ns[:k], acc=inp.acc[:k], gyr=inp.gyr[:k], mag=inp.mag[:k], dt_s=inp.dt_s[:k]
    )
    second = dataclasses.replace(
        inp, time_ns=inp.time_ns[k:], acc=inp.acc[k:], gyr=inp.gyr[k:], mag=inp.mag[k:], dt_s=inp.dt_s[k:]
    )
    o1, st = paper.run_paper_online(first, p)
    o2, _ = paper.run_paper_online(second, p, st)
    np.testing.assert_allclose(np.concatenate([o1.quat, o2.quat]), whole.quat, atol=1e-12, rtol=0)
    np.testing.assert_allclose(
        np.concatenate([o1.sigma_deg, o2.sigma_deg]), whole.sigma_deg, atol=1e-12, rtol=0
    )


def _run_small_pipelined(queue):  # in a forked child: the parent's worker thread does not exist here
    rec = _hard_case(seed=5)
    o = paper.run_paper(api.prepare_inputs(rec), api.filter_params("paper"))
    queue.put(float(np.abs(o.quat).sum()))


def test_pipeline_works_in_a_forked_child(monkeypatch):
    import multiprocessing

    monkeypatch.setattr(paper_pipeline, "PIPELINE_CHUNK", 50)
    monkeypatch.setattr(paper_pipeline, "PIPELINE_THREADS", True)
    paper.run_paper(api.prepare_inputs(_hard_case(seed=5)), api.filter_params("paper"))  # parent pool
    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue()
    child = ctx.Process(target=_run_small_pipelined, args=(q,))
    child.start()
    child.join(60)
    if child.is_alive():
        child.kill()
        pytest.fail("the pipelined fast path hung in a forked child")
    assert child.exitcode == 0 and q.get(timeout=5) > 0


@pytest.mark.dataset
@pytest.mark.parametrize("trial", ["16_undisturbed_fast_translation_B", "33_disturbed_attached_magnet_2cm"])
def test_fast_path_equals_reference_on_real_broad_data(trial, monkeypatch):
    # real sensor data through the gates (fast translation: innovation and acc-norm rejections;
    # an attached magnet: field-norm rejections), 4000 samples, chunked in the worker thread
    import os
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    data = Path(os.environ.get("OMOTION_DATA") or root / ".." / "shared" / "data")
    path = data / "broad" / "data_hdf5" / f"{trial}.hdf5"
    if not path.is_file():
        pytest.skip(f"BROAD trial not found at {path}: dataset tests skipped")
    from omotion.evaluation.speed import _head
    from omotion.ingest.broad import read_broad

    rec = _head(read_broad(path), 4000)
    inp = api.prepare_inputs(rec, None)
    p = api.filter_params("paper")
    ref = paper.run_reference(inp, p)
    monkeypatch.setattr(paper_pipeline, "PIPELINE_CHUNK", 512)
    monkeypatch.setattr(paper_pipeline, "PIPELINE_THREADS", True)
    fast = paper.run_paper(inp, p)
    _compare(fast, ref)
    assert np.array_equal(fast.flags["innovation_rejected"], ref.flags["innovation_rejected"])
    flagged = fast.flags["innovation_rejected"] | fast.flags["acc_rejected"] | fast.flags["mag_disturbed"]
    assert flagged.any()


def test_table1_end_to_end_runs_the_whole_pipeline():
    """The end-to-end Table I (every sensor error left in, calibrated by omotion): one row per
    filter and level, the calibration really fitted (magnetometer and accelerometer), errors that
    grow towards 90° pitch as the tilt-compensation equations predict.
    """
    from omotion import evaluation as bench

    cal, rows = bench.table1_end_to_end(["smoother", "paper"], seed=0, hold_s=8.0)
    assert cal.mag is not None and cal.mag.method == "ellipsoid" and cal.acc is not None
    assert len(rows) == 2 * 6 and {r.filter for r in rows} == {"smoother", "paper"}
    err = {(r.filter, r.pitch_deg): abs(r.yaw_error_deg) for r in rows}
    for f in ("smoother", "paper"):
        assert err[(f, 30.0)] < 1.5 and err[(f, 89.0)] > err[(f, 60.0)]
