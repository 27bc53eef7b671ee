"""Clock alignment of two sensors with a known clock offset (simulated, known truth), and its refusals."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from ms_helpers import rigid_pair, second_sensor

from omotion.errors import ConfigError, IngestError
from omotion.ingest.align import AlignParams, ClockAlignment, align_sensors, gyro_norm_lag
from omotion.records import Recording, SessionInfo
from omotion.simulation import simulate


@pytest.mark.parametrize(
    ("motion", "offset_s"),
    [
        ("knee-flexion", 0.37),
        ("jog", 0.37),
        ("paper-protocol", -0.37),
        ("arm-raise", 0.3745),
        ("figure8", 2.2),
    ],
)
def test_a_known_clock_offset_is_recovered_within_a_sample(motion, offset_s):
    a, b = rigid_pair(motion, duration_s=60.0, clock_offset_s=offset_s)
    recs, al = align_sensors({"thigh": a, "shank": b})
    c = al.sensor("shank")
    rate = a.sample_rate_hz
    # within one sample (the brief); in fact within a fifth of one (parabolic refinement of the peak)
    assert abs(c.residual_offset_s - offset_s) < 0.2 / rate, c
    assert c.shift_ns == round(c.residual_offset_s * 1e9)
    assert c.peak > 0.9 and c.peak - c.second_peak > 0.05
    assert al.reference == "thigh" and al.sensor("thigh").residual_offset_s == 0.0
    # the header offset is what the headers said: the late start plus the clock error
    assert c.header_offset_s == pytest.approx(1.5 + offset_s, abs=1e-6)
    # on the reference's clock, both sensors now cover the same span and the same instants
    t_a, t_b = recs["thigh"].time_ns, recs["shank"].time_ns
    assert t_a[0] >= al.start_ns and t_b[0] >= al.start_ns and t_a[-1] <= al.end_ns and t_b[-1] <= al.end_ns
    assert abs(int(t_a[0]) - int(t_b[0])) < 1e9 / rate and abs(int(t_a[-1]) - int(t_b[-1])) < 1e9 / rate
    # the same sample of the body's motion, seen by both: times agree within the residual error
    i = len(t_a) // 2
    j = int(np.argmin(np.abs(t_b - t_a[i])))
    assert abs(int(t_b[j]) - int(t_a[i])) < 0.2e9 / rate
    np.testing.assert_allclose(
        np.linalg.norm(recs["shank"].gyr[j]), np.linalg.norm(recs["thigh"].gyr[i]), atol=0.05
    )


def test_samples_keep_their_own_values_and_timestamps():
    a, b = rigid_pair("knee-flexion", duration_s=40.0, clock_offset_s=0.37)
    recs, al = align_sensors({"thigh": a, "shank": b})
    c = al.sensor("shank")
    s = recs["shank"]
    # the offset, and the drift measured (both clocks are the simulator's: 2.5 ppm measured, the noise of
    # two 13 s thirds; it moves a sample by 50 µs at most)
    assert abs(c.drift_ppm) < 5.0
    moved = b.time_ns[c.cut_start : len(b) - c.cut_end] - s.time_ns
    assert np.abs(moved - c.shift_ns).max() <= abs(c.drift_ppm) * 1e-6 * 40e9 + 1
    np.testing.assert_array_equal(s.gyr, b.gyr[c.cut_start : len(b) - c.cut_end])
    r = al.sensor("thigh")
    # the shank was switched on 1.5 s (of real time) after the thigh: the thigh loses those samples
    assert abs(r.cut_start - 150) <= 1 and r.cut_end <= 1
    assert recs["thigh"].truth is not None and len(recs["thigh"].truth.quat) == len(recs["thigh"])


def test_header_method_keeps_the_headers_clocks():
    a, b = rigid_pair("knee-flexion", duration_s=40.0, clock_offset_s=0.37)
    recs, al = align_sensors({"thigh": a, "shank": b}, method="header")
    assert al.method == "header" and al.sensor("shank").shift_ns == 0 and np.isnan(al.sensor("shank").peak)
    np.testing.assert_array_equal(recs["shank"].time_ns[:5], b.time_ns[:5])


def test_alignment_round_trips_as_a_dict():
    a, b = rigid_pair("knee-flexion", duration_s=30.0)
    _, al = align_sensors({"thigh": a, "shank": b})
    back = ClockAlignment.from_dict(al.to_dict())
    assert back.to_dict() == al.to_dict()  # NaN fields (drift not measured on 30 s): compared as dicts
    assert np.isnan(al.sensor("shank").drift_ppm) and "drift not measured" in al.lines()[1]
    assert json.loads(json.dumps(al.to_dict())) == al.to_dict()  # plain JSON (NaN written as null)
    assert "residual +3" in al.lines()[1] and " ms " in al.lines()[1] and "r=" in al.lines()[1]


@pytest.mark.parametrize(("m1", "m2"), [("rest", "rest"), ("static", "jog"), ("knee-flexion", "arm-raise")])
def test_a_weak_correlation_is_refused(m1, m2):
    # two sensors that did not see the same movements (r = 0.04, 0.18, 0.24 measured)
    a = simulate(m1, duration_s=60.0, seed=1)
    b = simulate(m2, duration_s=60.0, seed=2)
    with pytest.raises(IngestError) as e:
        align_sensors({"thigh": a, "shank": b})
    msg = str(e.value)
    assert "correlate weakly" in msg and "shank" in msg and "r = " in msg and "--clock-align header" in msg


def _sine_recording(t0_ns: int, phase: float, n: int = 6000, rate: float = 100.0) -> Recording:
    t = np.arange(n) / rate
    gyr = np.zeros((n, 3))
    gyr[:, 0] = 1.0 + np.sin(2 * np.pi * 0.5 * t + phase)  # a perfectly periodic movement, 2 s period
    return Recording(
        time_ns=t0_ns + np.round(t * 1e9).astype(np.int64),
        acc=np.tile([0.0, 0.0, 9.81], (n, 1)),
        gyr=gyr,
        mag=None,
        info=SessionInfo(session="sine", measured_rate_hz=rate),
    )


def test_a_periodic_movement_longer_than_its_period_off_is_ambiguous():
    a = _sine_recording(1_700_000_000 * 10**9, 0.0)
    b = _sine_recording(1_700_000_000 * 10**9 + 300_000_000, 0.0)
    with pytest.raises(IngestError, match="ambiguous") as e:
        align_sensors({"thigh": a, "shank": b})
    assert "next" in str(e.value)


def test_recordings_that_do_not_overlap_are_refused():
    a = simulate("knee-flexion", duration_s=30.0, seed=3)
    b = second_sensor(a, clock_offset_s=0.0, start_cut_s=25.0)
    with pytest.raises(IngestError, match="hardly overlap"):
        align_sensors({"thigh": a, "shank": b}, method="header")


@pytest.mark.parametrize(
    "kw", [{"max_offset_s": 0.0}, {"min_peak": 1.5}, {"min_overlap_s": -1.0}, {"rate_hz": 0.0}]
)
def test_invalid_parameters_are_refused(kw):
    with pytest.raises(ConfigError, match="clock alignment"):
        AlignParams(**kw)


def test_lag_and_peak_against_a_slow_reference():
    """The FFT-masked correlation against the definition: Pearson r of the overlapping samples, lag by
    lag (np.corrcoef), on signals whose times fall on the grid.
    """
    rng = np.random.default_rng(5)
    n, rate, true_k, k_max = 1500, 50.0, 17, 40
    x = np.convolve(rng.normal(size=n), np.ones(9) / 9, "same")
    y = x + rng.normal(0, 0.05, n)  # the same movement, its own noise
    t = np.arange(n) / rate
    ga, gb = np.zeros((n, 3)), np.zeros((n, 3))
    ga[:, 2], gb[:, 1] = np.abs(x), np.abs(y)  # norms |x|, |y| (axes differ: only norms count)
    lag, peak, second = gyro_norm_lag(
        t, ga, t + true_k / rate, gb, rate_hz=rate, max_offset_s=k_max / rate, min_overlap_s=5.0
    )
    a, b = np.abs(x), np.abs(y)
    slow = {}
    for k in range(-k_max, k_max + 1):
        # a[i] at time i/rate pairs with b[j] at time (j + true_k)/rate = i/rate + k/rate
        i = np.arange(n)
        j = i + k - true_k
        ok = (j >= 0) & (j < n)
        slow[k] = np.corrcoef(a[i[ok]], b[j[ok]])[0, 1]
    k_best = max(slow, key=slow.get)
    assert k_best == true_k and round(lag * rate) == true_k
    assert abs(lag * rate - true_k) < 0.5
    assert peak == pytest.approx(slow[k_best], abs=1e-9)
    assert second < peak


@pytest.mark.parametrize("ppm", [200.0, -80.0])
def test_a_drifting_clock_is_measured_and_corrected(ppm):
    """A 10-minute session whose second device's clock runs ``ppm`` fast: 120 ms apart at the end for
    200 ppm (twelve samples) without the correction.
    """
    a, b = rigid_pair("knee-flexion", duration_s=600.0, clock_offset_s=0.37)
    t = np.asarray(b.time_ns, dtype=np.int64)
    b = dataclasses.replace(b, time_ns=t + np.rint((t - t[0]) * ppm * 1e-6).astype(np.int64))
    recs, al = align_sensors({"thigh": a, "shank": b})
    c = al.sensor("shank")
    assert c.drift_ppm == pytest.approx(ppm, abs=0.02 * abs(ppm))
    assert f"drift {ppm:+.0f}" in al.lines()[1] or "drift +1" in al.lines()[1] or "drift -7" in al.lines()[1]
    ta, tb = recs["thigh"].time_ns, recs["shank"].time_ns
    for i in (5, len(tb) // 2, len(tb) - 5):  # start, middle, end: the same instants on both clocks
        j = int(np.argmin(np.abs(ta - tb[i])))
        assert abs(int(tb[i]) - int(ta[j])) < 0.2e9 / 100.0


def test_too_fast_a_drift_is_refused():
    a, b = rigid_pair("knee-flexion", duration_s=300.0, clock_offset_s=0.0)
    t = np.asarray(b.time_ns, dtype=np.int64)
    b = dataclasses.replace(b, time_ns=t + np.rint((t - t[0]) * 3e-3).astype(np.int64))  # 3000 ppm
    with pytest.raises(IngestError, match="drift apart faster than a clock does"):
        align_sensors({"thigh": a, "shank": b})
