"""Seeded, deterministic simulator of O-Motion sessions with known truth (``omotion simulate``).

:func:`simulate` builds a smooth truth orientation ``q(t)`` (wxyz, sensor → ENU) for a named motion
(:data:`MOTIONS`, trajectories in :mod:`omotion.simulation.motions`), derives from it what an ideal
sensor measures and then applies a :class:`SensorModel` (:mod:`omotion.simulation.sensor`):

* gyroscope: the sensor-frame angular velocity ``ω = 2·vec(q* ⊗ q̇)``, the instantaneous rate at
  each sample time;
* accelerometer: the specific force ``Rᵀ(a_lin + (0, 0, g))``, ``g = 9.80665`` m/s² (at rest it
  reads +g on the axis pointing up);
* magnetometer: ``Rᵀ m_E`` with ``m_E = B·(0, cos dip, −sin dip)`` µT (ENU: north component, pointing
  down for a positive dip), plus earth-fixed disturbance episodes, then ``m_raw = S·m + h``;
  the calibration of DESIGN §6 recovers it with ``FITTING = S⁻¹``, ``OFFSET = h``.

then noise, biases (gyro random walk), scale/misalignment, saturation, dropped samples. The result is
a :class:`~omotion.records.Recording` whose ``truth`` holds the quaternion, the movement mask and the
true errors (``Truth.params``, JSON-able; key list in :func:`simulate`). The same arguments and seed
give byte-identical arrays: every random component has its own generator spawned from the seed, so
changing one option (say the drop rate) does not change the noise of the others.

:func:`save_truth` / :func:`load_truth` (from :mod:`omotion.ingest.truth`, which owns the format) write
and read the ``<stem>.truth.npz`` sidecar beside a raw export (written byte-reproducibly: fixed zip
timestamps); :data:`VARIANTS` names the raw-export variants of DESIGN §4 that ``omotion simulate
--variant`` writes.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..conventions import DEG, NS_PER_S, STANDARD_GRAVITY, quat_conj, quat_rotate
from ..errors import ConfigError
from ..ingest.truth import load_truth, load_truth_arrays, save_truth, truth_path
from ..records import Recording, SessionInfo, Truth
from .motions import (
    MOTION_SPECS,
    PAPER_PITCH_LEVELS_DEG,
    PAPER_YAW_DEG,
    MotionSpec,
    ScheduleSegment,
    Trajectory,
    paper_protocol_schedule,
    smoothstep,
)
from .sensor import MagDisturbance, SensorModel, auto_disturbances

__all__ = [
    "MOTIONS",
    "PAPER_PITCH_LEVELS_DEG",
    "PAPER_YAW_DEG",
    "VARIANT_SPECS",
    "MagDisturbance",
    "ScheduleSegment",
    "SensorModel",
    "disturbance_mask",
    "load_truth",
    "load_truth_arrays",
    "paper_protocol_schedule",
    "save_truth",
    "sensor_from_option",
    "simulate",
    "truth_path",
]

#: motion name → one-line description (``omotion simulate --list``).
MOTIONS: dict[str, str] = {name: spec.description for name, spec in MOTION_SPECS.items()}

#: Raw-export variants of DESIGN §4 by name: keyword arguments of
#: :class:`omotion.ingest.rawwrite.RawVariant` (:data:`VARIANTS` holds the built objects).
VARIANT_SPECS: dict[str, dict[str, Any]] = {
    "default": {},
    "semicolon-decimal-comma": {"delimiter": ";", "decimal_comma": True},
    "tab": {"delimiter": "\t"},
    # the 32-bit µs device counter starts 1 s before it wraps
    "timestamp-wrap": {"time_column": "timestamp_us", "timestamp_us_start": 2**32 - 1_000_000},
    "mag-lower-rate": {"mag_every": 4},
    "bom-crlf": {"bom": True, "crlf": True, "trailing_blank_lines": 2},
    "truncated": {"truncate_last_line": True},
    "extra-columns": {"extra_columns": True},
    "lsb": {"acc_unit": "lsb", "gyr_unit": "lsb", "mag_unit": "lsb"},
    "si-units": {"acc_unit": "m/s2", "gyr_unit": "rad/s", "mag_unit": "nT"},
}

#: Movement mask thresholds: moving where |ω| or |a_lin| exceeds them.
MOVING_RATE_RAD_S = 0.01
MOVING_ACC_MPS2 = 0.05

_DEVICE = "O-Motion 9DOF AHRS (simulated)"


def __getattr__(name: str) -> Any:
    # VARIANTS needs the raw writer's RawVariant; built on first use so that importing the simulator
    # never depends on the writer module.
    if name == "VARIANTS":
        from ..ingest.rawwrite import RawVariant

        variants = {k: RawVariant(**v) for k, v in VARIANT_SPECS.items()}
        globals()["VARIANTS"] = variants
        return variants
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# --------------------------------------------------------------------------------------------------
# simulate
# --------------------------------------------------------------------------------------------------


def _start_time_ns(start_time: str) -> int:
    try:
        t = _dt.datetime.fromisoformat(start_time)
    except (TypeError, ValueError) as exc:
        raise ConfigError(
            "invalid start_time",
            expected="ISO 8601 with a UTC offset, e.g. 2026-03-14T10:22:05+03:00",
            found=repr(start_time),
        ) from exc
    if t.tzinfo is None:
        raise ConfigError(
            "start_time has no UTC offset",
            expected="ISO 8601 with a UTC offset, e.g. 2026-03-14T10:22:05+03:00",
            found=repr(start_time),
        )
    d = t - _dt.datetime(1970, 1, 1, tzinfo=_dt.UTC)
    return (d.days * 86_400 + d.seconds) * NS_PER_S + d.microseconds * 1000


def _mag_every(sample_rate_hz: float, mag_rate_hz: float | None) -> int:
    if mag_rate_hz is None:
        return 1
    if not (mag_rate_hz > 0 and mag_rate_hz <= sample_rate_hz):
        raise ConfigError(
            "invalid magnetometer rate",
            expected=f"0 < mag_rate_hz ≤ {sample_rate_hz:g}",
            found=repr(mag_rate_hz),
        )
    k = sample_rate_hz / mag_rate_hz
    if abs(k - round(k)) > 1e-6:
        raise ConfigError(
            "magnetometer rate must divide the sample rate",
            expected=f"sample_rate_hz / mag_rate_hz an integer ({sample_rate_hz:g} Hz / k)",
            found=f"{sample_rate_hz:g} / {mag_rate_hz:g} = {k:.4g}",
        )
    return int(round(k))


def _axis_matrix(rng: np.random.Generator, scale_std: float, mis_std: float) -> np.ndarray:
    scale = rng.normal(0.0, 1.0, 3) * scale_std
    mis = rng.normal(0.0, 1.0, (3, 3)) * mis_std
    np.fill_diagonal(mis, 0.0)
    return (np.eye(3) + np.diag(scale)) @ (np.eye(3) + mis)


def _clip(a: np.ndarray, limit: float | None) -> tuple[np.ndarray, int]:
    if limit is None:
        return a, 0
    hit = np.abs(a) >= limit
    return np.clip(a, -limit, limit), int(hit.any(axis=1).sum())


def _disturbance_field(t_s: np.ndarray, episodes: Sequence[MagDisturbance]) -> np.ndarray:
    d = np.zeros((len(t_s), 3))
    for ep in episodes:
        w = smoothstep((t_s - ep.start_s) / ep.ramp_s) * (
            1.0 - smoothstep((t_s - (ep.stop_s - ep.ramp_s)) / ep.ramp_s)
        )
        d += w[:, None] * np.asarray(ep.field_ut)
    return d


def simulate(
    motion: str,
    *,
    duration_s: float | None = None,
    sample_rate_hz: float = 100.0,
    seed: int = 0,
    sensor: SensorModel | None = None,
    mag_rate_hz: float | None = None,
    field_ut: float = 48.0,
    dip_deg: float = 60.0,
    disturbances: Sequence[MagDisturbance] | str | None = None,
    linear_acc: bool = True,
    session: str | None = None,
    subject: str = "SIM01",
    start_time: str = "2026-03-14T10:22:05+03:00",
    device_seed: int | None = None,
    levels_deg: Sequence[float] | None = None,
) -> Recording:
    """Simulate one O-Motion session with known truth.

    Parameters
    ----------
    motion : str
        A key of :data:`MOTIONS`.
    duration_s : float, optional
        Length in s (default: the motion's own, e.g. 164 s for ``paper-protocol``);
        ``N = round(duration_s · sample_rate_hz)`` samples. The paper protocol scales its holds;
        knee-flexion and arm-raise fit as many repetitions as the duration holds; the rotation and
        static-pose patterns repeat (slowed < 2× to fit) or, when shorter than one pattern, are cut
        short: a motion never runs faster than designed.
    sample_rate_hz : float
        Accelerometer/gyroscope rate, Hz.
    seed : int
        Seed of every random choice of the session (motion details, noise, bias walk, drops,
        disturbances) and, unless ``device_seed`` is given, of the device's errors.
    device_seed : int, optional
        Seed of the device's own errors: hard and soft iron, accelerometer bias, initial gyro bias,
        scale and misalignment. Sessions with the same device seed (and sensor model) come from the
        same device, whatever their motion or session seed: a figure-8 sweep calibrates them all.
        Default: ``seed``.
    sensor : SensorModel, optional
        Sensor errors; default :meth:`SensorModel.typical`. :meth:`SensorModel.ideal` gives exact values.
    mag_rate_hz : float, optional
        Magnetometer rate (an integer divisor of ``sample_rate_hz``); rows between magnetometer samples
        are NaN in ``Recording.mag``. Default: the sample rate.
    field_ut, dip_deg : float
        Local geomagnetic field strength (µT) and dip (inclination, degrees, positive down); the
        defaults are Ankara-like.
    disturbances : sequence of MagDisturbance, "auto" or None
        Magnetic disturbance episodes (earth-fixed added field); ``"auto"`` draws them
        (:func:`~omotion.simulation.sensor.auto_disturbances`); None: none.
    linear_acc : bool
        Include the motion's linear acceleration in the accelerometer (False: gravity only).
    levels_deg : sequence of float, optional
        ``paper-protocol`` only: its pitch levels in degrees (default
        :data:`PAPER_PITCH_LEVELS_DEG`); the holds are then laid out by :func:`paper_protocol_schedule`
        with the same arguments.
    session, subject, start_time : str
        Session metadata; ``session`` defaults to ``"<subject>-<motion>"``; ``start_time`` is ISO 8601
        with its UTC offset (the recording's clock; never the machine's).

    Returns
    -------
    Recording
        ``time_ns`` (N,) int64 UTC epoch ns; ``acc`` (N, 3) m/s², ``gyr`` (N, 3) rad/s, ``mag`` (N, 3) µT,
        sensor frame; ``truth.quat`` (N, 4) wxyz sensor → ENU, unit norm, sign continuous in time
        (not forced to w ≥ 0: compare rotations, not components); ``truth.movement`` (N,) True where
        |ω| > 0.01 rad/s or |a_lin| > 0.05 m/s². ``truth.params`` keys: ``motion``, ``motion_params``
        (schedule, repetitions...), ``seed``, ``sample_rate_hz``, ``mag_rate_hz``, ``duration_s``,
        ``sensor_model``, ``field_ut``, ``dip_deg``, ``field_enu_ut``, ``hard_iron_ut``, ``soft_iron``,
        ``mag_offset_ut`` (= h), ``mag_fitting`` (= S⁻¹), ``acc_bias_mps2``, ``acc_matrix``,
        ``gyr_matrix``, ``gyr_bias_rad_s`` (initial), ``gyr_bias_mean_rad_s``, ``gyr_bias_final_rad_s``,
        ``gyr_bias_min_rad_s``, ``gyr_bias_max_rad_s``, ``disturbances`` (episodes in s),
        ``linear_acc``, ``dropped_count``, ``dropped_times_s`` (first 1000), ``saturated_samples``.

    Raises
    ------
    ConfigError
        Unknown motion, invalid rate, duration, field or start time.
    """
    if motion not in MOTION_SPECS:
        raise ConfigError(
            "unknown motion",
            where="simulate",
            expected=f"one of {', '.join(MOTION_SPECS)}",
            found=repr(motion),
        )
    spec: MotionSpec = MOTION_SPECS[motion]
    if not (isinstance(sample_rate_hz, int | float) and 0 < sample_rate_hz <= 10_000):
        raise ConfigError(
            "invalid sample rate", expected="0 < sample_rate_hz ≤ 10000", found=repr(sample_rate_hz)
        )
    duration = spec.default_duration_s if duration_s is None else float(duration_s)
    if not (np.isfinite(duration) and spec.min_duration_s <= duration <= 7 * 86_400):
        raise ConfigError(
            f"invalid duration for motion {motion!r}",
            expected=f"{spec.min_duration_s:g} s ≤ duration ≤ 7 days",
            found=f"{duration_s!r} s",
        )
    if not (field_ut > 0 and np.isfinite(field_ut)) or not -90.0 <= dip_deg <= 90.0:
        raise ConfigError(
            "invalid geomagnetic field",
            expected="field_ut > 0 and −90 ≤ dip_deg ≤ 90",
            found=f"field_ut={field_ut!r}, dip_deg={dip_deg!r}",
        )
    sensor = SensorModel.typical() if sensor is None else sensor
    if not isinstance(sensor, SensorModel):
        raise ConfigError("invalid sensor model", expected="a SensorModel", found=type(sensor).__name__)
    mag_every = _mag_every(float(sample_rate_hz), mag_rate_hz)
    t0_ns = _start_time_ns(start_time)
    for name, value in (("seed", seed), ("device_seed", device_seed)):
        if value is not None and (not isinstance(value, int | np.integer) or value < 0):
            raise ConfigError(f"invalid {name}", expected="an integer ≥ 0", found=repr(value))

    options: dict[str, Any] = {}
    if levels_deg is not None:
        if "levels_deg" not in spec.options:
            raise ConfigError(
                f"levels_deg does not apply to motion {motion!r}",
                expected="levels_deg only with motion 'paper-protocol'",
                found=f"levels_deg={list(levels_deg)!r}",
            )
        options["levels_deg"] = tuple(float(v) for v in levels_deg)
        try:
            paper_protocol_schedule(duration, levels_deg=options["levels_deg"])
        except ValueError as exc:
            raise ConfigError(str(exc), where="simulate") from exc

    # one generator per component; the device's own errors (iron, biases, axis matrices) come from
    # the device seed, everything that varies from session to session from the session seed
    session_names = ("motion", "acc_noise", "gyr_noise", "mag_noise", "gyr_walk", "drop", "disturb")
    device_names = ("acc", "gyr", "mag")
    dseed = int(seed) if device_seed is None else int(device_seed)
    children = np.random.SeedSequence([int(seed), 0]).spawn(len(session_names)) + np.random.SeedSequence(
        [dseed, 1]
    ).spawn(len(device_names))
    rngs = {
        name: np.random.default_rng(child)
        for name, child in zip(session_names + device_names, children, strict=True)
    }

    if isinstance(disturbances, str):
        if disturbances != "auto":
            raise ConfigError(
                "invalid disturbances",
                expected="'auto', None or a sequence of MagDisturbance",
                found=repr(disturbances),
            )
        episodes = auto_disturbances(duration, rngs["disturb"])
    else:
        episodes = tuple(disturbances or ())
        if not all(isinstance(e, MagDisturbance) for e in episodes):
            raise ConfigError(
                "invalid disturbances",
                expected="MagDisturbance episodes",
                found=", ".join(type(e).__name__ for e in episodes),
            )

    # truth ----------------------------------------------------------------------------------------
    rel_ns = device_clock_ns(int(round(duration * sample_rate_hz)), sample_rate_hz)
    t = rel_ns / NS_PER_S
    traj, motion_params = spec.build(duration, rngs["motion"], **options)
    q, moving, meas = measure_trajectory(
        traj, t, sample_rate_hz, sensor, rngs, linear_acc, mag_every, field_ut, dip_deg, episodes
    )
    acc, gyr, mag, keep = meas.acc, meas.gyr, meas.mag, meas.keep

    # truth record ----------------------------------------------------------------------------------
    mag_rate = float(sample_rate_hz) / mag_every
    params: dict[str, Any] = {
        # the simulator's identifier in every truth record: kept from before the move to
        # omotion.simulation so that the same arguments still give the same bytes (truth.npz, MCAP)
        "simulator": "omotion.ingest.simulator",
        "motion": motion,
        "motion_params": motion_params,
        "seed": int(seed),
        "device_seed": dseed,
        "sample_rate_hz": float(sample_rate_hz),
        "mag_rate_hz": mag_rate,
        "duration_s": duration,
        "sensor_model": sensor.to_dict(),
        "field_ut": float(field_ut),
        "dip_deg": float(dip_deg),
        **meas.device_params,
        "disturbances": [e.to_dict() for e in episodes],
        "linear_acc": bool(linear_acc),
        **meas.sample_params,
    }
    time_ns = t0_ns + rel_ns[keep]
    info = SessionInfo(
        session=session or f"{subject}-{motion}",
        subject=subject,
        activity=spec.description,
        device=_DEVICE,
        serial=f"SIM-{dseed:05d}",
        firmware="simulator",
        start_time=start_time,
        start_time_ns=t0_ns,
        source_format="simulator",
        nominal_rate_hz=float(sample_rate_hz),
        measured_rate_hz=float(NS_PER_S / np.median(np.diff(time_ns))) if len(time_ns) > 1 else None,
        mag_rate_hz=mag_rate,
        extra={
            "motion": motion,
            "seed": str(int(seed)),
            "device_seed": str(dseed),
            "sensor_model": sensor.name,
        },
    )
    truth = Truth(quat=q[keep], movement=moving[keep], source="simulator", params=params)
    return Recording(time_ns=time_ns, acc=acc[keep], gyr=gyr[keep], mag=mag[keep], info=info, truth=truth)


@dataclass(frozen=True)
class Measured:
    """What the simulated sensor reports for a truth trajectory (:func:`measure`).

    ``acc`` (N, 3) m/s², ``gyr`` (N, 3) rad/s, ``mag`` (N, 3) µT, sensor frame, before dropping samples;
    ``keep`` (N,) bool, False for the samples the transport drops; ``device_params`` / ``sample_params``
    the truth-params entries (JSON-able) of the device's errors and of the per-sample events, in the
    order :func:`simulate` writes them.
    """

    acc: np.ndarray
    gyr: np.ndarray
    mag: np.ndarray
    keep: np.ndarray
    device_params: dict[str, Any]
    sample_params: dict[str, Any]


#: The generators :func:`measure` draws from, by name (each its own stream, see :func:`simulate`).
MEASURE_RNG_NAMES = ("acc_noise", "gyr_noise", "mag_noise", "gyr_walk", "drop", "acc", "gyr", "mag")


def measure(
    t: np.ndarray,
    q: np.ndarray,
    omega: np.ndarray,
    a_lin: np.ndarray,
    *,
    sample_rate_hz: float,
    sensor: SensorModel,
    rngs: dict[str, np.random.Generator],
    mag_every: int = 1,
    field_ut: float = 48.0,
    dip_deg: float = 60.0,
    episodes: Sequence[MagDisturbance] = (),
) -> Measured:
    """The measurement model of :mod:`omotion.simulation.sensor` applied to a truth trajectory.

    ``t`` (N,) s from the first sample; ``q`` (N, 4) wxyz sensor → ENU (unit); ``omega`` (N, 3) rad/s
    sensor frame; ``a_lin`` (N, 3) m/s² ENU; ``sample_rate_hz`` the rate the bias walk is stepped at.
    ``rngs`` holds one generator per name of :data:`MEASURE_RNG_NAMES`. The one owner of "truth →
    what the sensor measures": :func:`simulate` and the body-chain simulator
    (:mod:`omotion.simulation.chain`) both call it.
    """
    n = len(t)
    k = np.arange(n, dtype=np.int64)
    q_inv = quat_conj(q)

    # accelerometer ---------------------------------------------------------------------------------
    f_earth = a_lin + np.array([0.0, 0.0, STANDARD_GRAVITY])
    f_sensor = quat_rotate(q_inv, f_earth)
    ra = rngs["acc"]
    acc_m = _axis_matrix(ra, sensor.acc_scale, sensor.misalignment_rad)
    acc_b = ra.normal(0.0, 1.0, 3) * sensor.acc_bias_mps2
    acc = f_sensor @ acc_m.T + acc_b + rngs["acc_noise"].normal(0.0, 1.0, (n, 3)) * sensor.acc_noise_mps2

    # gyroscope -------------------------------------------------------------------------------------
    rg = rngs["gyr"]
    gyr_m = _axis_matrix(rg, sensor.gyr_scale, sensor.misalignment_rad)
    b0 = rg.normal(0.0, 1.0, 3) * sensor.gyr_bias_rad_s
    steps = rngs["gyr_walk"].normal(0.0, 1.0, (n, 3)) * (
        sensor.gyr_bias_walk_rad_s2 * np.sqrt(1.0 / sample_rate_hz)
    )
    steps[0] = 0.0
    gyr_bias = b0 + np.cumsum(steps, axis=0)
    gyr = omega @ gyr_m.T + gyr_bias + rngs["gyr_noise"].normal(0.0, 1.0, (n, 3)) * sensor.gyr_noise_rad_s

    # magnetometer ----------------------------------------------------------------------------------
    dip = dip_deg * DEG
    m_e = field_ut * np.array([0.0, np.cos(dip), -np.sin(dip)])
    m_true = quat_rotate(q_inv, m_e + _disturbance_field(t, episodes))
    rm = rngs["mag"]
    hard = (
        np.asarray(sensor.hard_iron_ut)
        if sensor.hard_iron_ut is not None
        else rm.normal(0.0, 1.0, 3) * sensor.hard_iron_std_ut
    )
    if sensor.soft_iron is not None:
        soft = np.asarray(sensor.soft_iron)
    else:
        e = rm.normal(0.0, 1.0, (3, 3)) * sensor.soft_iron_std
        soft = np.eye(3) + 0.5 * (e + e.T)
    mag = m_true @ soft.T + hard + rngs["mag_noise"].normal(0.0, 1.0, (n, 3)) * sensor.mag_noise_ut

    # saturation, lower magnetometer rate, dropped samples ------------------------------------------
    acc, sat_acc = _clip(acc, sensor.acc_range_mps2)
    gyr, sat_gyr = _clip(gyr, sensor.gyr_range_rad_s)
    mag, sat_mag = _clip(mag, sensor.mag_range_ut)
    if mag_every > 1:
        mag[k % mag_every != 0] = np.nan
    keep = np.ones(n, dtype=bool)
    if sensor.drop_rate > 0 and n > 2:
        keep = rngs["drop"].random(n) >= sensor.drop_rate
        keep[0] = keep[-1] = True
    dropped = np.flatnonzero(~keep)

    def vec(a):
        return [float(x) for x in np.ravel(a)]

    def mat(a):
        return [[float(x) for x in row] for row in np.asarray(a)]

    device_params = {
        "field_enu_ut": vec(m_e),
        "hard_iron_ut": vec(hard),
        "soft_iron": mat(soft),
        "mag_offset_ut": vec(hard),
        "mag_fitting": mat(np.linalg.inv(soft)),
        "acc_bias_mps2": vec(acc_b),
        "acc_matrix": mat(acc_m),
        "gyr_matrix": mat(gyr_m),
        "gyr_bias_rad_s": vec(b0),
        "gyr_bias_mean_rad_s": vec(gyr_bias[keep].mean(axis=0)),
        "gyr_bias_final_rad_s": vec(gyr_bias[-1]),
        "gyr_bias_min_rad_s": vec(gyr_bias.min(axis=0)),
        "gyr_bias_max_rad_s": vec(gyr_bias.max(axis=0)),
    }
    sample_params = {
        "dropped_count": int(len(dropped)),
        "dropped_times_s": [float(x) for x in t[dropped[:1000]]],
        "saturated_samples": {"acc": sat_acc, "gyr": sat_gyr, "mag": sat_mag},
    }
    return Measured(acc, gyr, mag, keep, device_params, sample_params)


def device_clock_ns(n: int, sample_rate_hz: float) -> np.ndarray:
    """(n,) int64 times of ``n`` samples from the first, ns, on the device's 1 µs clock (exact for 100 Hz;
    within 0.5 µs of k/rate otherwise).
    """
    k = np.arange(n, dtype=np.int64)
    return np.round(k * (1e6 / float(sample_rate_hz))).astype(np.int64) * 1000


def measure_trajectory(
    traj: Trajectory,
    t: np.ndarray,
    sample_rate_hz: float,
    sensor: SensorModel,
    rngs: dict[str, np.random.Generator],
    linear_acc: bool = True,
    mag_every: int = 1,
    field_ut: float = 48.0,
    dip_deg: float = 60.0,
    episodes: Sequence[MagDisturbance] = (),
) -> tuple[np.ndarray, np.ndarray, Measured]:
    """A truth trajectory sampled at ``t`` (s) and what the sensor measures of it (:func:`measure`).

    Returns ``q`` (N, 4) wxyz sensor → ENU (unit), ``moving`` (N,) bool (rate above
    :data:`MOVING_RATE_RAD_S` or linear acceleration above :data:`MOVING_ACC_MPS2`; the truth's
    movement mask) and the :class:`Measured` record. ``linear_acc`` False: gravity only. The one owner of
    "trajectory → truth samples → measurement" for :func:`simulate` and the body-chain simulator.
    """
    q = traj.quat(t)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    omega = traj.omega_body(t)
    a_lin = traj.linear_acc(t) if linear_acc else np.zeros((len(t), 3))
    moving = (np.linalg.norm(omega, axis=1) > MOVING_RATE_RAD_S) | (
        np.linalg.norm(a_lin, axis=1) > MOVING_ACC_MPS2
    )
    meas = measure(
        t,
        q,
        omega,
        a_lin,
        sample_rate_hz=float(sample_rate_hz),
        sensor=sensor,
        rngs=rngs,
        mag_every=mag_every,
        field_ut=field_ut,
        dip_deg=dip_deg,
        episodes=episodes,
    )
    return q, moving, meas


def disturbance_mask(recording: Recording, *, margin_s: float = 0.0) -> np.ndarray:
    """(N,) bool: samples of a simulated recording inside a magnetic disturbance episode (± margin, s)."""
    if recording.truth is None:
        raise ConfigError("recording has no truth", expected="a simulated recording", found="truth=None")
    t = (recording.time_ns - recording.info.start_time_ns) / NS_PER_S
    out = np.zeros(len(t), dtype=bool)
    for ep in recording.truth.params.get("disturbances", []):
        out |= (t >= ep["start_s"] - margin_s) & (t <= ep["stop_s"] + margin_s)
    return out


def sensor_from_option(value: str) -> SensorModel:
    """``ideal``, ``typical`` or a TOML file path (keys of :class:`SensorModel`, top level or a
    ``[sensor]`` table, ``base = "typical"`` to start from a preset).
    """
    if value == "ideal":
        return SensorModel.ideal()
    if value == "typical":
        return SensorModel.typical()
    from ..config import load_toml

    p = Path(value)
    if not p.is_file():
        raise ConfigError(
            "sensor model not found", where=value, expected="'ideal', 'typical' or a TOML file path"
        )
    data = load_toml(p, required=True)
    table = data.get("sensor", data)
    if not isinstance(table, dict):
        raise ConfigError(
            "invalid sensor table", where=p.name, expected="a [sensor] table", found=type(table).__name__
        )
    return SensorModel.from_dict(table, where=p.name)
