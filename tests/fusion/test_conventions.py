"""Quaternion and Euler utilities of ``omotion.conventions`` against scipy's ``Rotation`` (the reference)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from omotion import conventions as cv
from omotion.fusion._common import euler_cov_to_earth, euler_jacobian_earth, hold_last

RNG = np.random.default_rng(42)
Q = cv.quat_normalize(RNG.standard_normal((200, 4)))
V = RNG.standard_normal((200, 3))


def _R(q):
    return Rotation.from_quat(cv.wxyz_to_xyzw(q))


def test_order_converters_round_trip():
    np.testing.assert_array_equal(cv.xyzw_to_wxyz(cv.wxyz_to_xyzw(Q)), Q)
    np.testing.assert_array_equal(cv.wxyz_to_xyzw(np.array([1.0, 2, 3, 4])), [2, 3, 4, 1])


def test_quat_mul_and_rotate_match_scipy():
    p = cv.quat_normalize(RNG.standard_normal((200, 4)))
    got = _R(cv.quat_mul(p, Q)).as_matrix()
    np.testing.assert_allclose(got, (_R(p) * _R(Q)).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(cv.quat_rotate(Q, V), _R(Q).apply(V), atol=1e-12)
    np.testing.assert_allclose(cv.quat_rotate(cv.quat_conj(Q), V), _R(Q).inv().apply(V), atol=1e-12)


def test_rotvec_and_angle_match_scipy():
    rv = _R(Q).as_rotvec()
    np.testing.assert_allclose(_R(cv.quat_from_rotvec(rv)).as_matrix(), _R(Q).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(cv.quat_to_rotvec(Q), rv, atol=1e-10)
    np.testing.assert_allclose(cv.quat_angle(Q), _R(Q).magnitude(), atol=1e-10)


def test_euler_intrinsic_zyx_matches_scipy():
    eul = cv.quat_to_euler(Q)  # roll, pitch, yaw
    ref = _R(Q).as_euler("ZYX")  # yaw, pitch, roll (intrinsic)
    np.testing.assert_allclose(eul[:, ::-1], ref, atol=1e-10)
    q2 = cv.quat_from_euler(eul[:, 0], eul[:, 1], eul[:, 2])
    np.testing.assert_allclose(_R(q2).as_matrix(), _R(Q).as_matrix(), atol=1e-12)


def test_euler_singular_flag():
    e = np.deg2rad([[0, 89.5, 0], [0, 30, 0], [0, -89.9, 0]])
    assert cv.euler_singular(e).tolist() == [True, False, True]


def test_frame_conversions_match_scipy_and_are_inverse():
    # NWU -> ENU is +90° about up; NED -> ENU swaps x/y and flips z
    np.testing.assert_allclose(
        _R(cv.Q_NWU_TO_ENU).as_matrix(), Rotation.from_euler("z", 90, degrees=True).as_matrix(), atol=1e-12
    )
    np.testing.assert_allclose(
        _R(cv.Q_NED_TO_ENU).as_matrix(), [[0, 1, 0], [1, 0, 0], [0, 0, -1]], atol=1e-12
    )
    np.testing.assert_allclose(cv.enu_to_nwu(cv.nwu_to_enu(Q)), Q, atol=1e-12)
    np.testing.assert_allclose(cv.enu_to_ned(cv.ned_to_enu(Q)), Q, atol=1e-12)


def test_orientation_errors_match_scipy_total_angle():
    p = cv.quat_normalize(RNG.standard_normal((200, 4)))
    e = cv.orientation_errors_deg(p, Q)
    ref = np.rad2deg((_R(p) * _R(Q).inv()).magnitude())
    np.testing.assert_allclose(e["total"], ref, atol=1e-8)
    # a pure rotation about up is all heading error
    qz = cv.quat_mul(cv.quat_from_rotvec(np.array([0, 0, 0.3])), Q[:5])
    e = cv.orientation_errors_deg(qz, Q[:5])
    np.testing.assert_allclose(e["heading"], np.rad2deg(0.3), atol=1e-9)
    np.testing.assert_allclose(e["inclination"], 0.0, atol=1e-6)


def test_euler_jacobian_is_the_derivative_of_the_earth_rotation():
    eul = np.array([[0.3, -0.4, 1.1]])
    J = euler_jacobian_earth(eul)[0]
    h = 1e-6
    q0 = cv.quat_from_euler(*eul[0])
    for i in range(3):
        d = eul[0].copy()
        d[i] += h
        dq = cv.quat_mul(cv.quat_from_euler(*d), cv.quat_conj(q0))  # earth-frame increment
        np.testing.assert_allclose(cv.quat_to_rotvec(dq) / h, J[:, i], atol=1e-5)
    cov = euler_cov_to_earth(eul, np.array([[1e-4, 4e-4, 9e-4]]))
    assert np.trace(cov[0]) == pytest.approx(1.4e-3, rel=1e-9)  # J's columns are unit vectors


def test_hold_last_fills_nan_rows():
    m = np.array([[np.nan] * 3, [1.0, 2, 3], [np.nan] * 3, [4.0, 5, 6], [np.nan] * 3])
    out, held = hold_last(m)
    np.testing.assert_array_equal(out, [[1, 2, 3], [1, 2, 3], [1, 2, 3], [4, 5, 6], [4, 5, 6]])
    assert held.tolist() == [True, False, True, False, True]
    out, _ = hold_last(m, last=np.array([9.0, 9, 9]))
    np.testing.assert_array_equal(out[0], [9, 9, 9])
