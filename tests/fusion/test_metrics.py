"""BROAD error metrics and the 2σ coverage, on hand-made estimates with known errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omotion.conventions import quat_from_rotvec, quat_mul
from omotion.errors import FusionError
from omotion.fusion import api
from omotion.fusion.metrics import coverage_2sigma_pct, summarize_errors

from .conftest import static


def _orientation_with_error(angle_rad, axis=(0.0, 0.0, 1.0), n=200, sigma_rad=None):
    rec = static([1.0, 0, 0, 0], n=n)
    o = api.fuse(rec, None, "ecompass")
    err = quat_from_rotvec(np.tile(np.asarray(axis) * angle_rad, (n, 1)))
    cov = None if sigma_rad is None else np.tile(np.eye(3) * sigma_rad**2 / 3.0, (n, 1, 1))
    return rec, dataclasses.replace(o, quat=quat_mul(err, rec.truth.quat), cov_rad2=cov)


def test_rmse_of_a_known_heading_error():
    rec, o = _orientation_with_error(np.deg2rad(2.0))
    s = summarize_errors(o, rec.truth.quat)
    assert s.total_rmse_deg == pytest.approx(2.0, abs=1e-9)
    assert s.heading_rmse_deg == pytest.approx(2.0, abs=1e-9)
    assert s.inclination_rmse_deg == pytest.approx(0.0, abs=1e-6)
    assert s.coverage_2sigma_pct is None and s.samples == 200


def test_movement_mask_and_nan_truth_are_respected():
    rec, o = _orientation_with_error(np.deg2rad(3.0), axis=(1.0, 0.0, 0.0))
    q = rec.truth.quat.copy()
    q[:50] = np.nan
    move = np.ones(len(q), dtype=bool)
    move[150:] = False
    s = summarize_errors(o, q, move)
    assert s.samples == 100 and s.inclination_rmse_deg == pytest.approx(3.0, abs=1e-9)
    with pytest.raises(FusionError, match="no movement sample"):
        summarize_errors(o, q, np.zeros(len(q), dtype=bool))
    with pytest.raises(FusionError, match="truth shape"):
        summarize_errors(o, q[:10])


def test_coverage_counts_errors_within_reported_2sigma():
    # total error 2°; 2σ total = 2·sqrt(trace) = 2·σ_total
    rec, o = _orientation_with_error(np.deg2rad(2.0), sigma_rad=np.deg2rad(1.5))  # 2σ = 3° ≥ 2°
    assert coverage_2sigma_pct(o, rec.truth.quat) == pytest.approx(100.0)
    assert summarize_errors(o, rec.truth.quat).coverage_2sigma_pct == pytest.approx(100.0)
    rec, o = _orientation_with_error(np.deg2rad(2.0), sigma_rad=np.deg2rad(0.5))  # 2σ = 1° < 2°
    assert coverage_2sigma_pct(o, rec.truth.quat) == pytest.approx(0.0)
    move = np.ones(len(rec.truth.quat), dtype=bool)
    move[:50] = False
    assert summarize_errors(o, rec.truth.quat, move).coverage_2sigma_pct == pytest.approx(0.0)
