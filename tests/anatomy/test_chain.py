"""The two-segment chain simulator: its truth is self-consistent and its sensors are the product's."""

from __future__ import annotations

import numpy as np
import pytest

from omotion.anatomy import grood_suntay
from omotion.conventions import quat_angle, quat_conj, quat_mul
from omotion.errors import ConfigError
from omotion.simulation import SensorModel, simulate
from omotion.simulation.chain import simulate_chain


def test_truth_joint_angles_are_the_segments_grood_suntay(leg):
    ang = np.rad2deg(grood_suntay(leg.segment_quat["thigh"], leg.segment_quat["shank"]))
    np.testing.assert_allclose(ang, leg.joint_angles_deg, atol=1e-9)
    assert leg.joint_angles_deg[:, 0].max() > 60.0
    np.testing.assert_allclose(leg.joint_angles_deg[:, 1:], 0.0, atol=1e-12)  # a hinge


@pytest.mark.parametrize("side", ["right", "left"])
def test_coupled_knee_truth_is_self_consistent_on_both_sides(side):
    s = simulate_chain(duration_s=30.0, seed=7, side=side, knee_coupling=1.0, sample_rate_hz=50.0)
    ang = np.rad2deg(grood_suntay(s.segment_quat["thigh"], s.segment_quat["shank"], side=side))
    np.testing.assert_allclose(ang, s.joint_angles_deg, atol=1e-9)
    # screw-home: external rotation (−) grows with flexion, adduction (+) too, on either side
    flexed = s.joint_angles_deg[:, 0] > 30.0
    assert (s.joint_angles_deg[flexed, 2] < 0).all() and (s.joint_angles_deg[flexed, 1] > 0).all()


def test_sensor_truth_is_segment_times_mounting_without_soft_tissue():
    s = simulate_chain(duration_s=30.0, seed=8, soft_tissue_deg=0.0, sensor=SensorModel.ideal())
    for name in ("thigh", "shank"):
        q = quat_mul(s.segment_quat[name], quat_conj(s.mounting_quat[name]))
        err = np.rad2deg(quat_angle(quat_mul(quat_conj(q), s.recordings[name].truth.quat)))
        assert err.max() < 1e-6
        # mountings within ±30° per Euler angle
        assert np.all(np.abs(s.recordings[name].truth.params["mounting_euler_zyx_deg"]) <= 30.0)
        # an ideal sensor at rest reads +g up in the still pose
        still = s.mask("still")
        assert np.allclose(np.linalg.norm(s.recordings[name].acc[still], axis=1), 9.80665, atol=1e-6)


def test_protocol_has_the_calibration_then_walking_and_sitting(leg):
    names = [p.name for p in leg.phases]
    assert names[:3] == ["still", "swings", "rest"]
    assert {"walk", "sit", "seated-extensions", "stand"} <= set(names)
    assert leg.phase("still").stop_s >= 3.0
    assert len(leg.params["protocol"]["swings"]) >= 5
    sw = leg.mask("swings")
    assert leg.hip_angles_deg[sw, 0].max() > 20.0  # the thigh moves with each swing
    seated = leg.mask("seated-extensions")
    assert np.median(leg.hip_angles_deg[seated, 0]) == pytest.approx(90.0, abs=1.0)


def test_each_sensor_is_a_device_of_the_product_simulator(leg):
    # the same device seed gives the same device errors as omotion.simulation.simulate
    for name in ("thigh", "shank"):
        p = leg.recordings[name].truth.params
        ref = simulate("rest", duration_s=5.0, device_seed=p["device_seed"]).truth.params
        for key in (
            "hard_iron_ut",
            "soft_iron",
            "acc_matrix",
            "gyr_matrix",
            "gyr_bias_rad_s",
            "acc_bias_mps2",
        ):
            assert p[key] == ref[key], key
    th, sh = leg.recordings["thigh"], leg.recordings["shank"]
    np.testing.assert_array_equal(th.time_ns, sh.time_ns)
    assert th.info.serial != sh.info.serial


def test_same_seed_same_bytes_other_seed_other_session():
    a = simulate_chain(duration_s=20.0, seed=9, sample_rate_hz=50.0, n_swings=2)
    b = simulate_chain(duration_s=20.0, seed=9, sample_rate_hz=50.0, n_swings=2)
    c = simulate_chain(duration_s=20.0, seed=10, sample_rate_hz=50.0, n_swings=2)
    np.testing.assert_array_equal(a.recordings["shank"].gyr, b.recordings["shank"].gyr)
    assert not np.array_equal(a.recordings["shank"].gyr, c.recordings["shank"].gyr)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"side": "middle"}, "invalid side"),
        ({"duration_s": 5.0}, "invalid duration"),
        ({"still_s": 0.1}, "invalid calibration protocol"),
        ({"mount_max_deg": 120.0}, "invalid mounting"),
        ({"sample_rate_hz": 0.0}, "invalid sample rate"),
    ],
)
def test_invalid_options_are_refused(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        simulate_chain(**kwargs)
