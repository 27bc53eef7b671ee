"""``ecompass``: the per-sample tilt-compensated e-compass of the paper's eq. 5 (Freescale AN4248).

Eq. 5 (as printed)::

    Φ = atan(Gy / Gz)
    Θ = atan(−Gx / (Gy sinΦ + Gz cosΦ))
    Ψ = atan((Mz sinΦ − My cosΦ) / (Mx cosΘ + My sinΘ sinΦ + Mz sinΘ cosΦ))

Mapping to omotion's conventions (ENU earth frame, specific force +g on the up axis at rest,
quaternion sensor → ENU, ``R = Rz(ψ)·Ry(θ)·Rx(φ)``, intrinsic z-y'-x''). At rest the accelerometer
reads ``a = Rᵀ·(0, 0, g) = g·(−sinθ, sinφ cosθ, cosφ cosθ)``, so the roll and pitch lines of eq. 5
hold unchanged in our convention; we evaluate them with ``atan2`` (roll over the full ±180°, so a
sensor upside down is handled, which eq. 5's ``atan`` cannot) and pitch with a non-negative
denominator (``|Gy sinΦ + Gz cosΦ| = g·cosθ``), i.e. pitch in [−90°, 90°].

For the heading, de-rotating the field by roll and pitch gives the horizontal field
``m_h = Ry(θ)·Rx(φ)·m = Rz(ψ)ᵀ·(0, B_h, B_v)`` (ENU: north is +y), so::

    m_hx = Mx cosΘ + sinΘ (My sinΦ + Mz cosΦ)      (eq. 5's denominator)
    m_hy = My cosΦ − Mz sinΦ                        (minus eq. 5's numerator)
    ψ    = atan2(m_hx, m_hy)

AN4248 measures heading clockwise from magnetic north with NED-style sensor axes; its ψ (with eq.
5's numerator and denominator in ``atan2``) equals ours minus 90°: ours is the ENU yaw of the sensor
x axis, counterclockwise about up from east (x pointing north ⇒ ψ = +90°). Declination is not
applied: "north" is magnetic north.

Without a magnetometer the result is 6-D: yaw 0 in the quaternion, NaN in the Euler output,
``heading_available=False``. Magnetometer rows that are NaN (a magnetometer slower than acc/gyr)
hold the last sample (flag ``mag_held``). The filter is stateless except for that held sample, which
is what ``run_online`` hands over.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..conventions import quat_from_euler
from ..records import Orientation
from ._common import has_heading, hold_last, orientation_from_quat
from .base import FilterSpec, FusionInputs, register
from .flags import FLAG_MAG_HELD


@dataclass(frozen=True)
class EcompassParams:
    """The e-compass has no tuning parameters (kept for the uniform filter contract)."""


def tilt_angles(acc: np.ndarray, mag: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll, pitch, yaw (rad) per sample from eq. 5 in omotion's convention (see module docstring).

    Parameters
    ----------
    acc : (N, 3) specific force, sensor frame (any unit; only its direction matters).
    mag : (N, 3) calibrated field, sensor frame (any unit), or None (yaw returned as zeros).

    Returns
    -------
    roll (−π, π], pitch [−π/2, π/2], yaw (−π, π], each (N,).
    """
    acc = np.asarray(acc, dtype=float)
    gx, gy, gz = acc[:, 0], acc[:, 1], acc[:, 2]
    roll = np.arctan2(gy, gz)
    sr, cr = np.sin(roll), np.cos(roll)
    den = gy * sr + gz * cr
    pitch = np.arctan2(-gx, np.abs(den))
    if mag is None:
        return roll, pitch, np.zeros_like(roll)
    mag = np.asarray(mag, dtype=float)
    mx, my, mz = mag[:, 0], mag[:, 1], mag[:, 2]
    sp, cp = np.sin(pitch), np.cos(pitch)
    mhx = mx * cp + sp * (my * sr + mz * cr)
    mhy = my * cr - mz * sr
    yaw = np.arctan2(mhx, mhy)
    return roll, pitch, yaw


def ecompass_quat(acc: np.ndarray, mag: np.ndarray | None) -> np.ndarray:
    """Quaternions (N, 4) wxyz sensor → ENU of eq. 5 (yaw 0 without magnetometer)."""
    r, p, y = tilt_angles(acc, mag)
    return quat_from_euler(r, p, y)


@dataclass(frozen=True)
class EcompassState:
    """What the e-compass carries from one block to the next.

    Attributes
    ----------
    heading : whether the run has a heading (decided by the first block).
    last_mag : (3,) the last magnetometer sample, µT, calibrated, sensor frame (held over NaN rows of
        the next block), or None before the first one.
    """

    heading: bool
    last_mag: np.ndarray | None = None


def run_ecompass_online(
    inputs: FusionInputs, params: EcompassParams, state: EcompassState | None = None
) -> tuple[Orientation, EcompassState]:
    """Per-sample e-compass; ``state`` holds the last magnetometer sample (for NaN rows)."""
    heading = has_heading(inputs, state)
    flags: dict[str, np.ndarray] = {}
    mag = None
    last = state.last_mag if state is not None else None
    if heading and inputs.mag is not None:
        mag, held = hold_last(inputs.mag, last)
        flags[FLAG_MAG_HELD] = held
        last = mag[-1].copy() if len(mag) else last
    elif heading:  # a block without a magnetometer array in a run with a heading: hold the last sample
        mag = np.broadcast_to(last, (len(inputs.acc), 3))
        flags[FLAG_MAG_HELD] = np.ones(len(inputs.acc), dtype=bool)
    q = ecompass_quat(inputs.acc, mag)
    o = orientation_from_quat("ecompass", inputs, q, heading_available=heading, flags=flags, params=params)
    return o, EcompassState(heading=heading, last_mag=last)


def run_ecompass(inputs: FusionInputs, params: EcompassParams) -> Orientation:
    """The per-sample tilt-compensated e-compass over the whole recording: its :class:`Orientation`."""
    return run_ecompass_online(inputs, params, None)[0]


SPEC = register(
    FilterSpec(
        name="ecompass",
        run=run_ecompass,
        params_type=EcompassParams,
        description="per-sample tilt-compensated e-compass (paper eq. 5, AN4248)",
        run_online=run_ecompass_online,
        state_type=EcompassState,
    )
)
