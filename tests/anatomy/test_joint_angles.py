"""Grood–Suntay angles: hand cases, the fast path against the slow reference, the σ propagation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from omotion.anatomy import grood_suntay, grood_suntay_reference
from omotion.anatomy.joint import _propagate
from omotion.conventions import quat_from_rotvec, quat_mul, wxyz_to_xyzw, xyzw_to_wxyz

E = np.eye(3)


def rot(axis: int, deg: float) -> np.ndarray:
    return quat_from_rotvec(np.deg2rad(deg) * E[axis])


def zxy(a: float, b: float, c: float) -> np.ndarray:
    return quat_mul(rot(2, a), quat_mul(rot(0, b), rot(1, c)))


def random_quats(n: int, seed: int) -> np.ndarray:
    return xyzw_to_wxyz(Rotation.random(n, random_state=seed).as_quat())


def test_pure_knee_flexion_90_is_90_0_0_whatever_the_thigh():
    thigh = random_quats(5, 1)
    shank = quat_mul(thigh, rot(2, -90.0))  # shank's distal end back: knee flexion
    for side in ("right", "left"):
        ang = np.rad2deg(grood_suntay(thigh, shank, side=side, flexion_sign=-1.0))
        np.testing.assert_allclose(ang, np.tile([90.0, 0.0, 0.0], (5, 1)), atol=1e-9)


def test_elbow_flexion_is_the_forearm_coming_forward():
    upper = random_quats(3, 2)
    fore = quat_mul(upper, rot(2, 70.0))
    ang = np.rad2deg(grood_suntay(upper, fore, side="right", flexion_sign=+1.0))
    np.testing.assert_allclose(ang, np.tile([70.0, 0.0, 0.0], (3, 1)), atol=1e-9)


@pytest.mark.parametrize("side,sign", [("right", 1.0), ("left", -1.0)])
def test_hand_cases_adduction_and_rotation_by_side(side, sign):
    thigh = random_quats(1, 3)
    # varus of a right knee: the shank's y tilts towards +z (its foot medial, towards −z)
    add = quat_mul(thigh, rot(0, 8.0))
    np.testing.assert_allclose(
        np.rad2deg(grood_suntay(thigh, add, side=side)), [[0.0, sign * 8.0, 0.0]], atol=1e-9
    )
    # +rotation about the shank's y turns its front (x) towards −z: internal on a right leg
    intr = quat_mul(thigh, rot(1, 12.0))
    np.testing.assert_allclose(
        np.rad2deg(grood_suntay(thigh, intr, side=side)), [[0.0, 0.0, sign * 12.0]], atol=1e-9
    )


def test_fast_path_equals_the_slow_reference_on_random_joints():
    rng = np.random.default_rng(4)
    n = 100
    thigh = random_quats(n, 5)
    rel = np.stack([zxy(*v) for v in rng.uniform([-170, -80, -170], [170, 80, 170], (n, 3))])
    shank = quat_mul(thigh, rel)
    for side in ("right", "left"):
        for fs in (-1.0, 1.0):
            fast = grood_suntay(thigh, shank, side=side, flexion_sign=fs)
            slow = grood_suntay_reference(thigh, shank, side=side, flexion_sign=fs)
            np.testing.assert_allclose(fast, slow, atol=1e-9)


def test_fast_path_is_the_zxy_cardan_sequence_of_scipy():
    rng = np.random.default_rng(6)
    thigh = random_quats(100, 7)
    shank = random_quats(100, 8)
    rel = Rotation.from_quat(wxyz_to_xyzw(thigh)).inv() * Rotation.from_quat(wxyz_to_xyzw(shank))
    a, b, c = np.deg2rad(rel.as_euler("ZXY", degrees=True)).T
    ang = grood_suntay(thigh, shank, side="right", flexion_sign=-1.0)
    ok = np.abs(b) < np.deg2rad(85)  # away from the Cardan singularity
    np.testing.assert_allclose(ang[ok], np.stack([-a, b, c], axis=1)[ok], atol=1e-9)
    assert ok.sum() > 50
    del rng


def test_sigma_propagation_matches_monte_carlo():
    rng = np.random.default_rng(9)
    thigh = random_quats(1, 10)
    shank = quat_mul(thigh, zxy(-60.0, 5.0, 10.0))
    cov_e = np.diag(np.deg2rad([1.0, 1.5, 3.0]) ** 2)
    cov_m = np.diag(np.deg2rad([0.5, 0.5, 2.0]) ** 2)

    def fn(a, b):
        return grood_suntay(a, b)

    ang = fn(thigh, shank)
    sig = _propagate(thigh, shank, (cov_e[None], cov_e[None]), (cov_m, cov_m), ang, fn, 1e-4)[0]
    m = 20000
    dr = lambda c: quat_from_rotvec(rng.multivariate_normal(np.zeros(3), c, m))  # noqa: E731
    qa = quat_mul(quat_mul(dr(cov_e), np.broadcast_to(thigh, (m, 4))), dr(cov_m))
    qb = quat_mul(quat_mul(dr(cov_e), np.broadcast_to(shank, (m, 4))), dr(cov_m))
    emp = np.std(fn(qa, qb), axis=0)
    np.testing.assert_allclose(sig, emp, rtol=0.05)
