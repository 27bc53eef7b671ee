"""Our Madgwick, Mahony and complementary filters against the ``ahrs`` package on the same inputs.

ahrs' Madgwick works in NWU (reference field [b_x, 0, b_z]); its Mahony in ENU ([0, b_h, b_z]); its
Complementary blends Euler angles with a yaw measured from magnetic north (NWU yaw = ENU yaw − 90°).
"""

from __future__ import annotations

import numpy as np
import pytest

from omotion.conventions import enu_to_nwu, nwu_to_enu, quat_from_euler
from omotion.errors import FusionError
from omotion.fusion import api, reference

from .conftest import make_recording

ahrs_filters = pytest.importorskip("ahrs.filters")


def _wobble(n=1500, rate=100.0, amp=(0.15, 0.1, 0.3), seed=0):
    t = np.arange(n) / rate
    r, p, y = amp[0] * np.sin(0.9 * t), amp[1] * np.sin(0.6 * t + 0.5), 0.4 + amp[2] * np.sin(0.3 * t)
    q = quat_from_euler(r, p, y)
    # body rates consistent with q (finite differences, q_k = q_{k-1} ⊗ exp(ω dt/2))
    from omotion.conventions import quat_conj, quat_mul, quat_to_rotvec

    dq = quat_mul(quat_conj(np.concatenate([q[:1], q[:-1]])), q)
    w = quat_to_rotvec(dq) * rate
    return make_recording(q, w, rate, acc_noise=0.02, gyr_noise=0.002, mag_noise=0.3, seed=seed)


def _same_rotation(a, b, atol):
    d = np.abs(np.sum(a * b, axis=1))
    assert np.all(1.0 - d < atol), f"max 1-|<a,b>| = {np.max(1.0 - d):.3e}"


@pytest.mark.parametrize("with_mag", [True, False])
def test_madgwick_equals_ahrs(with_mag):
    rec = _wobble(seed=1)
    inp = api.prepare_inputs(rec)
    if not with_mag:
        import dataclasses

        inp = dataclasses.replace(inp, mag=None)
    p = reference.MadgwickParams(gain=0.05)
    ours = reference.run_madgwick(inp, p)
    f = ahrs_filters.Madgwick(gain=p.gain, frequency=inp.sample_rate_hz)
    q = np.empty((len(rec), 4))
    q[0] = enu_to_nwu(ours.quat[0])
    for k in range(1, len(rec)):
        if with_mag:
            q[k] = f.updateMARG(q[k - 1], inp.gyr[k], inp.acc[k], inp.mag[k])
        else:
            q[k] = f.updateIMU(q[k - 1], inp.gyr[k], inp.acc[k])
    _same_rotation(ours.quat, nwu_to_enu(q), 1e-12)


def test_mahony_equals_ahrs():
    rec = _wobble(seed=2)
    inp = api.prepare_inputs(rec)
    p = reference.MahonyParams(k_p=1.2, k_i=0.2)
    ours = reference.run_mahony(inp, p)
    f = ahrs_filters.Mahony(k_P=p.k_p, k_I=p.k_i, frequency=inp.sample_rate_hz)
    q = np.empty((len(rec), 4))
    q[0] = ours.quat[0]
    for k in range(1, len(rec)):
        q[k] = f.updateMARG(q[k - 1], inp.gyr[k], inp.acc[k], inp.mag[k])
    _same_rotation(ours.quat, q, 1e-12)
    np.testing.assert_allclose(ours.gyro_bias_rad_s[-1], f.b, atol=1e-12)


def test_complementary_agrees_with_ahrs_for_small_angles():
    rec = _wobble(amp=(0.08, 0.06, 0.1), seed=3)
    inp = api.prepare_inputs(rec)
    p = reference.ComplementaryParams(tau_s=0.5)
    ours = reference.run_complementary(inp, p)
    dt = 1.0 / inp.sample_rate_hz
    gain = p.tau_s / (p.tau_s + dt)
    f = ahrs_filters.Complementary(
        gyr=inp.gyr, acc=inp.acc, mag=inp.mag, frequency=inp.sample_rate_hz, gain=gain
    )
    w = np.rad2deg(f.W)
    np.testing.assert_allclose(ours.euler_deg[:, :2], w[:, :2], atol=0.3)
    np.testing.assert_allclose(ours.euler_deg[:, 2], w[:, 2] + 90.0, atol=0.3)  # NWU yaw → ENU yaw


def test_reference_filters_track_the_truth():
    rec = _wobble(seed=4)
    from omotion.fusion.metrics import summarize_errors

    for name in ("madgwick", "mahony", "complementary"):
        s = summarize_errors(api.fuse(rec, None, name), rec.truth.quat)
        assert s.total_rmse_deg < 2.0, (name, s.total_rmse_deg)


def test_reference_params_validated():
    with pytest.raises(FusionError, match="madgwick.gain"):
        reference.MadgwickParams(gain=0.0)
    with pytest.raises(FusionError, match="mahony.k_p"):
        reference.MahonyParams(k_p=-1.0)
    reference.MahonyParams(k_i=0.0)  # 0 disables the integral term: allowed
    with pytest.raises(FusionError, match="complementary.tau_s"):
        reference.ComplementaryParams(tau_s=True)
