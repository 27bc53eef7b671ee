"""Analysis on known inputs: range of motion, repetitions, error tables, Table I, quality flags."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from report_helpers import make_session, protocol_profile
from scipy.spatial.transform import Rotation

from omotion.conventions import NS_PER_S, quat_from_euler, quat_to_euler, wxyz_to_xyzw
from omotion.errors import ReportError
from omotion.records import Orientation, QCFinding, Truth
from omotion.reports.analysis import (
    AnalysisParams,
    analyze_session,
    error_table,
    filter_differences,
    find_repetitions,
    pitch_plateaus,
    quality_flags,
    range_of_motion,
    table_one,
)
from omotion.reports.figures import envelope


def _orientation(
    euler_deg: np.ndarray, rate_hz: float = 100.0, name: str = "omotion", sigma=None, heading: bool = True
) -> Orientation:
    n = len(euler_deg)
    t_ns = (np.arange(n) * (NS_PER_S / rate_hz)).astype(np.int64)
    q = quat_from_euler(*np.deg2rad(euler_deg).T)
    e = np.rad2deg(quat_to_euler(q))
    if not heading:
        e[:, 2] = np.nan
    return Orientation(name, t_ns, q, e, sigma_deg=sigma, heading_available=heading)


def test_rom_and_repetitions_of_a_sinusoid():
    t = np.arange(0, 20, 0.01)
    pitch = 45 + 40 * np.sin(2 * np.pi * 0.25 * t)
    o = _orientation(np.column_stack([np.zeros_like(t), pitch, np.full_like(t, 10.0)]))
    rom = {r.axis: r for r in range_of_motion(o)}
    assert rom["pitch"].min_deg == pytest.approx(5.0, abs=0.01)
    assert rom["pitch"].max_deg == pytest.approx(85.0, abs=0.01)
    assert rom["pitch"].range_deg == pytest.approx(80.0, abs=0.02)
    assert rom["roll"].range_deg == pytest.approx(0.0, abs=1e-6)
    assert rom["yaw"].min_deg == pytest.approx(10.0, abs=1e-6)
    reps = find_repetitions(t, pitch, axis="pitch")
    assert reps.count == 5
    assert [r.peak_s for r in reps.repetitions] == pytest.approx([1, 5, 9, 13, 17], abs=0.011)
    # peak angular rate of 45 + 40 sin(ωt) is 40 ω deg/s
    assert reps.max_peak_rate_dps == pytest.approx(40 * 2 * np.pi * 0.25, rel=0.005)
    assert reps.rate_source == "angle"
    # full repetitions (trough to trough) have amplitude 80°
    assert reps.repetitions[2].amplitude_deg == pytest.approx(80.0, abs=0.05)
    assert reps.repetitions[2].start_s == pytest.approx(7.0, abs=0.011)
    assert reps.repetitions[2].end_s == pytest.approx(11.0, abs=0.011)


def test_repetitions_away_from_rest_and_tremor_not_counted():
    rng = np.random.default_rng(3)
    t = np.arange(0, 30, 0.01)
    # rest at 0°, 6 flexions down to -70° (negative direction), 3° tremor at 6 Hz and noise
    flex = -70 * np.clip(np.sin(2 * np.pi * 0.2 * t), 0, None) ** 2
    x = flex + 3 * np.sin(2 * np.pi * 6 * t) + 0.3 * rng.standard_normal(len(t))
    reps = find_repetitions(t, x, axis="pitch", rate_dps=np.full(len(t), 7.0))
    assert reps.direction == -1
    assert reps.count == 6
    assert reps.rate_source == "gyroscope"
    assert reps.max_peak_rate_dps == pytest.approx(7.0)
    assert all(60 < r.amplitude_deg < 80 for r in reps.repetitions)


def test_find_repetitions_errors_and_no_movement():
    with pytest.raises(ReportError, match=r"1-D arrays of one length.*found \(3,\) and \(2,\)"):
        find_repetitions(np.arange(3.0), np.zeros(2))
    t = np.arange(0, 10, 0.01)
    assert find_repetitions(t, 0.5 * np.sin(t)).count == 0


def test_yaw_range_is_unwrapped_across_180():
    t = np.arange(0, 10, 0.01)
    yaw = 170 + 20 * t / 10  # 170° → 190°, i.e. wraps to -170°
    o = _orientation(np.column_stack([np.zeros_like(t), np.zeros_like(t), yaw]))
    assert np.nanmin(o.euler_deg[:, 2]) < -165  # the stored yaw does wrap
    r = {x.axis: x for x in range_of_motion(o)}["yaw"]
    assert r.range_deg == pytest.approx(20 * t[-1] / 10, abs=1e-6)


def test_rom_without_heading_has_no_yaw():
    t = np.arange(0, 5, 0.01)
    o = _orientation(np.column_stack([np.zeros_like(t), 10 * np.sin(t), np.zeros_like(t)]), heading=False)
    assert [r.axis for r in range_of_motion(o)] == ["roll", "pitch"]


def test_error_table_against_known_offsets(session):
    rec, oris, _ = session
    tab = error_table(oris["madgwick"], rec.truth)  # madgwick = truth + 2° roll, + 1° yaw
    assert tab.n_samples == len(rec)
    assert tab.row("roll").rmse_deg == pytest.approx(2.0, abs=1e-6)
    assert tab.row("pitch").rmse_deg == pytest.approx(0.0, abs=1e-6)
    assert tab.row("yaw").rmse_deg == pytest.approx(1.0, abs=1e-6)
    assert tab.row("roll").max_deg == pytest.approx(2.0, abs=1e-6)
    # BROAD's total error against scipy's rotation algebra (the slow reference)
    r_est = Rotation.from_quat(wxyz_to_xyzw(oris["madgwick"].quat))
    r_true = Rotation.from_quat(wxyz_to_xyzw(rec.truth.quat))
    total = np.rad2deg((r_est * r_true.inv()).magnitude())
    assert tab.row("total").rmse_deg == pytest.approx(np.sqrt(np.mean(total**2)), rel=1e-9)
    assert tab.row("total").max_deg == pytest.approx(total.max(), rel=1e-9)
    mine = error_table(oris["omotion"], rec.truth)  # 0.5° noise per angle
    assert mine.row("pitch").rmse_deg == pytest.approx(0.5, rel=0.1)


def test_error_table_uses_movement_mask_and_checks_length(session):
    rec, oris, _ = session
    mov = np.zeros(len(rec), dtype=bool)
    mov[:100] = True
    tab = error_table(oris["omotion"], Truth(rec.truth.quat, mov))
    assert tab.n_samples == 100
    with pytest.raises(ReportError, match="truth and estimate differ in length"):
        error_table(oris["omotion"], Truth(rec.truth.quat[:10], mov[:10]))


def test_filter_differences(session):
    _, oris, _ = session
    (d,) = filter_differences(oris, "omotion")
    assert d.other == "madgwick"
    roll = next(r for r in d.rows if r.quantity == "roll")
    assert roll.rmse_deg == pytest.approx(np.sqrt(4 + 0.25), rel=0.1)
    with pytest.raises(ReportError, match="reference filter not among"):
        filter_differences(oris, "vqf")


def test_table_one_layout_from_truth_plateaus():
    t, pitch, bias, rate = protocol_profile()
    n = len(t)
    truth_e = np.column_stack([np.zeros(n), pitch, np.full(n, 10.0)])
    q_true = quat_from_euler(*np.deg2rad(truth_e).T)
    truth = Truth(q_true, np.ones(n, bool))
    sigma = np.tile([0.5, 0.5, 0.8], (n, 1))
    ours = _orientation(truth_e + np.column_stack([np.zeros(n), np.zeros(n), bias]), rate, sigma=sigma)
    ref = _orientation(truth_e + np.column_stack([np.zeros(n), np.zeros(n), 2 * bias]), rate, name="ref")
    holds = pitch_plateaus((ours.time_ns - ours.time_ns[0]) / NS_PER_S, pitch)
    assert [round(h[2]) for h in holds] == [0, 30, 60, 70]
    rows = table_one({"omotion": ours, "ref": ref}, truth)
    assert [round(r.level_deg) for r in rows] == [0, 30, 60, 70]
    for r, b in zip(rows, (0.0, 0.25, 1.57, 2.64), strict=True):
        assert r.true_yaw_deg == pytest.approx(10.0, abs=1e-6)
        assert r.true_pitch_deg == pytest.approx(r.level_deg, abs=1e-3)
        mine, theirs = r.entries
        assert mine.yaw_deg == pytest.approx(10.0 + b, abs=1e-6)
        assert mine.yaw_error_deg == pytest.approx(b, abs=1e-6)
        assert mine.yaw_2sigma_deg == pytest.approx(1.6)
        assert mine.two_sigma_source == "filter"
        assert theirs.yaw_error_deg == pytest.approx(2 * b, abs=1e-6)
        assert theirs.two_sigma_source == "spread"
        assert theirs.yaw_2sigma_deg == pytest.approx(0.0, abs=1e-6)  # constant over the hold
    # a given schedule gives the same levels
    sched = [(r.start_s, r.stop_s, r.level_deg) for r in rows]
    rows2 = table_one({"omotion": ours}, truth, schedule=sched)
    assert [r.entries[0].yaw_deg for r in rows2] == pytest.approx([r.entries[0].yaw_deg for r in rows])


def test_quality_flags(session):
    rec, oris, _ = session
    flags = {f.name: f for f in quality_flags(rec, oris["omotion"])}
    gap = flags["gap"]
    assert gap.count == 1
    assert gap.spans_s[0] == pytest.approx((4.99, 5.2), abs=1e-6)
    assert gap.percent_time == pytest.approx(100 * 0.2 / rec.duration_s, rel=1e-3)
    assert flags["mag_disturbed"].percent_time == pytest.approx(100 * 99 / 2000, abs=0.1)
    assert flags["acc_rejected"].count == 1
    assert flags["skipped_rows"].count == 2
    assert flags["saturation"].count == 5
    assert flags["saturation"].spans_s == ((9.2, pytest.approx(9.24)),)
    assert flags["saturation"].percent_time == pytest.approx(100 * 5 / 2000)
    # the share is of the samples saturated, not of the span from the first to the last of them
    spread = QCFinding("saturation", "warning", "gyr clipped", 12, (10,), (100, 1600))
    rec2 = dataclasses.replace(rec, qc=dataclasses.replace(rec.qc, findings=(spread,)))
    sat = {f.name: f for f in quality_flags(rec2, oris["omotion"])}["saturation"]
    assert sat.percent_time == pytest.approx(100 * 12 / 2000) and sat.spans_s[0][0] == pytest.approx(1.0)
    bad = dataclasses.replace(oris["omotion"], flags={"mag_disturbed": np.zeros(3, bool)})
    with pytest.raises(ReportError, match=r"flag has the wrong length.*expected \(2000,\), found \(3,\)"):
        quality_flags(rec, bad)


def test_params_validated():
    with pytest.raises(ReportError, match=r"AnalysisParams.rel_prominence.*found 1.5"):
        AnalysisParams(rel_prominence=1.5)


def test_analyze_session_picks_the_files_main_filter_and_finds_everything(session):
    rec, oris, cal = session
    # the main filter is the first one (the fused file's main: written first, its /state kept), as
    # omotion run's report takes it: not a preferred name (the paper's filter was preferred before, so
    # `omotion report` of a run's file put `paper` first where the run's own report put `smoother`)
    a = analyze_session(rec, {"omotion": oris["omotion"], "madgwick": oris["madgwick"]}, cal)
    assert a.main_filter == "omotion" and a.reference_filter == "madgwick"
    m = analyze_session(rec, {"madgwick": oris["madgwick"], "omotion": oris["omotion"]}, cal)
    assert m.main_filter == "madgwick" and m.reference_filter == "omotion"
    assert a.repetitions.axis == "pitch" and a.repetitions.count == 5
    assert a.calibration.verdict == "pass" and a.calibration.residual_ut == 0.5
    assert {e.filter for e in a.errors} == {"omotion", "madgwick"}
    assert a.table_one == ()  # a sinusoid is not the paper's protocol
    b = analyze_session(rec, oris, cal, main_filter="madgwick")
    assert b.main_filter == "madgwick" and b.reference_filter == "omotion"
    assert b.differences == ()  # with a truth, the errors against it (not between filters)
    c = analyze_session(dataclasses.replace(rec, truth=None), oris, cal, main_filter="madgwick")
    assert c.errors == () and c.differences[0].other == "omotion"
    with pytest.raises(ReportError, match="main filter not in the session"):
        analyze_session(rec, oris, cal, main_filter="vqf")
    with pytest.raises(ReportError, match="orientation length differs"):
        analyze_session(rec, {"omotion": dataclasses.replace(oris["omotion"], time_ns=rec.time_ns[:5])})


def test_envelope_keeps_every_extreme():
    rng = np.random.default_rng(7)
    n = 360_000
    t = np.arange(n) / 100.0
    y = rng.standard_normal(n)
    y[123_457] = 50.0  # a spike a stride would miss
    y[200_001] = -40.0
    y[5:9] = np.nan
    tt, yy = envelope(t, y, max_buckets=700)
    assert len(tt) == len(yy) == 1400
    assert np.nanmax(yy) == 50.0 and np.nanmin(yy) == -40.0
    assert np.all(np.diff(tt) >= 0)
    t2, y2 = envelope(t[:100], y[:100], max_buckets=700)
    assert len(t2) == 100  # short series unchanged


def test_make_session_fixture_is_seeded():
    a = make_session(seed=1)[1]["omotion"].euler_deg
    b = make_session(seed=1)[1]["omotion"].euler_deg
    assert np.array_equal(a, b)


def test_fitted_ellipsoid_outline_matches_the_projected_surface():
    from omotion.reports.figures import _ellipse_outline

    rng = np.random.default_rng(5)
    fitting = np.array([[1.1, 0.05, 0.0], [0.05, 0.9, 0.02], [0.0, 0.02, 1.05]])
    offset = np.array([12.0, -40.0, 7.0])
    b = 48.0
    # slow reference: many points of the raw-space ellipsoid {offset + F⁻¹ u : |u| = B}, projected
    u = rng.standard_normal((200_000, 3))
    u = b * u / np.linalg.norm(u, axis=1, keepdims=True)
    pts = offset + u @ np.linalg.inv(fitting).T
    for dims in ((0, 1), (0, 2), (1, 2)):
        x, y = _ellipse_outline(offset, np.linalg.inv(fitting), b, dims)
        assert x.max() == pytest.approx(pts[:, dims[0]].max(), abs=0.05)
        assert x.min() == pytest.approx(pts[:, dims[0]].min(), abs=0.05)
        assert y.max() == pytest.approx(pts[:, dims[1]].max(), abs=0.05)


def test_analysis_params_from_config(tmp_path):
    from omotion.reports.analysis import load_analysis_params

    # the shipped configs/reports.toml states the built-in defaults
    assert load_analysis_params() == AnalysisParams()
    p = tmp_path / "r.toml"
    p.write_text("[analysis]\nmin_prominence_deg = 20.0\n", encoding="utf-8")
    assert load_analysis_params(str(p)).min_prominence_deg == 20.0
    p.write_text("[analysis]\nmin_prominence = 20.0\n", encoding="utf-8")
    with pytest.raises(ReportError, match=r"unknown key\(s\) in \[analysis\]: min_prominence"):
        load_analysis_params(str(p))
