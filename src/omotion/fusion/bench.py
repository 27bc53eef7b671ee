"""Fusion benchmarks as library functions returning typed rows (the CLI and ``benchmarks/`` print them).

* :func:`table1` — the paper's Table I protocol (true yaw 10°, pitch held at 30/60/70° and further at
  80/85/89°), simulated with realistic noise and a stated calibration error; per filter and pitch level
  the yaw estimate (mean over the hold), its error and ±2σ, beside the paper's published rows.
* :func:`broad` — every BROAD trial of a folder: total, heading and inclination RMSE per filter and
  trial (movement samples, NaN truth skipped) and the 2σ coverage where the filter reports a covariance.
* :func:`speed` — samples/s of every filter on one simulated session (1 M samples by default), beside
  VQF's ``updateBatch``, imufusion, ``ahrs`` Madgwick and a filterpy ``KalmanFilter`` loop; slow peers
  are timed on a subset and extrapolated (the row says so).

Benchmarks are tables, never assertions.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..conventions import DEG, quat_to_euler, wrap_angle
from ..errors import FusionError
from ..records import Calibration, GateResult, MagCalibration, Recording
from .api import filter_params, prepare_inputs, run_filter
from .base import registry
from .metrics import summarize_errors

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


def default_filters() -> list[str]:
    """Every registered filter, sorted by name."""
    return sorted(registry())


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
    from ..ingest.sim_sensor import SensorModel
    from ..ingest.simulator import paper_protocol_schedule, simulate

    levels, duration = _protocol_levels(levels_deg, hold_s)
    sensor = dataclasses.replace(
        SensorModel.typical(),
        acc_bias_mps2=0.0,
        acc_scale=0.0,
        misalignment_rad=0.0,
        name="typical, accelerometer calibrated",
    )
    rec = simulate("paper-protocol", duration_s=duration, sample_rate_hz=sample_rate_hz, seed=seed,
                   sensor=sensor, levels_deg=levels)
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
    from ..ingest import sim_motions

    levels = tuple(float(v) for v in levels_deg)
    return levels, (len(levels) + 1) * hold_s + len(levels) * sim_motions.PAPER_TRANSITION_S


def _table1_rows(rec: Recording, cal: Calibration, filters: Sequence[str] | None,
                 schedule) -> list[Table1Row]:
    """Every filter's yaw over the last half of every hold of ``schedule`` (pitch 0 excluded)."""
    inputs = prepare_inputs(rec, cal)
    t = rec.t_s
    rows: list[Table1Row] = []
    for name in filters or default_filters():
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
    simulated device, then fused (what ``omotion run`` does)."""
    from ..calibration import calibrate
    from ..ingest.simulator import paper_protocol_schedule, simulate

    levels, duration = _protocol_levels(levels_deg, hold_s)
    rec = simulate("paper-protocol", duration_s=duration, sample_rate_hz=sample_rate_hz, seed=seed,
                   device_seed=seed + 100, levels_deg=levels)
    sweep = simulate("figure8", sample_rate_hz=sample_rate_hz, seed=seed + 1, device_seed=seed + 100)
    cal = calibrate(rec, sweep=sweep)
    return cal, _table1_rows(rec, cal, filters, paper_protocol_schedule(duration, levels_deg=levels))


# ------------------------------------------------------------------------------------------------
# BROAD
# ------------------------------------------------------------------------------------------------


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

    names = list(filters or default_filters())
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


# ------------------------------------------------------------------------------------------------
# speed
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SpeedRow:
    """Throughput of one implementation; ``timed_samples < samples`` means extrapolated."""

    name: str
    samples: int
    timed_samples: int
    seconds: float
    samples_per_s: float
    note: str = ""


def speed_session(samples: int = 1_000_000, *, seed: int = 0, rate_hz: float = 100.0) -> Recording:
    """A simulated session of ``samples`` samples (slow rotations, typical sensor)."""
    from ..ingest.simulator import simulate

    return simulate("slow-rotation", duration_s=samples / rate_hz, sample_rate_hz=rate_hz, seed=seed)


def _time(fn, n_timed: int, n_total: int, name: str, note: str = "", repeats: int = 1) -> SpeedRow:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    dt = float(np.median(times))
    rate = n_timed / dt if dt > 0 else float("inf")
    if repeats > 1:
        note = (note + "; " if note else "") + f"median of {repeats} runs"
    if n_timed < n_total:
        note = (note + "; " if note else "") + f"timed on {n_timed} samples, extrapolated"
    return SpeedRow(
        name=name,
        samples=n_total,
        timed_samples=n_timed,
        seconds=dt * n_total / n_timed,
        samples_per_s=rate,
        note=note,
    )


def speed(
    filters: Sequence[str] | None = None,
    *,
    samples: int = 1_000_000,
    slow_subset: int = 20_000,
    seed: int = 0,
    recording: Recording | None = None,
    repeats: int = 3,
) -> list[SpeedRow]:
    """Samples/s of each filter and of the peer implementations on one session (one run).

    Whole-session implementations are timed ``repeats`` times (median) after one untimed run on the
    same data (compilation, and the first touch of fresh memory, which is slow in some virtual
    machines); the per-sample Python ones once on ``slow_subset`` samples.
    """
    rec = recording if recording is not None else speed_session(samples, seed=seed)
    n = len(rec)
    inputs = prepare_inputs(rec, None)
    sub = prepare_inputs(_head(rec, min(slow_subset, n)), None)
    rows: list[SpeedRow] = []
    slow = {"imufusion"}
    for name in filters or default_filters():
        params = filter_params(name)
        spec = registry()[name]
        if name in slow:
            spec.run(sub, params)  # warm-up
            rows.append(
                _time(
                    lambda s=spec, p=params: s.run(sub, p),
                    len(sub.time_ns),
                    n,
                    name,
                    "one Python call per sample",
                )
            )
            continue
        spec.run(sub, params)  # compile
        spec.run(inputs, params)  # warm up: the first touch of fresh memory is slow on some machines
        rows.append(_time(lambda s=spec, p=params: s.run(inputs, p), n, n, name, repeats=repeats))
    # peers, raw library calls on the same data
    try:
        import vqf

        g, a, m = (np.ascontiguousarray(x) for x in (inputs.gyr, inputs.acc, np.nan_to_num(inputs.mag)))
        vqf.VQF(1.0 / inputs.sample_rate_hz).updateBatch(g, a, m)  # warm up, as above
        rows.append(
            _time(
                lambda: vqf.VQF(1.0 / inputs.sample_rate_hz).updateBatch(g, a, m),
                n,
                n,
                "peer: vqf.VQF.updateBatch (C++)",
                repeats=repeats,
            )
        )
    except ImportError:
        pass
    try:
        from ahrs.filters import Madgwick

        k = min(slow_subset, n)
        rows.append(
            _time(
                lambda: Madgwick(
                    gyr=sub.gyr[:k],
                    acc=sub.acc[:k],
                    mag=np.nan_to_num(sub.mag[:k]),
                    frequency=inputs.sample_rate_hz,
                ),
                k,
                n,
                "peer: ahrs Madgwick",
                "pure Python",
            )
        )
    except ImportError:
        pass
    rows.append(_filterpy_loop_row(sub, n))
    return rows


def _head(rec: Recording, k: int) -> Recording:
    return dataclasses.replace(
        rec,
        time_ns=rec.time_ns[:k],
        acc=rec.acc[:k],
        gyr=rec.gyr[:k],
        mag=None if rec.mag is None else rec.mag[:k],
        truth=None,
        extra={},
    )


def _filterpy_loop_row(sub, n_total: int) -> SpeedRow:
    """One filterpy KalmanFilter (3 states, 2 measurements: the paper's model) per sample, 3 angles."""
    from filterpy.kalman import KalmanFilter

    from .paper import process_noise

    k = len(sub.time_ns)
    z = np.stack([quat_to_euler(np.tile([1.0, 0, 0, 0], (k, 1)))[:, 0], sub.gyr[:, 0]], axis=1)

    def loop():
        kfs = [KalmanFilter(dim_x=3, dim_z=2) for _ in range(3)]
        Q = np.empty((3, 3))
        for kf in kfs:
            kf.H = np.array([[1.0, 0, 0], [0, 1.0, 1.0]])
            kf.R = np.diag([1e-4, 1e-4])
        for i in range(k):
            dt = sub.dt_s[i]
            F = np.array([[1.0, -dt, 0], [0, 1, 0], [0, 0, 1]])
            process_noise(dt, 100.0, 2.5e-7, Q)
            for kf in kfs:
                kf.predict(F=F, Q=Q)
                kf.update(z[i])

    return _time(
        loop, k, n_total, "peer: filterpy KalmanFilter loop (paper model, 3 angles)", "per-sample Python"
    )
