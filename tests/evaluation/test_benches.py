"""The benches as library functions: typed rows, filters under their registered names, BROAD from
../shared/data (skipped with a message when absent). Benchmarks are tables; these check the tables.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from omotion import evaluation
from omotion.fusion.base import registry

DATA = Path(os.environ.get("OMOTION_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))


def test_default_filters_are_the_registry_without_aliases():
    names = evaluation.default_filters()
    assert names == sorted(registry()) and "paper" in names and "omotion" not in names


def test_table1_rows_carry_the_registered_name_when_asked_by_the_old_one():
    with pytest.warns(DeprecationWarning, match="'omotion' is deprecated"):
        setup, rows = evaluation.table1(["omotion"], seed=0, hold_s=6.0, levels_deg=(30.0, 60.0))
    assert [r.filter for r in rows] == ["paper", "paper"]
    assert [r.pitch_deg for r in rows] == [30.0, 60.0]
    assert rows[0].paper_method_deg == evaluation.PAPER_TABLE1[30.0][0]
    assert all(abs(r.yaw_error_deg) < 5.0 and r.yaw_2sigma_deg is not None for r in rows)
    assert setup.seed == 0 and setup.sample_rate_hz == 100.0


def test_speed_rows_on_a_small_session():
    rows = evaluation.speed(["ecompass"], samples=3000, slow_subset=500, repeats=1)
    mine = rows[0]
    assert mine.name == "ecompass" and mine.samples == mine.timed_samples == 3000
    assert mine.samples_per_s > 0 and np.isfinite(mine.seconds)
    loop = rows[-1]  # the filterpy loop is always there, timed on the subset and extrapolated
    assert loop.name.startswith("peer: filterpy") and loop.timed_samples == 500
    assert "extrapolated" in loop.note


@pytest.mark.dataset
def test_broad_one_trial_and_the_mean_row():
    folder = DATA / "broad"
    if not (folder / "data_hdf5").is_dir():
        pytest.skip(f"BROAD data not found under {folder}")
    rows = evaluation.broad(folder, ["ecompass"], trials=["02_"])
    assert [(r.trial, r.filter) for r in rows] == [
        ("02_undisturbed_slow_rotation_B", "ecompass"),
        ("mean", "ecompass"),
    ]
    assert rows[0].total_rmse_deg == rows[1].total_rmse_deg > 0


def test_broad_without_trials_says_where():
    from omotion.errors import FusionError

    with pytest.raises(FusionError, match="no BROAD trials found"):
        evaluation.broad_trials(Path(__file__).parent)
