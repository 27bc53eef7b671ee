"""BROAD as a benchmark: every trial of a folder, every filter (``omotion bench broad``).

:func:`broad` scores total, heading and inclination RMSE per filter and trial (movement samples, NaN
truth skipped) and the 2σ coverage where the filter reports a covariance, plus the mean over trials.
As BROAD's case study: no gyroscope-bias removal and no calibration.

Benchmarks are tables, never assertions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FusionError
from ..fusion.api import prepare_inputs, run_filter
from ..fusion.metrics import summarize_errors
from .common import filter_names


@dataclass(frozen=True)
class BroadRow:
    """One filter on one trial (``trial == "mean"`` for the average over trials)."""

    trial: str
    filter: str
    total_rmse_deg: float
    heading_rmse_deg: float
    inclination_rmse_deg: float
    coverage_2sigma_pct: float | None


def broad_trials(folder: str | Path) -> list[Path]:
    """The BROAD HDF5 trials under ``folder`` (or its ``data_hdf5/``), sorted."""
    folder = Path(folder)
    if (folder / "data_hdf5").is_dir():
        folder = folder / "data_hdf5"
    files = sorted(folder.glob("*.hdf5"))
    if not files:
        raise FusionError("no BROAD trials found", where=str(folder), expected="*.hdf5 files", found="none")
    return files


def broad(
    folder: str | Path, filters: Sequence[str] | None = None, trials: Sequence[str] | None = None
) -> list[BroadRow]:
    """Score every filter on every trial (no gyro-bias removal and no calibration, as BROAD's case study)."""
    from ..ingest.broad import read_broad

    names = filter_names(filters)
    rows: list[BroadRow] = []
    for path in broad_trials(folder):
        if trials and not any(path.stem.startswith(t) for t in trials):
            continue
        rec = read_broad(path)
        inputs = prepare_inputs(rec, None)
        for name in names:
            o = run_filter(name, inputs)
            s = summarize_errors(o, rec.truth.quat, rec.truth.movement)
            rows.append(
                BroadRow(
                    trial=path.stem,
                    filter=name,
                    total_rmse_deg=s.total_rmse_deg,
                    heading_rmse_deg=s.heading_rmse_deg,
                    inclination_rmse_deg=s.inclination_rmse_deg,
                    coverage_2sigma_pct=s.coverage_2sigma_pct,
                )
            )
    for name in names:
        mine = [r for r in rows if r.filter == name]
        if not mine:
            continue
        cov = [r.coverage_2sigma_pct for r in mine if r.coverage_2sigma_pct is not None]
        rows.append(
            BroadRow(
                trial="mean",
                filter=name,
                total_rmse_deg=float(np.mean([r.total_rmse_deg for r in mine])),
                heading_rmse_deg=float(np.mean([r.heading_rmse_deg for r in mine])),
                inclination_rmse_deg=float(np.mean([r.inclination_rmse_deg for r in mine])),
                coverage_2sigma_pct=float(np.mean(cov)) if cov else None,
            )
        )
    return rows
