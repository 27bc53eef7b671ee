"""The paper's Table I as a benchmark: library functions returning typed rows (``omotion bench table1``).

:func:`table1` runs the Table I protocol (true yaw 10°, pitch held at 30/60/70° and further at
80/85/89°), simulated with realistic noise and a stated calibration error; per filter and pitch level
the yaw estimate (mean over the hold), its error and ±2σ, beside the paper's published rows.
:func:`table1_end_to_end` runs the same protocol through the whole pipeline (calibration fitted by
omotion from the session and a sweep, every sensor error left in).

Benchmarks are tables, never assertions.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..conventions import DEG, wrap_angle
from ..errors import FusionError
from ..fusion.api import prepare_inputs, run_filter
from ..records import Calibration, GateResult, MagCalibration, Recording
from ..simulation import SensorModel, paper_protocol_schedule, simulate
from ..simulation import motions as sim_motions
from .common import filter_names

#: Table I of the paper: pitch (deg) -> (yaw estimate of its method, of the reference algorithm), deg.
PAPER_TABLE1 = {30.0: (10.25, 11.12), 60.0: (11.57, 12.38), 70.0: (12.64, 13.09)}
PAPER_TRUE_YAW_DEG = 10.0


@dataclass(frozen=True)
class Table1Row:
    """One filter at one pitch level: yaw mean over the hold, error vs 10°, mean reported ±2σ (deg)."""

    filter: str
    pitch_deg: float
    yaw_deg: float
    yaw_error_deg: float
    yaw_2sigma_deg: float | None
    paper_method_deg: float | None
    paper_reference_deg: float | None


@dataclass(frozen=True)
class Table1Setup:
    """What was simulated (printed with the table)."""

    seed: int
    sample_rate_hz: float
    sensor: str
    mag_offset_error_ut: tuple[float, float, float]
    mag_fitting_error_max: float
    gyro_bias_error_rad_s: tuple[float, float, float]


def table1_calibration(
    recording: Recording,
    *,
    seed: int,
    offset_error_ut: float = 0.02,
    fitting_error: float = 0.001,
    gyro_bias_error_rad_s: float = 0.01 * DEG,
) -> Calibration:
    """The simulator's true calibration with a seeded error (a realistic, good calibration).

    The defaults (0.02 µT, 0.1 %) are about the statistical error of an ellipsoid fit to a sweep of
    ~1000 samples with the typical sensor's 0.4 µT noise.

    Offset error: N(0, ``offset_error_ut``) µT per axis; fitting error: N(0, ``fitting_error``) per
    matrix entry (symmetric); gyro bias error N(0, ``gyro_bias_error_rad_s``) per axis.
    """
    p = recording.truth.params if recording.truth is not None else {}
    if "mag_offset_ut" not in p:
        raise FusionError(
            "recording has no simulated calibration truth",
            expected="a simulated recording",
            found="no truth params",
        )
    rng = np.random.default_rng(seed + 7919)
    off = np.asarray(p["mag_offset_ut"], dtype=float) + offset_error_ut * rng.standard_normal(3)
    e = fitting_error * rng.standard_normal((3, 3))
    fit = np.asarray(p["mag_fitting"], dtype=float) @ (np.eye(3) + 0.5 * (e + e.T))
    gb = np.asarray(
        p.get("gyr_bias_rad_s", [0, 0, 0]), dtype=float
    ) + gyro_bias_error_rad_s * rng.standard_normal(3)
    mag = MagCalibration(
        method="simulated-truth+error",
        offset_ut=off,
        fitting=fit,
        field_ut=float(p.get("field_ut", 48.0)),
        metrics={"dip_deg": float(p.get("dip_deg", 60.0))},
    )
    return Calibration(
        mag=mag,
        gyro_bias_rad_s=gb,
        gate=GateResult(verdict="pass"),
        source={"session": recording.info.session},
        device={"serial": recording.info.serial},
    )


def table1(
    filters: Sequence[str] | None = None,
    *,
    seed: int = 0,
    sample_rate_hz: float = 100.0,
    levels_deg: Sequence[float] = (30.0, 60.0, 70.0, 80.0, 85.0, 89.0),
    hold_s: float = 20.0,
    offset_error_ut: float = 0.02,
    fitting_error: float = 0.001,
    gyro_bias_error_rad_s: float = 0.01 * DEG,
) -> tuple[Table1Setup, list[Table1Row]]:
    """Run the Table I protocol (see module docstring); the last half of every hold is averaged.

    The sensor is :meth:`SensorModel.typical` with its accelerometer errors (bias, scale,
    misalignment) removed — the paper calibrates the magnetometer, not the accelerometer, and an
    uncalibrated accelerometer bias alone tilts the compass by more than the targets — so the
    errors left are noise, gyroscope bias and the magnetometer calibration error.
    """
    levels, duration = _protocol_levels(levels_deg, hold_s)
    sensor = dataclasses.replace(
        SensorModel.typical(),
        acc_bias_mps2=0.0,
        acc_scale=0.0,
        misalignment_rad=0.0,
        name="typical, accelerometer calibrated",
    )
    rec = simulate(
        "paper-protocol",
        duration_s=duration,
        sample_rate_hz=sample_rate_hz,
        seed=seed,
        sensor=sensor,
        levels_deg=levels,
    )
    cal = table1_calibration(
        rec,
        seed=seed,
        offset_error_ut=offset_error_ut,
        fitting_error=fitting_error,
        gyro_bias_error_rad_s=gyro_bias_error_rad_s,
    )
    schedule = paper_protocol_schedule(duration, levels_deg=levels)
    rows = _table1_rows(rec, cal, filters, schedule)
    setup = Table1Setup(
        seed=seed,
        sample_rate_hz=sample_rate_hz,
        sensor=sensor.name,
        mag_offset_error_ut=tuple(
            float(v) for v in np.round(cal.mag.offset_ut - np.asarray(rec.truth.params["mag_offset_ut"]), 4)
        ),
        mag_fitting_error_max=float(
            np.abs(
                cal.mag.fitting @ np.linalg.inv(np.asarray(rec.truth.params["mag_fitting"])) - np.eye(3)
            ).max()
        ),
        gyro_bias_error_rad_s=tuple(
            float(v)
            for v in np.round(cal.gyro_bias_rad_s - np.asarray(rec.truth.params["gyr_bias_rad_s"]), 6)
        ),
    )
    return setup, rows


def _protocol_levels(levels_deg: Sequence[float], hold_s: float) -> tuple[tuple[float, ...], float]:
    """The held pitch levels and the length (s) of a paper-protocol session with ``hold_s`` holds."""
    levels = tuple(float(v) for v in levels_deg)
    return levels, (len(levels) + 1) * hold_s + len(levels) * sim_motions.PAPER_TRANSITION_S


def _table1_rows(
    rec: Recording, cal: Calibration, filters: Sequence[str] | None, schedule
) -> list[Table1Row]:
    """Every filter's yaw over the last half of every hold of ``schedule`` (pitch 0 excluded)."""
    inputs = prepare_inputs(rec, cal)
    t = rec.t_s
    rows: list[Table1Row] = []
    for name in filter_names(filters):
        o = run_filter(name, inputs)
        yaw = np.deg2rad(o.euler_deg[:, 2])
        for seg in schedule:
            if seg.pitch_deg == 0.0:
                continue
            m = (t >= 0.5 * (seg.start_s + seg.stop_s)) & (t < seg.stop_s)
            ref = np.deg2rad(PAPER_TRUE_YAW_DEG)
            # circular mean of the yaw over the hold (robust to ±180° wrap)
            err = wrap_angle(yaw[m] - ref)
            mean_err = float(np.rad2deg(np.arctan2(np.nanmean(np.sin(err)), np.nanmean(np.cos(err)))))
            sig = None
            if o.sigma_deg is not None and np.isfinite(o.sigma_deg[m, 2]).any():
                sig = float(2.0 * np.nanmean(o.sigma_deg[m, 2]))
            paper = PAPER_TABLE1.get(seg.pitch_deg, (None, None))
            rows.append(
                Table1Row(
                    filter=name,
                    pitch_deg=seg.pitch_deg,
                    yaw_deg=PAPER_TRUE_YAW_DEG + mean_err,
                    yaw_error_deg=mean_err,
                    yaw_2sigma_deg=sig,
                    paper_method_deg=paper[0],
                    paper_reference_deg=paper[1],
                )
            )
    return rows


def table1_end_to_end(
    filters: Sequence[str] | None = None,
    *,
    seed: int = 0,
    sample_rate_hz: float = 100.0,
    levels_deg: Sequence[float] = (30.0, 60.0, 70.0, 80.0, 85.0, 89.0),
    hold_s: float = 20.0,
) -> tuple[Calibration, list[Table1Row]]:
    """Table I through the whole pipeline, nothing removed: the typical simulated sensor with every
    error (accelerometer bias, scale and cross-axis terms included), calibrated by
    :func:`omotion.calibration.calibrate` from the protocol session and a figure-8 sweep of the same
    simulated device, then fused (what ``omotion run`` does).
    """
    from ..calibration import calibrate

    levels, duration = _protocol_levels(levels_deg, hold_s)
    rec = simulate(
        "paper-protocol",
        duration_s=duration,
        sample_rate_hz=sample_rate_hz,
        seed=seed,
        device_seed=seed + 100,
        levels_deg=levels,
    )
    sweep = simulate("figure8", sample_rate_hz=sample_rate_hz, seed=seed + 1, device_seed=seed + 100)
    cal = calibrate(rec, sweep=sweep)
    return cal, _table1_rows(rec, cal, filters, paper_protocol_schedule(duration, levels_deg=levels))
