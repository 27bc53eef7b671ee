"""Fixtures of multi-sensor sessions: a second sensor on the same rigid body as a simulated one, with
its own mounting rotation, noise, gyroscope bias and clock error.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from omotion.ingest.align import cut_recording
from omotion.records import Recording
from omotion.simulation import simulate


def rotation(axis: tuple[float, float, float], angle_deg: float) -> np.ndarray:
    """(3, 3) rotation matrix about ``axis`` by ``angle_deg`` (Rodrigues)."""
    k = np.asarray(axis, dtype=float)
    k = k / np.linalg.norm(k)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = np.deg2rad(angle_deg)
    return np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * kx @ kx


def second_sensor(
    rec: Recording,
    *,
    clock_offset_s: float,
    start_cut_s: float = 0.0,
    end_cut_s: float = 0.0,
    seed: int = 1,
    gyro_noise_rad_s: float = 0.003,
    gyro_bias_rad_s: float = 0.01,
    serial: str = "SIM-99999",
) -> Recording:
    """A second sensor rigidly fixed to the body that ``rec`` measures, mounted rotated by 40° (so
    its axes differ), with independent white noise and its own gyroscope bias, whose clock reads
    ``clock_offset_s`` later than ``rec``'s for the same instant (its sample times are
    ``rec``'s + ``clock_offset_s``), switched on ``start_cut_s`` later and off ``end_cut_s`` earlier.
    The truth (the first sensor's attitude) is dropped: it is not this sensor's.
    """
    rng = np.random.default_rng(seed)
    r = rotation((1.0, 2.0, 0.5), 40.0)
    n = len(rec)
    gyr = (
        np.asarray(rec.gyr) @ r.T
        + rng.normal(0, gyro_noise_rad_s, (n, 3))
        + rng.normal(0, gyro_bias_rad_s, 3)
    )
    acc = np.asarray(rec.acc) @ r.T + rng.normal(0, 0.02, (n, 3))
    mag = None if rec.mag is None else np.asarray(rec.mag) @ r.T + rng.normal(0, 0.3, (n, 3))
    shift = int(round(clock_offset_s * 1e9))
    info = dataclasses.replace(rec.info, serial=serial, start_time_ns=rec.info.start_time_ns + shift)
    b = dataclasses.replace(
        rec, time_ns=np.asarray(rec.time_ns) + shift, gyr=gyr, acc=acc, mag=mag, info=info, truth=None
    )
    rate = rec.sample_rate_hz
    return cut_recording(b, int(round(start_cut_s * rate)), n - int(round(end_cut_s * rate)))


def rigid_pair(
    motion: str = "knee-flexion",
    *,
    duration_s: float = 60.0,
    clock_offset_s: float = 0.37,
    seed: int = 3,
    **kw,
) -> tuple[Recording, Recording]:
    """(first, second) sensors of one simulated session (see :func:`second_sensor`)."""
    a = simulate(motion, duration_s=duration_s, seed=seed)
    return a, second_sensor(a, clock_offset_s=clock_offset_s, start_cut_s=kw.pop("start_cut_s", 1.5), **kw)
