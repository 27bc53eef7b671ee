"""The smoother's estimate at the timestamps: advanced by the IMU's sample delay (``sample_delay_s``,
:mod:`omotion.fusion.smoother.latency`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from omotion.fusion import smoother as S
from omotion.fusion.metrics import error_series_deg
from omotion.fusion.smoother import latency

from .test_smoother import simulate


def _rmse(q, q_true, m):
    e = error_series_deg(q, q_true)
    return {k: float(np.sqrt(np.mean(e[k][m] ** 2))) for k in ("total", "inclination")}


def test_a_delayed_sensor_is_tracked_at_its_timestamps():
    """A sensor whose samples lag the motion by one sample (10 ms at 100 Hz): the truth at the
    timestamp ``k`` is the motion the samples show at ``k + 1``. Advancing by the delay removes the
    lag error (measured, seeds 0-1: inclination 0.73-0.78° → 0.01-0.02°, total 1.03-1.17° → 0.33-0.69°,
    the heading keeping its simulated magnetometer error).
    """
    base = S.SmootherParams()
    for seed in (0, 1):
        inputs, q, moving, _ = simulate(seed=seed)
        truth = np.vstack([q[1:], q[-1:]])  # at stamp k the sensor has not yet shown sample k+1's motion
        m = moving.copy()
        m[-1] = False
        off = _rmse(S.run_smoother(inputs, dataclasses.replace(base, sample_delay_s=0.0)).quat, truth, m)
        on = _rmse(S.run_smoother(inputs, dataclasses.replace(base, sample_delay_s=0.01)).quat, truth, m)
        assert on["inclination"] < 0.5 * off["inclination"], (seed, on, off)
        assert on["total"] < off["total"], (seed, on, off)


def test_no_delay_is_bit_for_bit_and_blocks_change_nothing(monkeypatch):
    rng = np.random.default_rng(3)
    q = rng.normal(size=(1000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    gyr = rng.normal(size=(1000, 3))
    bias = np.array([0.01, -0.02, 0.03])
    q0 = q.copy()
    assert latency.advance(q, gyr, bias, 0.0) is q and np.array_equal(q, q0)
    whole = latency.advance(q0.copy(), gyr, bias, 0.003)
    monkeypatch.setattr(latency, "BLOCK", 64)
    blocks = latency.advance(q0.copy(), gyr, bias, 0.003)
    np.testing.assert_array_equal(whole, blocks)
    # the last sample uses its own rate, the others the next one's
    from omotion.conventions import quat_from_rotvec, quat_mul

    step = quat_from_rotvec((gyr[11:12] - bias) * 0.003)
    np.testing.assert_allclose(whole[10], quat_mul(q0[10:11], step)[0])
    last = quat_from_rotvec((gyr[-1:] - bias) * 0.003)
    np.testing.assert_allclose(whole[-1], quat_mul(q0[-1:], last)[0])


def test_the_delay_comes_with_the_device():
    """BROAD's IMU has its measured delay, any other device (the O-Motion) none unless the parameter
    sets one; the record says which delay was applied.
    """
    from omotion.fusion.api import prepare_inputs, run_filter
    from omotion.simulation import simulate

    rec = simulate("fast-rotation", duration_s=20.0, seed=1)
    assert latency.device_sample_delay_s(rec.info.device) is None
    assert latency.device_sample_delay_s("myon aktos-t (myon AG, Switzerland)") == 0.0026
    plain = prepare_inputs(rec, None)
    assert plain.sample_delay_s is None
    broad_like = prepare_inputs(
        dataclasses.replace(rec, info=dataclasses.replace(rec.info, device="myon aktos-t (myon AG)")), None
    )
    assert broad_like.sample_delay_s == 0.0026
    a = run_filter("smoother", plain)
    assert a.params["sample_delay_used_s"] == 0.0
    assert np.array_equal(a.quat, run_filter("smoother", plain, {"sample_delay_s": 0.0}).quat)
    b = run_filter("smoother", broad_like)
    assert b.params["sample_delay_used_s"] == 0.0026
    assert np.array_equal(b.quat, run_filter("smoother", plain, {"sample_delay_s": 0.0026}).quat)
    # an explicit value wins over the device's
    assert run_filter("smoother", broad_like, {"sample_delay_s": 0.0}).params["sample_delay_used_s"] == 0.0


def _site_configs(tmp_path, monkeypatch, *profiles: str):
    """A config folder of the shipped device profiles plus ``profiles`` (TOML texts), in use."""
    import shutil

    from omotion.config import default_config_dir

    shutil.copytree(default_config_dir() / "devices", tmp_path / "devices")
    for i, text in enumerate(profiles):
        (tmp_path / "devices" / f"site{i}.toml").write_text(text)
    monkeypatch.setenv("OMOTION_CONFIG_DIR", str(tmp_path))


def test_the_delays_live_in_the_device_profiles(tmp_path, monkeypatch):
    """The shipped profiles: BROAD's IMU 2.6 ms (its own profile), the O-Motion's not measured (its
    table empty: None, so 0 applied); a site adds a device with a profile of its own.
    """
    from omotion.ingest.profiles import load_profile

    p = load_profile("myon-aktos-t")
    assert p.sample_delay_devices == ("myon aktos-t",) and p.sample_delay_s == 0.0026
    o = load_profile("o-motion")
    assert o.sample_delay_devices == () and o.sample_delay_s is None
    assert latency.device_sample_delay_s("O-Motion 9DOF AHRS (simulated)") is None
    assert latency.device_sample_delay_s("") is None and latency.device_sample_delay_s(None) is None
    _site_configs(
        tmp_path,
        monkeypatch,
        'name = "lab-imu"\n[sample_delay]\ndevices = ["Lab IMU v2"]\ndelay_s = 0.004\n',
    )
    assert latency.device_sample_delay_s("lab imu V2 #17") == 0.004
    assert latency.device_sample_delay_s("myon aktos-t") == 0.0026
    assert latency.device_sample_delay_s("another sensor") is None


def test_delay_tables_are_checked(tmp_path, monkeypatch):
    """A typo in the table, a delay without a device, a delay out of range, and two profiles that
    disagree on one device are refused with what was expected and what was found.
    """
    import pytest

    from omotion.errors import ConfigError
    from omotion.ingest.profiles import profile_from_dict

    with pytest.raises(ConfigError, match="delay_ms"):
        profile_from_dict({"name": "x", "sample_delay": {"devices": ["x"], "delay_ms": 2.6}})
    with pytest.raises(ConfigError, match="without devices"):
        profile_from_dict({"name": "x", "sample_delay": {"delay_s": 0.002}})
    for bad in (-0.001, 1.5, float("nan")):
        with pytest.raises(ConfigError, match="out of range"):
            profile_from_dict({"name": "x", "sample_delay": {"devices": ["x"], "delay_s": bad}})
    with pytest.raises(ConfigError, match="must be a list"):
        profile_from_dict({"name": "x", "sample_delay": {"devices": "x", "delay_s": 0.002}})
    other = 'name = "other"\n[sample_delay]\ndevices = ["aktos"]\ndelay_s = 0.001\n'
    _site_configs(tmp_path, monkeypatch, other)
    with pytest.raises(ConfigError, match="disagree") as e:
        latency.device_sample_delay_s("myon aktos-t (myon AG)")
    assert "0.0026" in str(e.value) and "0.001" in str(e.value) and "myon-aktos-t" in str(e.value)
