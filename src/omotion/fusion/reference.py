"""Reference fusion filters the paper compares against and names as future work (Fig. 8, section V).

* ``madgwick`` — Madgwick's gradient-descent filter (2010 report; MARG and IMU forms). Internally it
  runs in Madgwick's own earth frame, NWU (x magnetic north, z up: reference field ``[b_x, 0, b_z]``),
  which is also the frame of ``ahrs.filters.Madgwick``; orientation is converted to ENU at the
  boundary with :func:`omotion.conventions.nwu_to_enu`. The filter is equivariant under a fixed
  rotation of the earth frame about up, so this is the same filter as an ENU formulation.
* ``mahony`` — Mahony's explicit complementary filter with integral (bias) feedback, MARG and IMU
  forms, formulated directly in ENU (reference field ``[0, b_h, b_z]``, as ``ahrs.filters.Mahony``).
  Its integral term is returned as the gyroscope bias estimate.
* ``complementary`` — a quaternion complementary filter: the gyro-integrated orientation is pulled
  towards the accelerometer/magnetometer orientation of eq. 5 (:mod:`omotion.fusion.ecompass`) by
  spherical interpolation with weight ``dt / (tau_s + dt)`` per sample. (``ahrs.filters.Complementary``
  blends Euler angles instead; the two agree for small angles, which the tests check.)

All are numba kernels (``cache=True``); magnetometer rows that are NaN get the IMU (6-D) update.
Without any magnetometer the result is 6-D (heading relative to the start, yaw NaN in Euler output).
Initial orientation: eq. 5 of the first sample (yaw 0 without magnetometer). ``run_online`` hands over
the quaternion (and Mahony's bias) and the last sample time.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numba as nb
import numpy as np

from ..conventions import enu_to_nwu, nwu_to_enu
from ..errors import FusionError
from ..records import Orientation
from ._common import has_heading, orientation_from_quat, split_dt
from .base import FilterSpec, FusionInputs, register
from .ecompass import ecompass_quat


def _validate(obj, name: str, allow_zero: tuple[str, ...] = ()) -> None:
    for f in fields(obj):
        v = getattr(obj, f.name)
        ok = (
            isinstance(v, int | float)
            and not isinstance(v, bool)
            and (v > 0 or (f.name in allow_zero and v == 0))
        )
        if not ok:
            raise FusionError(
                "parameter must be a positive number",
                where=f"{name}.{f.name}",
                expected="> 0" + (" (or 0)" if f.name in allow_zero else ""),
                found=repr(v),
            )


@dataclass(frozen=True)
class MadgwickParams:
    """Madgwick filter parameters.

    Attributes
    ----------
    gain : β, the gradient-descent step (rad/s), the same number as ``ahrs``' ``gain``.
    """

    gain: float = 0.041

    def __post_init__(self) -> None:
        _validate(self, "madgwick")


@dataclass(frozen=True)
class MahonyParams:
    """Mahony filter parameters.

    Attributes
    ----------
    k_p : proportional gain (1/s), as ``ahrs``' ``k_P``.
    k_i : integral gain (1/s²), as ``ahrs``' ``k_I``; 0 disables bias estimation.
    """

    k_p: float = 1.0
    k_i: float = 0.3

    def __post_init__(self) -> None:
        _validate(self, "mahony", allow_zero=("k_i",))


@dataclass(frozen=True)
class ComplementaryParams:
    """Quaternion complementary filter parameters.

    Attributes
    ----------
    tau_s : time constant of the pull towards the acc/mag orientation, seconds.
    """

    tau_s: float = 1.0

    def __post_init__(self) -> None:
        _validate(self, "complementary")


# ------------------------------------------------------------------------------------------------
# kernels
# ------------------------------------------------------------------------------------------------


@nb.njit(cache=True)
def _normalize4(q):
    n = np.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    return q / n


@nb.njit(cache=True, inline="always")
def _rotate(w, x, y, z, vx, vy, vz):
    """R(q) v: the vector (vx, vy, vz) rotated by the unit quaternion (w, x, y, z)."""
    return (
        (1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
        2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz,
        2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (1 - 2 * (x * x + y * y)) * vz,
    )


@nb.njit(cache=True)
def _madgwick_kernel(gyr, acc, mag, dt, beta, q0, use_mag, first_is_init):  # pragma: no cover
    """Madgwick (2010) in NWU, as ahrs' updateMARG/updateIMU; q0 (4,) NWU; returns (N, 4)."""
    n = len(dt)
    out = np.empty((n, 4))
    q = q0.copy()
    for k in range(n):
        if k > 0 or not first_is_init:
            qw, qx, qy, qz = q[0], q[1], q[2], q[3]
            gx, gy, gz = gyr[k, 0], gyr[k, 1], gyr[k, 2]
            qd0 = 0.5 * (-qx * gx - qy * gy - qz * gz)
            qd1 = 0.5 * (qw * gx + qy * gz - qz * gy)
            qd2 = 0.5 * (qw * gy - qx * gz + qz * gx)
            qd3 = 0.5 * (qw * gz + qx * gy - qy * gx)
            an = np.sqrt(acc[k, 0] ** 2 + acc[k, 1] ** 2 + acc[k, 2] ** 2)
            have_mag = (
                use_mag and np.isfinite(mag[k, 0]) and np.isfinite(mag[k, 1]) and np.isfinite(mag[k, 2])
            )
            if have_mag:
                mn = np.sqrt(mag[k, 0] ** 2 + mag[k, 1] ** 2 + mag[k, 2] ** 2)
                have_mag = mn > 0
            if an > 0:
                ax, ay, az = acc[k, 0] / an, acc[k, 1] / an, acc[k, 2] / an
                f0 = 2.0 * (qx * qz - qw * qy) - ax
                f1 = 2.0 * (qw * qx + qy * qz) - ay
                f2 = 2.0 * (0.5 - qx * qx - qy * qy) - az
                g0 = -2.0 * qy * f0 + 2.0 * qx * f1
                g1 = 2.0 * qz * f0 + 2.0 * qw * f1 - 4.0 * qx * f2
                g2 = -2.0 * qw * f0 + 2.0 * qz * f1 - 4.0 * qy * f2
                g3 = 2.0 * qx * f0 + 2.0 * qy * f1
                if have_mag:
                    mx, my, mz = mag[k, 0] / mn, mag[k, 1] / mn, mag[k, 2] / mn
                    # h = q ⊗ m ⊗ q* (earth frame)
                    hx, hy, hz = _rotate(qw, qx, qy, qz, mx, my, mz)
                    bx = np.sqrt(hx * hx + hy * hy)
                    bz = hz
                    f3 = 2.0 * bx * (0.5 - qy * qy - qz * qz) + 2.0 * bz * (qx * qz - qw * qy) - mx
                    f4 = 2.0 * bx * (qx * qy - qw * qz) + 2.0 * bz * (qw * qx + qy * qz) - my
                    f5 = 2.0 * bx * (qw * qy + qx * qz) + 2.0 * bz * (0.5 - qx * qx - qy * qy) - mz
                    g0 += -2.0 * bz * qy * f3 + (-2.0 * bx * qz + 2.0 * bz * qx) * f4 + 2.0 * bx * qy * f5
                    g1 += (
                        2.0 * bz * qz * f3
                        + (2.0 * bx * qy + 2.0 * bz * qw) * f4
                        + (2.0 * bx * qz - 4.0 * bz * qx) * f5
                    )
                    g2 += (
                        (-4.0 * bx * qy - 2.0 * bz * qw) * f3
                        + (2.0 * bx * qx + 2.0 * bz * qz) * f4
                        + (2.0 * bx * qw - 4.0 * bz * qy) * f5
                    )
                    g3 += (
                        (-4.0 * bx * qz + 2.0 * bz * qx) * f3
                        + (-2.0 * bx * qw + 2.0 * bz * qy) * f4
                        + 2.0 * bx * qx * f5
                    )
                gn = np.sqrt(g0 * g0 + g1 * g1 + g2 * g2 + g3 * g3)
                if gn > 0:
                    qd0 -= beta * g0 / gn
                    qd1 -= beta * g1 / gn
                    qd2 -= beta * g2 / gn
                    qd3 -= beta * g3 / gn
            h = dt[k]
            q[0] = qw + qd0 * h
            q[1] = qx + qd1 * h
            q[2] = qy + qd2 * h
            q[3] = qz + qd3 * h
            q = _normalize4(q)
        out[k] = q
    return out


@nb.njit(cache=True)
def _mahony_kernel(gyr, acc, mag, dt, kp, ki, q0, b0, use_mag, first_is_init):  # pragma: no cover
    """Mahony in ENU, as ahrs' updateMARG/updateIMU; returns quaternions (N, 4) and bias (N, 3)."""
    n = len(dt)
    out = np.empty((n, 4))
    bout = np.empty((n, 3))
    q = q0.copy()
    b = b0.copy()
    for k in range(n):
        if k > 0 or not first_is_init:
            qw, qx, qy, qz = q[0], q[1], q[2], q[3]
            # R (sensor -> earth)
            r00 = 1 - 2 * (qy * qy + qz * qz)
            r01 = 2 * (qx * qy - qw * qz)
            r02 = 2 * (qx * qz + qw * qy)
            r10 = 2 * (qx * qy + qw * qz)
            r11 = 1 - 2 * (qx * qx + qz * qz)
            r12 = 2 * (qy * qz - qw * qx)
            r20 = 2 * (qx * qz - qw * qy)
            r21 = 2 * (qy * qz + qw * qx)
            r22 = 1 - 2 * (qx * qx + qy * qy)
            wx, wy, wz = gyr[k, 0], gyr[k, 1], gyr[k, 2]
            an = np.sqrt(acc[k, 0] ** 2 + acc[k, 1] ** 2 + acc[k, 2] ** 2)
            if an > 0:
                ax, ay, az = acc[k, 0] / an, acc[k, 1] / an, acc[k, 2] / an
                vax, vay, vaz = r20, r21, r22  # R' e_z
                ex = ay * vaz - az * vay
                ey = az * vax - ax * vaz
                ez = ax * vay - ay * vax
                have_mag = (
                    use_mag and np.isfinite(mag[k, 0]) and np.isfinite(mag[k, 1]) and np.isfinite(mag[k, 2])
                )
                if have_mag:
                    mn = np.sqrt(mag[k, 0] ** 2 + mag[k, 1] ** 2 + mag[k, 2] ** 2)
                    have_mag = mn > 0
                if have_mag:
                    mx, my, mz = mag[k, 0] / mn, mag[k, 1] / mn, mag[k, 2] / mn
                    hx = r00 * mx + r01 * my + r02 * mz
                    hy = r10 * mx + r11 * my + r12 * mz
                    hz = r20 * mx + r21 * my + r22 * mz
                    by_ = np.sqrt(hx * hx + hy * hy)
                    # v_m = R' [0, by, hz]
                    vmx = r10 * by_ + r20 * hz
                    vmy = r11 * by_ + r21 * hz
                    vmz = r12 * by_ + r22 * hz
                    vn = np.sqrt(vmx * vmx + vmy * vmy + vmz * vmz)
                    vmx, vmy, vmz = vmx / vn, vmy / vn, vmz / vn
                    ex += my * vmz - mz * vmy
                    ey += mz * vmx - mx * vmz
                    ez += mx * vmy - my * vmx
                h = dt[k]
                b[0] -= ki * ex * h
                b[1] -= ki * ey * h
                b[2] -= ki * ez * h
                wx = wx - b[0] + kp * ex
                wy = wy - b[1] + kp * ey
                wz = wz - b[2] + kp * ez
            h = dt[k]
            q[0] = qw + 0.5 * (-qx * wx - qy * wy - qz * wz) * h
            q[1] = qx + 0.5 * (qw * wx + qy * wz - qz * wy) * h
            q[2] = qy + 0.5 * (qw * wy - qx * wz + qz * wx) * h
            q[3] = qz + 0.5 * (qw * wz + qx * wy - qy * wx) * h
            q = _normalize4(q)
        out[k] = q
        bout[k] = b
    return out, bout


@nb.njit(cache=True)
def _complementary_kernel(gyr, acc, q_am, dt, tau, q0, first_is_init):  # pragma: no cover - compiled
    """Gyro integration (exact exponential) blended with q_am (N, 4) by slerp, weight dt/(tau+dt).

    Rows where q_am is NaN (no magnetometer sample, or 6-D) get a tilt-only correction instead: the
    same fraction of the rotation that brings the measured up direction (in the earth frame) onto
    +z, about a horizontal axis, so the heading is left to the gyroscope.
    """
    n = len(dt)
    out = np.empty((n, 4))
    q = q0.copy()
    for k in range(n):
        if k > 0 or not first_is_init:
            h = dt[k]
            wx, wy, wz = gyr[k, 0] * h, gyr[k, 1] * h, gyr[k, 2] * h
            ang = np.sqrt(wx * wx + wy * wy + wz * wz)
            if ang > 1e-12:
                s = np.sin(0.5 * ang) / ang
                c = np.cos(0.5 * ang)
            else:
                s = 0.5
                c = 1.0
            dw, dx, dy, dz = c, wx * s, wy * s, wz * s
            qw, qx, qy, qz = q[0], q[1], q[2], q[3]
            p0 = qw * dw - qx * dx - qy * dy - qz * dz
            p1 = qw * dx + qx * dw + qy * dz - qz * dy
            p2 = qw * dy - qx * dz + qy * dw + qz * dx
            p3 = qw * dz + qx * dy - qy * dx + qz * dw
            a = q_am[k]
            if np.isfinite(a[0]):
                alpha = h / (tau + h)
                d = p0 * a[0] + p1 * a[1] + p2 * a[2] + p3 * a[3]
                sg = 1.0
                if d < 0:
                    d = -d
                    sg = -1.0
                if d > 0.9995:
                    r0 = p0 + alpha * (sg * a[0] - p0)
                    r1 = p1 + alpha * (sg * a[1] - p1)
                    r2 = p2 + alpha * (sg * a[2] - p2)
                    r3 = p3 + alpha * (sg * a[3] - p3)
                else:
                    th = np.arccos(d)
                    st = np.sin(th)
                    wa = np.sin((1 - alpha) * th) / st
                    wb = np.sin(alpha * th) / st * sg
                    r0 = wa * p0 + wb * a[0]
                    r1 = wa * p1 + wb * a[1]
                    r2 = wa * p2 + wb * a[2]
                    r3 = wa * p3 + wb * a[3]
                q[0], q[1], q[2], q[3] = r0, r1, r2, r3
            else:
                alpha = h / (tau + h)
                an = np.sqrt(acc[k, 0] ** 2 + acc[k, 1] ** 2 + acc[k, 2] ** 2)
                r0, r1, r2, r3 = p0, p1, p2, p3
                if an > 0:
                    ax, ay, az = acc[k, 0] / an, acc[k, 1] / an, acc[k, 2] / an
                    # v = R(p) a (measured up, earth frame)
                    vx, vy, vz = _rotate(p0, p1, p2, p3, ax, ay, az)
                    # rotation v -> e_z: axis v × e_z = (vy, -vx, 0), angle acos(vz)
                    sn = np.sqrt(vx * vx + vy * vy)
                    if sn > 1e-12:
                        ang_c = alpha * np.arctan2(sn, vz)
                        s = np.sin(0.5 * ang_c) / sn
                        c0, c1, c2 = np.cos(0.5 * ang_c), vy * s, -vx * s
                        r0 = c0 * p0 - c1 * p1 - c2 * p2
                        r1 = c0 * p1 + c1 * p0 + c2 * p3
                        r2 = c0 * p2 - c1 * p3 + c2 * p0
                        r3 = c0 * p3 + c1 * p2 - c2 * p1
                q[0], q[1], q[2], q[3] = r0, r1, r2, r3
            q = _normalize4(q)
        out[k] = q
    return out


# ------------------------------------------------------------------------------------------------
# runners
# ------------------------------------------------------------------------------------------------


def _mag_array(inputs: FusionInputs, heading: bool) -> np.ndarray:
    if heading and inputs.mag is not None:
        return np.ascontiguousarray(inputs.mag, dtype=float)
    return np.full((len(inputs.time_ns), 3), np.nan)


def initial_quat(inputs: FusionInputs, heading: bool) -> np.ndarray:
    """Eq. 5 of the first sample with a magnetometer sample (ENU); yaw 0 without heading."""
    if heading:
        ok = np.isfinite(inputs.mag).all(axis=1)
        i = int(np.argmax(ok))
        return ecompass_quat(inputs.acc[:1], inputs.mag[i : i + 1])[0]
    return ecompass_quat(inputs.acc[:1], None)[0]


@dataclass(frozen=True)
class MadgwickState:
    """What Madgwick carries from one block to the next.

    Attributes
    ----------
    q_nwu : (4,) wxyz the last orientation, sensor → NWU (the frame of Madgwick's equations).
    last_time_ns : time of the last sample, ns (the next block's first period is measured from it).
    heading : whether the run has a heading (decided by the first block).
    """

    q_nwu: np.ndarray
    last_time_ns: int
    heading: bool


@dataclass(frozen=True)
class MahonyState:
    """What Mahony carries from one block to the next.

    Attributes
    ----------
    q : (4,) wxyz the last orientation, sensor → ENU.
    bias : (3,) the integral term (gyro bias estimate), rad/s, sensor frame.
    last_time_ns : time of the last sample, ns.
    heading : whether the run has a heading (decided by the first block).
    """

    q: np.ndarray
    bias: np.ndarray
    last_time_ns: int
    heading: bool


@dataclass(frozen=True)
class ComplementaryState:
    """What the complementary filter carries from one block to the next.

    Attributes
    ----------
    q : (4,) wxyz the last orientation, sensor → ENU.
    last_time_ns : time of the last sample, ns.
    heading : whether the run has a heading (decided by the first block).
    """

    q: np.ndarray
    last_time_ns: int
    heading: bool


def run_madgwick_online(
    inputs: FusionInputs, params: MadgwickParams, state: MadgwickState | None = None
) -> tuple[Orientation, MadgwickState]:
    """Madgwick over ``inputs`` from ``state`` (None: a fresh start); the orientation and the state to
    continue with.
    """
    heading = has_heading(inputs, state)
    dt = split_dt(inputs, state.last_time_ns if state else None)
    if state is None:
        q0, first = enu_to_nwu(initial_quat(inputs, heading)), True
    else:
        q0, first = np.array(state.q_nwu, dtype=float), False
    q = _madgwick_kernel(
        np.ascontiguousarray(inputs.gyr),
        np.ascontiguousarray(inputs.acc),
        _mag_array(inputs, heading),
        dt,
        params.gain,
        q0,
        heading,
        first,
    )
    o = orientation_from_quat("madgwick", inputs, nwu_to_enu(q), heading_available=heading, params=params)
    return o, MadgwickState(q_nwu=q[-1].copy(), last_time_ns=int(inputs.time_ns[-1]), heading=heading)


def run_madgwick(inputs: FusionInputs, params: MadgwickParams) -> Orientation:
    """The Madgwick filter over the whole recording: its :class:`Orientation`."""
    return run_madgwick_online(inputs, params, None)[0]


def run_mahony_online(
    inputs: FusionInputs, params: MahonyParams, state: MahonyState | None = None
) -> tuple[Orientation, MahonyState]:
    """Mahony over ``inputs`` from ``state`` (None: a fresh start); the orientation and the state to continue
    with.
    """
    heading = has_heading(inputs, state)
    dt = split_dt(inputs, state.last_time_ns if state else None)
    if state is None:
        q0, b0, first = initial_quat(inputs, heading), np.zeros(3), True
    else:
        q0, b0, first = np.array(state.q, dtype=float), np.array(state.bias, dtype=float), False
    q, b = _mahony_kernel(
        np.ascontiguousarray(inputs.gyr),
        np.ascontiguousarray(inputs.acc),
        _mag_array(inputs, heading),
        dt,
        params.k_p,
        params.k_i,
        q0,
        b0,
        heading,
        first,
    )
    o = orientation_from_quat(
        "mahony", inputs, q, heading_available=heading, gyro_bias_rad_s=b, params=params
    )
    return o, MahonyState(
        q=q[-1].copy(), bias=b[-1].copy(), last_time_ns=int(inputs.time_ns[-1]), heading=heading
    )


def run_mahony(inputs: FusionInputs, params: MahonyParams) -> Orientation:
    """The Mahony filter over the whole recording: its :class:`Orientation`."""
    return run_mahony_online(inputs, params, None)[0]


def run_complementary_online(
    inputs: FusionInputs, params: ComplementaryParams, state: ComplementaryState | None = None
) -> tuple[Orientation, ComplementaryState]:
    """The complementary filter over ``inputs`` from ``state`` (None: a fresh start); the orientation and the
    state to continue with.
    """
    heading = has_heading(inputs, state)
    dt = split_dt(inputs, state.last_time_ns if state else None)
    if heading:
        q_am = ecompass_quat(inputs.acc, inputs.mag)  # NaN rows where no magnetometer sample
    else:
        q_am = np.full((len(dt), 4), np.nan)
    if state is None:
        q0, first = initial_quat(inputs, heading), True
    else:
        q0, first = np.array(state.q, dtype=float), False
    q = _complementary_kernel(
        np.ascontiguousarray(inputs.gyr),
        np.ascontiguousarray(inputs.acc),
        np.ascontiguousarray(q_am),
        dt,
        params.tau_s,
        q0,
        first,
    )
    o = orientation_from_quat("complementary", inputs, q, heading_available=heading, params=params)
    return o, ComplementaryState(q=q[-1].copy(), last_time_ns=int(inputs.time_ns[-1]), heading=heading)


def run_complementary(inputs: FusionInputs, params: ComplementaryParams) -> Orientation:
    """The quaternion complementary filter over the whole recording: its :class:`Orientation`."""
    return run_complementary_online(inputs, params, None)[0]


register(
    FilterSpec(
        name="madgwick",
        run=run_madgwick,
        params_type=MadgwickParams,
        description="Madgwick gradient-descent AHRS (MARG; IMU without magnetometer)",
        run_online=run_madgwick_online,
        state_type=MadgwickState,
    )
)
register(
    FilterSpec(
        name="mahony",
        run=run_mahony,
        params_type=MahonyParams,
        description="Mahony explicit complementary filter with bias (MARG; IMU without mag)",
        run_online=run_mahony_online,
        state_type=MahonyState,
    )
)
register(
    FilterSpec(
        name="complementary",
        run=run_complementary,
        params_type=ComplementaryParams,
        description="quaternion complementary filter: gyro integration slerped to eq. 5",
        run_online=run_complementary_online,
        state_type=ComplementaryState,
    )
)
