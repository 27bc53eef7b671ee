"""One BROAD trial (optical truth) with a stated error bound for the paper's method and VQF."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from omotion.fusion import api
from omotion.fusion.metrics import summarize_errors

DATA = Path(os.environ.get("OMOTION_DATA") or Path(__file__).resolve().parents[2] / ".." / "shared" / "data")
TRIAL = DATA / "broad" / "data_hdf5" / "02_undisturbed_slow_rotation_B.hdf5"


@pytest.mark.dataset
def test_broad_undisturbed_slow_rotation_within_bound():
    if not TRIAL.is_file():
        pytest.skip(f"BROAD trial not found at {TRIAL}: dataset tests skipped")
    from omotion.ingest.broad import read_broad

    rec = read_broad(TRIAL)
    inputs = api.prepare_inputs(rec, None)
    res = {
        n: summarize_errors(api.run_filter(n, inputs), rec.truth.quat, rec.truth.movement)
        for n in ("paper", "ecompass", "vqf")
    }
    # bounds: the e-compass alone is far off (linear acceleration, no gyro); the paper's method must
    # improve on it by a wide margin; VQF as published is about 1.4° on this trial
    assert res["paper"].total_rmse_deg < 4.0, res["paper"]
    assert res["paper"].total_rmse_deg < 0.6 * res["ecompass"].total_rmse_deg
    assert res["vqf"].total_rmse_deg < 2.0, res["vqf"]
