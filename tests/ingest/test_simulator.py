"""The session simulator: determinism, physical consistency of its truth, and its sensor errors."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from omotion.conventions import (
    STANDARD_GRAVITY,
    quat_angle,
    quat_conj,
    quat_from_rotvec,
    quat_mul,
    quat_to_euler,
    wxyz_to_xyzw,
)
from omotion.errors import ConfigError, IngestError, OutputExistsError
from omotion.ingest import sim_motions
from omotion.ingest.simulator import (
    MOTIONS,
    MagDisturbance,
    SensorModel,
    disturbance_mask,
    load_truth,
    load_truth_arrays,
    paper_protocol_schedule,
    save_truth,
    simulate,
    truth_path,
)

IDEAL = SensorModel.ideal()


def integrate_gyro(q0: np.ndarray, gyr: np.ndarray, dt: float) -> np.ndarray:
    """Slow reference: per-sample quaternion integration of sensor-frame rates (trapezoid + coning term)."""
    out = np.empty((len(gyr), 4))
    q = np.asarray(q0, dtype=float)
    out[0] = q
    for i in range(len(gyr) - 1):
        w = 0.5 * (gyr[i] + gyr[i + 1]) + dt / 12.0 * np.cross(gyr[i], gyr[i + 1])
        q = quat_mul(q, quat_from_rotvec(w * dt))
        out[i + 1] = q
    return out


def max_angle_deg(q1: np.ndarray, q2: np.ndarray) -> float:
    return float(np.rad2deg(quat_angle(quat_mul(quat_conj(q1), q2))).max())


def scipy_rotation(q_wxyz: np.ndarray) -> Rotation:
    return Rotation.from_quat(wxyz_to_xyzw(q_wxyz))


# --------------------------------------------------------------------------------------------------
# determinism
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("motion", sorted(MOTIONS))
def test_same_seed_gives_identical_output(motion):
    a = simulate(motion, seed=7, duration_s=20.0 if motion != "paper-protocol" else None)
    b = simulate(motion, seed=7, duration_s=20.0 if motion != "paper-protocol" else None)
    for name in ("time_ns", "acc", "gyr", "mag"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    assert a.truth.quat.tobytes() == b.truth.quat.tobytes()
    assert json.dumps(a.truth.params, sort_keys=True) == json.dumps(b.truth.params, sort_keys=True)
    c = simulate(motion, seed=8, duration_s=20.0 if motion != "paper-protocol" else None)
    assert not np.array_equal(a.acc, c.acc)


def test_random_streams_are_independent_per_component():
    base = simulate("figure8", seed=3, duration_s=20.0)
    lossy = simulate("figure8", seed=3, duration_s=20.0,
                     sensor=dataclasses.replace(SensorModel.typical(), drop_rate=0.05))
    assert len(lossy) < len(base)
    keep = np.isin(base.time_ns, lossy.time_ns)
    # dropping samples does not change the noise, biases or iron of the samples that remain
    np.testing.assert_array_equal(base.acc[keep], lossy.acc)
    np.testing.assert_array_equal(base.mag[keep], lossy.mag)


def test_truth_sidecar_is_byte_reproducible(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    p1 = save_truth(simulate("knee-flexion", seed=2, duration_s=20.0), tmp_path / "a" / "S.txt")
    p2 = save_truth(simulate("knee-flexion", seed=2, duration_s=20.0), tmp_path / "b" / "S.txt")
    assert p1.name == "S.truth.npz"
    assert p1.read_bytes() == p2.read_bytes()


# --------------------------------------------------------------------------------------------------
# truth consistency: gyro, accelerometer, magnetometer
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("motion", ["slow-rotation", "fast-rotation", "figure8", "knee-flexion", "arm-raise",
                                    "jog", "static", "paper-protocol"])
def test_integrated_ideal_gyro_reproduces_truth(motion):
    rec = simulate(motion, seed=1, sensor=IDEAL, duration_s=30.0 if motion != "paper-protocol" else None)
    q_int = integrate_gyro(rec.truth.quat[0], rec.gyr, 1.0 / 100.0)
    assert max_angle_deg(q_int, rec.truth.quat) < 0.05


def test_gyro_integration_error_converges_with_rate():
    errs = []
    for rate in (100.0, 400.0):
        rec = simulate("fast-rotation", seed=1, sensor=IDEAL, sample_rate_hz=rate, duration_s=15.0)
        errs.append(max_angle_deg(integrate_gyro(rec.truth.quat[0], rec.gyr, 1.0 / rate), rec.truth.quat))
    # second-order integration of the instantaneous rate: the error falls ~16× for a 4× rate
    assert errs[1] < errs[0] / 8.0
    assert errs[0] > 0.0


def test_keyframe_rate_matches_finite_difference_reference():
    traj, _ = sim_motions.build_fast_rotation(30.0, np.random.default_rng(0))
    t = np.linspace(0.0, 30.0, 7001)
    exact = traj.omega_body(t)
    fd = sim_motions.omega_body_fd(traj.quat, t, 1e-5)
    assert np.abs(exact).max() > 5.0  # a fast motion indeed
    np.testing.assert_allclose(fd, exact, atol=1e-6)


def test_lever_arm_acceleration_matches_rigid_body_formula():
    traj, params = sim_motions.build_knee_flexion(30.0, np.random.default_rng(4))
    t = np.linspace(0.0, 30.0, 3001)
    r = np.asarray(params["lever_m"])
    w = traj.omega_body(t)
    h = 1e-5
    dw = (traj.omega_body(t + h) - traj.omega_body(t - h)) / (2 * h)
    expected_body = np.cross(dw, r) + np.cross(w, np.cross(w, r))
    expected = scipy_rotation(traj.quat(t)).apply(expected_body)
    got = traj.linear_acc(t)
    assert np.abs(got).max() > 0.5
    np.testing.assert_allclose(got, expected, atol=1e-4)


def test_static_poses_read_gravity_on_the_up_axis():
    rec = simulate("static", seed=5, sensor=IDEAL)
    t = rec.t_s
    mp = rec.truth.params["motion_params"]
    yaw = np.deg2rad(mp["heading_deg"])
    assert len(mp["holds"]) == 6
    for hold in mp["holds"]:
        m = (t > hold["start_s"] + 0.01) & (t < hold["stop_s"] - 0.01)
        rot = Rotation.from_euler("ZYX", [yaw, np.deg2rad(hold["pitch_deg"]), np.deg2rad(hold["roll_deg"])])
        expected = rot.inv().apply([0.0, 0.0, STANDARD_GRAVITY])
        np.testing.assert_allclose(rec.acc[m], np.broadcast_to(expected, rec.acc[m].shape), atol=1e-9)
        np.testing.assert_allclose(rec.gyr[m], 0.0, atol=1e-12)
        assert not rec.truth.movement[m].any()
    # the six poses put each axis up once and down once
    ups = {tuple(np.round(rec.acc[(t > h["start_s"] + 1) & (t < h["stop_s"] - 1)].mean(0) / STANDARD_GRAVITY))
           for h in mp["holds"]}
    assert ups == {(0, 0, 1), (0, 0, -1), (0, 1, 0), (0, -1, 0), (1, 0, 0), (-1, 0, 0)}


def test_ideal_magnetometer_norm_and_dip():
    rec = simulate("slow-rotation", seed=2, sensor=IDEAL, field_ut=51.5, dip_deg=57.0, linear_acc=False)
    np.testing.assert_allclose(np.linalg.norm(rec.mag, axis=1), 51.5, rtol=1e-12)
    up = rec.acc / np.linalg.norm(rec.acc, axis=1, keepdims=True)
    dip = np.rad2deg(-np.arcsin(np.sum(up * rec.mag, axis=1) / 51.5))
    np.testing.assert_allclose(dip, 57.0, atol=1e-9)
    # and the horizontal component points north in the truth frame
    m_earth = scipy_rotation(rec.truth.quat).apply(rec.mag)
    np.testing.assert_allclose(m_earth[:, 0], 0.0, atol=1e-9)
    assert (m_earth[:, 1] > 0).all()


def test_acc_without_linear_acc_is_gravity_only():
    rec = simulate("jog", seed=1, sensor=IDEAL, linear_acc=False, duration_s=20.0)
    np.testing.assert_allclose(np.linalg.norm(rec.acc, axis=1), STANDARD_GRAVITY, rtol=1e-12)
    strong = simulate("jog", seed=1, sensor=IDEAL, duration_s=20.0)
    assert np.linalg.norm(strong.acc, axis=1).max() > 1.8 * STANDARD_GRAVITY


def test_figure8_covers_most_directions():
    k = np.arange(500) + 0.5
    polar = np.arccos(1 - 2 * k / 500)
    azim = np.pi * (1 + 5**0.5) * k
    dirs = np.stack([np.cos(azim) * np.sin(polar), np.sin(azim) * np.sin(polar), np.cos(polar)], axis=1)
    for seed in (0, 1):
        rec = simulate("figure8", seed=seed, sensor=IDEAL)
        m = rec.mag / np.linalg.norm(rec.mag, axis=1, keepdims=True)
        gap = np.rad2deg(np.arccos(np.clip((dirs @ m.T).max(axis=1), -1, 1)))
        assert (gap < 20.0).mean() > 0.85, seed


# --------------------------------------------------------------------------------------------------
# sensor errors applied
# --------------------------------------------------------------------------------------------------


def test_hard_and_soft_iron_are_applied_as_documented():
    h = (30.0, -20.0, 10.0)
    s = ((1.05, 0.02, 0.0), (0.02, 0.97, 0.01), (0.0, 0.01, 1.0))
    rec = simulate("figure8", seed=4, sensor=SensorModel(hard_iron_ut=h, soft_iron=s), field_ut=48.0)
    p = rec.truth.params
    np.testing.assert_allclose(p["hard_iron_ut"], h)
    np.testing.assert_allclose(p["mag_offset_ut"], h)
    np.testing.assert_allclose(np.asarray(p["mag_fitting"]) @ np.asarray(s), np.eye(3), atol=1e-12)
    # the calibration model M = FITTING·(m − OFFSET) gives back the constant field
    cal = (rec.mag - np.asarray(p["mag_offset_ut"])) @ np.asarray(p["mag_fitting"]).T
    np.testing.assert_allclose(np.linalg.norm(cal, axis=1), 48.0, rtol=1e-12)
    # the sweep's centre is shifted by h (a sphere fit of the hard-iron-only case)
    rec_h = simulate("figure8", seed=4, sensor=SensorModel(hard_iron_ut=h))
    a = np.column_stack([2 * rec_h.mag, np.ones(len(rec_h))])
    centre = np.linalg.lstsq(a, np.sum(rec_h.mag**2, axis=1), rcond=None)[0][:3]
    np.testing.assert_allclose(centre, h, atol=1e-6)
    midrange = 0.5 * (rec_h.mag.max(axis=0) + rec_h.mag.min(axis=0))
    np.testing.assert_allclose(midrange, h, atol=3.0)


def test_typical_sensor_draws_plausible_iron_and_biases():
    rec = simulate("rest", seed=11, duration_s=30.0)
    p = rec.truth.params
    assert 0.0 < np.linalg.norm(p["hard_iron_ut"]) < 150.0
    s = np.asarray(p["soft_iron"])
    np.testing.assert_allclose(s, s.T)
    assert 0.0 < np.abs(s - np.eye(3)).max() < 0.2
    # at rest the gyro reads its bias (noise averages out)
    np.testing.assert_allclose(rec.gyr.mean(axis=0), p["gyr_bias_mean_rad_s"], atol=5e-4)
    assert np.linalg.norm(p["gyr_bias_rad_s"]) > 1e-4


def test_gyro_bias_random_walk_has_the_stated_density():
    walk, dur = 1e-3, 100.0
    sensor = SensorModel(gyr_bias_walk_rad_s2=walk)
    z = []
    for seed in range(12):
        p = simulate("rest", seed=seed, duration_s=dur, sensor=sensor).truth.params
        change = np.asarray(p["gyr_bias_final_rad_s"]) - np.asarray(p["gyr_bias_rad_s"])
        z.extend(change / (walk * np.sqrt(dur)))
    assert 0.6 < np.std(z) < 1.5


def test_scale_and_misalignment_matrix_applied():
    sensor = SensorModel(gyr_scale=0.02, acc_scale=0.02, misalignment_rad=0.01)
    rec = simulate("slow-rotation", seed=3, sensor=sensor, linear_acc=False)
    ideal = simulate("slow-rotation", seed=3, sensor=IDEAL, linear_acc=False)
    np.testing.assert_allclose(rec.gyr, ideal.gyr @ np.asarray(rec.truth.params["gyr_matrix"]).T, atol=1e-12)
    np.testing.assert_allclose(rec.acc, ideal.acc @ np.asarray(rec.truth.params["acc_matrix"]).T, atol=1e-12)
    assert not np.allclose(rec.truth.params["gyr_matrix"], np.eye(3), atol=1e-3)


def test_noise_levels_match_the_model():
    sensor = SensorModel(acc_noise_mps2=0.03, gyr_noise_rad_s=0.002, mag_noise_ut=0.5)
    rec = simulate("rest", seed=0, duration_s=60.0, sensor=sensor)
    assert rec.acc.std(axis=0) == pytest.approx([0.03] * 3, rel=0.05)
    assert rec.gyr.std(axis=0) == pytest.approx([0.002] * 3, rel=0.05)
    assert rec.mag.std(axis=0) == pytest.approx([0.5] * 3, rel=0.05)


def test_saturation_clips_at_the_range():
    limit = 3.0
    rec = simulate("fast-rotation", seed=1, sensor=SensorModel(gyr_range_rad_s=limit))
    free = simulate("fast-rotation", seed=1, sensor=IDEAL)
    assert np.abs(rec.gyr).max() == limit
    n_hit = int((np.abs(free.gyr) >= limit).any(axis=1).sum())
    assert rec.truth.params["saturated_samples"]["gyr"] == n_hit > 0
    inside = np.abs(free.gyr) < limit
    np.testing.assert_array_equal(rec.gyr[inside], free.gyr[inside])
    jog = simulate("jog", seed=1, sensor=SensorModel(acc_range_mps2=2 * STANDARD_GRAVITY), duration_s=20.0)
    assert np.abs(jog.acc).max() == 2 * STANDARD_GRAVITY
    assert jog.truth.params["saturated_samples"]["acc"] > 0


def test_dropped_samples_leave_time_gaps():
    rec = simulate("knee-flexion", seed=6, sensor=SensorModel(drop_rate=0.01))
    full = 6000
    dropped = rec.truth.params["dropped_count"]
    assert 20 < dropped < 100
    assert len(rec) == full - dropped == len(rec.truth.quat) == len(rec.truth.movement)
    gaps = np.diff(rec.time_ns) // 10_000_000
    assert set(np.unique(gaps)) <= {1, 2, 3, 4}
    assert int((gaps - 1).sum()) == dropped
    dropped_t = np.asarray(rec.truth.params["dropped_times_s"])
    assert not np.isin(np.round(dropped_t * 1e9).astype(np.int64), rec.time_ns - rec.info.start_time_ns).any()


def test_lower_magnetometer_rate_leaves_nan_rows():
    rec = simulate("figure8", seed=1, mag_rate_hz=25.0, duration_s=20.0)
    finite = np.isfinite(rec.mag).all(axis=1)
    assert finite[::4].all() and not finite[1::4].any() and not finite[2::4].any()
    assert rec.info.mag_rate_hz == 25.0 and rec.has_mag


def test_disturbance_episode_adds_an_earth_fixed_field():
    ep = MagDisturbance(start_s=10.0, duration_s=5.0, field_ut=(20.0, 0.0, 0.0), ramp_s=0.5)
    rec = simulate("rest", seed=3, duration_s=30.0, sensor=IDEAL, disturbances=[ep])
    clean = simulate("rest", seed=3, duration_s=30.0, sensor=IDEAL)
    t = rec.t_s
    plateau = (t > 10.6) & (t < 14.4)
    outside = (t < 10.0) | (t > 15.0)
    np.testing.assert_allclose(rec.mag[outside], clean.mag[outside], atol=1e-12)
    diff = scipy_rotation(rec.truth.quat[plateau]).apply(rec.mag[plateau] - clean.mag[plateau])
    np.testing.assert_allclose(diff, np.broadcast_to([20.0, 0.0, 0.0], diff.shape), atol=1e-9)
    assert rec.truth.params["disturbances"][0]["stop_s"] == 15.0
    mask = disturbance_mask(rec)
    assert mask[plateau].all() and not mask[outside].any()


def test_auto_disturbances_are_inside_and_do_not_overlap():
    rec = simulate("figure8", seed=9, duration_s=120.0, disturbances="auto")
    eps = rec.truth.params["disturbances"]
    assert len(eps) >= 2
    for a, b in zip(eps, eps[1:], strict=False):
        assert a["stop_s"] <= b["start_s"]
    assert eps[0]["start_s"] >= 0.15 * 120 and eps[-1]["stop_s"] <= 0.85 * 120
    assert all(15.0 <= np.linalg.norm(e["field_enu_ut"]) <= 40.0 for e in eps)


# --------------------------------------------------------------------------------------------------
# motions: the paper protocol, movement masks
# --------------------------------------------------------------------------------------------------


def test_paper_protocol_holds_scheduled_pitch_and_yaw_10():
    rec = simulate("paper-protocol", seed=0, sensor=IDEAL)
    sched = paper_protocol_schedule()
    assert [s.pitch_deg for s in sched] == [0.0, 30.0, 60.0, 70.0, 80.0, 85.0, 89.0]
    assert rec.duration_s == pytest.approx(sched[-1].stop_s, abs=0.011)
    t = rec.t_s
    euler = np.rad2deg(quat_to_euler(rec.truth.quat))
    for seg in sched:
        m = (t >= seg.start_s) & (t <= seg.stop_s)
        assert m.sum() > 100
        np.testing.assert_allclose(euler[m, 1], seg.pitch_deg, atol=1e-9)
        np.testing.assert_allclose(euler[m, 2], 10.0, atol=1e-6)
        np.testing.assert_allclose(euler[m, 0], 0.0, atol=1e-6)
        # independently, from the ideal accelerometer: pitch = asin(−a_x / g)
        pitch_acc = np.rad2deg(np.arcsin(-rec.acc[m, 0] / STANDARD_GRAVITY))
        np.testing.assert_allclose(pitch_acc, seg.pitch_deg, atol=1e-6)
        assert not rec.truth.movement[m].any()
    for a, b in zip(sched, sched[1:], strict=False):
        assert rec.truth.movement[(t > a.stop_s) & (t < b.start_s)].any()


def test_paper_protocol_schedule_scales_with_duration():
    sched = paper_protocol_schedule(300.0)
    holds = [s.stop_s - s.start_s for s in sched]
    assert holds == pytest.approx([(300.0 - 6 * 4.0) / 7] * 7)
    assert sched[-1].stop_s == pytest.approx(300.0)
    rec = simulate("paper-protocol", duration_s=300.0, sensor=IDEAL)
    assert rec.truth.params["motion_params"]["schedule"] == [list(s) for s in sched]
    with pytest.raises(ValueError, match="too short"):
        paper_protocol_schedule(20.0)


def test_movement_masks():
    rest = simulate("rest", seed=0, duration_s=20.0)
    assert not rest.truth.movement.any()
    knee = simulate("knee-flexion", seed=2, sensor=IDEAL)
    t = knee.t_s
    reps = knee.truth.params["motion_params"]["repetitions"]
    assert 8 <= len(reps) <= 12
    for r in reps:
        assert 84.0 <= r["amplitude_deg"] <= 96.0
        assert knee.truth.movement[np.argmin(np.abs(t - 0.5 * (r["start_s"] + r["peak_s"])))]
    for a, b in zip(reps, reps[1:], strict=False):
        between = (t > a["stop_s"] + 0.05) & (t < b["start_s"] - 0.05)
        assert between.any() and not knee.truth.movement[between].any()
    assert not knee.truth.movement[t < reps[0]["start_s"]].any()
    jog = simulate("jog", seed=0)
    p = jog.truth.params["motion_params"]
    assert not jog.truth.movement[jog.t_s < p["jog_start_s"] - 0.01].any()
    running = (jog.t_s > p["jog_start_s"] + p["ramp_s"]) & (jog.t_s < p["jog_stop_s"] - 3)
    assert jog.truth.movement[running].all()


def test_knee_and_arm_rotate_about_one_sensor_axis_with_their_amplitude():
    for motion, axis, sign in (("knee-flexion", 1, 1.0), ("arm-raise", 1, -1.0)):
        rec = simulate(motion, seed=3, sensor=IDEAL)
        w = rec.gyr
        assert np.abs(w[:, [0, 2]]).max() < 1e-9
        swing = np.rad2deg(quat_angle(quat_mul(quat_conj(rec.truth.quat[0]), rec.truth.quat)))
        reps = rec.truth.params["motion_params"]["repetitions"]
        assert swing.max() == pytest.approx(max(r["amplitude_deg"] for r in reps), abs=1e-6)
        assert (sign * w[:, axis]).max() > 1.0


@pytest.mark.parametrize("motion", sorted(MOTIONS))
def test_every_motion_has_default_duration_and_unit_quaternions(motion):
    rec = simulate(motion, seed=0)
    assert len(rec) == int(round(sim_motions.MOTION_SPECS[motion].default_duration_s * 100))
    np.testing.assert_allclose(np.linalg.norm(rec.truth.quat, axis=1), 1.0, atol=1e-12)
    assert np.all(np.diff(rec.time_ns) == 10_000_000)
    assert rec.sample_rate_hz == 100.0
    json.dumps(rec.truth.params)  # JSON-able


@pytest.mark.slow
def test_one_hour_session():
    rec = simulate("jog", duration_s=3600.0, seed=1)
    assert len(rec) == 360_000 and np.isfinite(rec.acc).all()


# --------------------------------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------------------------------


def test_errors_say_expected_and_found():
    with pytest.raises(ConfigError, match=r"unknown motion.*expected one of static.*found 'walk'"):
        simulate("walk")
    with pytest.raises(ConfigError, match=r"must divide the sample rate.*found 100 / 30"):
        simulate("rest", mag_rate_hz=30.0)
    with pytest.raises(ConfigError, match=r"invalid duration.*expected 2 s ≤ duration"):
        simulate("rest", duration_s=1.0)
    with pytest.raises(ConfigError, match=r"start_time has no UTC offset"):
        simulate("rest", start_time="2026-03-14T10:22:05")
    with pytest.raises(ConfigError, match=r"invalid disturbances.*found 'many'"):
        simulate("rest", disturbances="many")
    with pytest.raises(ConfigError, match=r"SensorModel.gyr_noise_rad_s.*expected a finite number ≥ 0.*-1"):
        SensorModel(gyr_noise_rad_s=-1.0)
    with pytest.raises(ConfigError, match=r"soft_iron: not a plausible"):
        SensorModel(soft_iron=((1, 0, 0), (0, 1, 0), (0, 0, 0)))
    with pytest.raises(ConfigError, match=r"drop_rate.*found 0.7"):
        SensorModel(drop_rate=0.7)
    with pytest.raises(ConfigError, match=r"unknown sensor model key\(s\) acc_nois"):
        SensorModel.from_dict({"acc_nois": 0.1})


def test_sensor_model_dict_round_trip():
    typ = SensorModel.typical()
    assert SensorModel.from_dict({"base": "ideal", **typ.to_dict()}) == typ
    custom = SensorModel.from_dict({"base": "typical", "mag_noise_ut": 1.0, "hard_iron_ut": [1, 2, 3]})
    assert custom.mag_noise_ut == 1.0 and custom.hard_iron_ut == (1.0, 2.0, 3.0)
    assert custom.gyr_noise_rad_s == typ.gyr_noise_rad_s and custom.name == "typical+custom"
    json.dumps(custom.to_dict())


# --------------------------------------------------------------------------------------------------
# truth sidecar
# --------------------------------------------------------------------------------------------------


def test_truth_round_trip_and_alignment(tmp_path):
    rec = simulate("arm-raise", seed=1, duration_s=20.0)
    p = save_truth(rec, tmp_path / "S.txt")
    assert p == truth_path(tmp_path / "S.txt") == tmp_path / "S.truth.npz"
    with pytest.raises(OutputExistsError):
        save_truth(rec, tmp_path / "S.txt")
    tr = load_truth(p)
    np.testing.assert_array_equal(tr.quat, rec.truth.quat)
    np.testing.assert_array_equal(tr.movement, rec.truth.movement)
    assert tr.params == json.loads(json.dumps(rec.truth.params))
    np.testing.assert_array_equal(load_truth_arrays(tmp_path / "S.txt")["time_ns"], rec.time_ns)

    # a recording that lost its last row and some middle rows, and whose times carry a read jitter
    keep = np.ones(len(rec), dtype=bool)
    keep[-1] = False
    keep[500:510] = False
    t_read = rec.time_ns[keep] + 1
    t_read[3] += 4_000_000  # 0.4 period off: no truth sample within tolerance → NaN
    sub = dataclasses.replace(rec, time_ns=t_read, acc=rec.acc[keep], gyr=rec.gyr[keep], mag=rec.mag[keep],
                              truth=None)
    al = load_truth(p, sub)
    good = np.ones(len(sub), dtype=bool)
    good[3] = False
    np.testing.assert_array_equal(al.quat[good], rec.truth.quat[keep][good])
    assert np.isnan(al.quat[3]).all() and not al.movement[3]
    assert al.params["truth_unmatched_samples"] == 1

    # a reader that placed the recording at another start time: matched on relative time
    shifted = dataclasses.replace(sub, time_ns=rec.time_ns[keep] + 3_600 * 10**9)
    np.testing.assert_array_equal(load_truth(p, shifted).quat, rec.truth.quat[keep])

    other = simulate("rest", seed=1, duration_s=20.0, sample_rate_hz=77.0)
    with pytest.raises(IngestError, match=r"does not match the recording's times.*expected ≥ 95 %"):
        load_truth(p, other)
    with pytest.raises(IngestError, match=r"truth sidecar not found"):
        load_truth(tmp_path / "missing.txt")
    (tmp_path / "bad.truth.npz").write_bytes(b"not a zip")
    with pytest.raises(IngestError, match=r"unreadable truth sidecar"):
        load_truth(tmp_path / "bad.truth.npz")
