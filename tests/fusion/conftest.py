"""A tiny, independent generator of IMU recordings from analytic rotations (known truth)."""

from __future__ import annotations

import numpy as np
import pytest

from omotion.conventions import STANDARD_GRAVITY, quat_conj, quat_from_rotvec, quat_mul, quat_rotate
from omotion.records import Recording, SessionInfo, Truth

FIELD_UT = 48.0
DIP_DEG = 60.0
M_ENU = FIELD_UT * np.array([0.0, np.cos(np.deg2rad(DIP_DEG)), -np.sin(np.deg2rad(DIP_DEG))])


def smooth_step(t: np.ndarray, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
    """s(t) from 0 to 1 between t0 and t1 (cosine ramp) and its derivative (1/s)."""
    u = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    s = 0.5 - 0.5 * np.cos(np.pi * u)
    ds = np.where((t > t0) & (t < t1), 0.5 * np.pi * np.sin(np.pi * u) / (t1 - t0), 0.0)
    return s, ds


def make_recording(
    q_true: np.ndarray,
    gyr_true: np.ndarray,
    rate_hz: float,
    *,
    seed: int = 0,
    acc_noise: float = 0.0,
    gyr_noise: float = 0.0,
    mag_noise: float = 0.0,
    gyr_bias=(0.0, 0.0, 0.0),
    with_mag: bool = True,
    serial: str = "OM9-TEST",
    m_enu: np.ndarray = M_ENU,
) -> Recording:
    """Recording (SI) of the sensor moving as ``q_true`` (N, 4) with body rates ``gyr_true`` (N, 3)."""
    rng = np.random.default_rng(seed)
    n = len(q_true)
    qc = quat_conj(q_true)
    acc = quat_rotate(qc, np.array([0.0, 0.0, STANDARD_GRAVITY])) + acc_noise * rng.standard_normal((n, 3))
    gyr = gyr_true + np.asarray(gyr_bias) + gyr_noise * rng.standard_normal((n, 3))
    mag = quat_rotate(qc, m_enu) + mag_noise * rng.standard_normal((n, 3)) if with_mag else None
    t = (np.arange(n) * (1e9 / rate_hz)).astype(np.int64) + 1_700_000_000_000_000_000
    info = SessionInfo(session="gen", serial=serial, nominal_rate_hz=rate_hz)
    return Recording(
        time_ns=t,
        acc=acc,
        gyr=gyr,
        mag=mag,
        info=info,
        truth=Truth(quat=q_true, movement=np.ones(n, dtype=bool)),
    )


def rotation_about(
    axis: int,
    angle_rad: float,
    *,
    rate_hz: float = 100.0,
    hold_s: float = 2.0,
    turn_s: float = 2.0,
    start=(1.0, 0.0, 0.0, 0.0),
    **kw,
) -> Recording:
    """Hold, turn ``angle_rad`` about body axis ``axis`` (smoothly), hold again."""
    dur = 2 * hold_s + turn_s
    t = np.arange(int(dur * rate_hz)) / rate_hz
    s, ds = smooth_step(t, hold_s, hold_s + turn_s)
    e = np.zeros(3)
    e[axis] = 1.0
    q = quat_mul(np.asarray(start, dtype=float), quat_from_rotvec(np.outer(s * angle_rad, e)))
    gyr = np.outer(ds * angle_rad, e)
    return make_recording(q, gyr, rate_hz, **kw)


def static(q0, n: int = 500, rate_hz: float = 100.0, **kw) -> Recording:
    q = np.tile(np.asarray(q0, dtype=float), (n, 1))
    return make_recording(q, np.zeros((n, 3)), rate_hz, **kw)


@pytest.fixture
def gen():
    """The generator module's functions, for tests."""
    import types

    return types.SimpleNamespace(
        rotation_about=rotation_about,
        static=static,
        make_recording=make_recording,
        smooth_step=smooth_step,
        M_ENU=M_ENU,
    )
